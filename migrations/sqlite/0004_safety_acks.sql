-- Tandem clinic schema, version 4: therapists acknowledge safety events (docs/api.md).

-- At most one acknowledgement per safety event, by the therapist of the event's patient (or of
-- the agent, for an event outside any patient). Append-only like the events themselves.
CREATE TABLE safety_event_acks (
    event_id        INTEGER PRIMARY KEY REFERENCES safety_events (id),
    therapist_id    INTEGER NOT NULL REFERENCES therapists (id),
    acknowledged_ms INTEGER NOT NULL,
    -- Free text, at most 1000 characters (checked by the API).
    note            TEXT
) STRICT;
CREATE TRIGGER safety_event_acks_no_update BEFORE UPDATE ON safety_event_acks
BEGIN
    SELECT RAISE(ABORT, 'safety_event_acks is append-only');
END;
CREATE TRIGGER safety_event_acks_no_delete BEFORE DELETE ON safety_event_acks
BEGIN
    SELECT RAISE(ABORT, 'safety_event_acks is append-only');
END;
