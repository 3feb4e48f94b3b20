-- Tandem clinic schema, version 2: the agent link (docs/protocol.md).

-- Safety events reported by agents (reason = lar_core::safety::TripReason code). Append-only.
CREATE TABLE safety_events (
    id          INTEGER PRIMARY KEY,
    agent_id    INTEGER NOT NULL REFERENCES agents (id),
    session_id  INTEGER REFERENCES sessions (id),
    reason      TEXT    NOT NULL,
    -- Agent loop time of the trip, s.
    t_s         REAL    NOT NULL,
    detail      TEXT    NOT NULL,
    received_ms INTEGER NOT NULL
) STRICT;
CREATE INDEX safety_events_by_session ON safety_events (session_id, received_ms);
CREATE TRIGGER safety_events_no_update BEFORE UPDATE ON safety_events
BEGIN
    SELECT RAISE(ABORT, 'safety_events is append-only');
END;

-- The agent's own validation of a dispatched prescription (lar_core::safety::validate_*).
CREATE TABLE prescription_validations (
    id              INTEGER PRIMARY KEY,
    prescription_id INTEGER NOT NULL REFERENCES prescriptions (id),
    agent_id        INTEGER NOT NULL REFERENCES agents (id),
    version         INTEGER NOT NULL,
    accepted        INTEGER NOT NULL CHECK (accepted IN (0, 1)),
    field           TEXT,
    reason          TEXT,
    received_ms     INTEGER NOT NULL,
    CHECK ((accepted = 1) = (reason IS NULL))
) STRICT;
CREATE INDEX prescription_validations_by_prescription
    ON prescription_validations (prescription_id, agent_id);
