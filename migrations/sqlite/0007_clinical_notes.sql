-- Therapists' notes on a patient and, optionally, one of the patient's sessions: append-only
-- (triggers refuse UPDATE and DELETE), with their author and time.
CREATE TABLE clinical_notes (
    id           INTEGER PRIMARY KEY,
    patient_id   INTEGER NOT NULL REFERENCES patients (id),
    session_id   INTEGER REFERENCES sessions (id),
    therapist_id INTEGER NOT NULL REFERENCES therapists (id),
    text         TEXT    NOT NULL CHECK (length(text) BETWEEN 1 AND 4000),
    created_ms   INTEGER NOT NULL
) STRICT;
CREATE INDEX clinical_notes_by_patient ON clinical_notes (patient_id, created_ms);
CREATE TRIGGER clinical_notes_no_update BEFORE UPDATE ON clinical_notes
BEGIN
    SELECT RAISE(ABORT, 'clinical_notes is append-only');
END;
CREATE TRIGGER clinical_notes_no_delete BEFORE DELETE ON clinical_notes
BEGIN
    SELECT RAISE(ABORT, 'clinical_notes is append-only');
END;
