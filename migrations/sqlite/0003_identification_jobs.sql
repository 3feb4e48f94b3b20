-- Identification jobs (thesis 3.3 → Z_d → reduced MSD → stability) and the details of each
-- identification that the dashboard plots (Fig. 3.6 sweep table, onsets, reliability).

-- One job per TIL session: pending (queued or running), done, or failed with a stable code.
CREATE TABLE identification_jobs (
    session_id      INTEGER PRIMARY KEY REFERENCES sessions (id),
    status          TEXT    NOT NULL CHECK (status IN ('pending', 'done', 'failed')),
    -- Stable machine-readable failure code and a human message (failed only).
    error_code      TEXT,
    error_message   TEXT,
    error_field     TEXT,
    -- The proposed prescription the job filed (done only).
    prescription_id INTEGER REFERENCES prescriptions (id),
    -- JSON: desired impedance case result (Z_d, reduced MSD) and the stability verdict.
    derivation      TEXT,
    requested_ms    INTEGER NOT NULL,
    finished_ms     INTEGER,
    CHECK ((status = 'failed') = (error_code IS NOT NULL)),
    CHECK (status != 'done' OR prescription_id IS NOT NULL)
) STRICT;

-- Per identification: reliable flag and the JSON details (n_positive, n_total, onsets_s and,
-- for the thesis method, the window sweep table of Fig. 3.6).
ALTER TABLE identifications ADD COLUMN reliable INTEGER CHECK (reliable IN (0, 1));
ALTER TABLE identifications ADD COLUMN details TEXT;
