-- Tandem clinic schema, version 1.
-- Conventions: STRICT tables; times are INTEGER milliseconds since the Unix epoch (UTC), named
-- `*_ms`; SI units in column names; secrets (passwords, session ids, tokens) are stored only as
-- hashes.

CREATE TABLE therapists (
    id            INTEGER PRIMARY KEY,
    email         TEXT    NOT NULL UNIQUE COLLATE NOCASE,
    name          TEXT    NOT NULL,
    -- argon2id PHC string (parameters and salt embedded).
    password_hash TEXT    NOT NULL,
    created_ms    INTEGER NOT NULL
) STRICT;

-- Failed sign-ins, persisted so the per-account limit survives restarts.
CREATE TABLE login_failures (
    id           INTEGER PRIMARY KEY,
    therapist_id INTEGER NOT NULL REFERENCES therapists (id) ON DELETE CASCADE,
    at_ms        INTEGER NOT NULL
) STRICT;
CREATE INDEX login_failures_by_therapist ON login_failures (therapist_id, at_ms);

-- Browser sessions: SHA-256 of the cookie value; idle and absolute expiry checked on use.
CREATE TABLE auth_sessions (
    token_hash   BLOB    PRIMARY KEY,
    therapist_id INTEGER NOT NULL REFERENCES therapists (id) ON DELETE CASCADE,
    created_ms   INTEGER NOT NULL,
    last_seen_ms INTEGER NOT NULL
) STRICT;

-- Personal API tokens for scripts (`Authorization: Bearer`), SHA-256 of the token only.
CREATE TABLE api_tokens (
    id           INTEGER PRIMARY KEY,
    therapist_id INTEGER NOT NULL REFERENCES therapists (id) ON DELETE CASCADE,
    name         TEXT    NOT NULL,
    token_hash   BLOB    NOT NULL UNIQUE,
    created_ms   INTEGER NOT NULL,
    last_used_ms INTEGER
) STRICT;

CREATE TABLE patients (
    id            INTEGER PRIMARY KEY,
    -- The assigned therapist: the only one who may read or change this patient's data.
    therapist_id  INTEGER NOT NULL REFERENCES therapists (id),
    name          TEXT    NOT NULL,
    -- ISO 8601 calendar date, YYYY-MM-DD.
    date_of_birth TEXT    NOT NULL,
    notes         TEXT    NOT NULL DEFAULT '',
    created_ms    INTEGER NOT NULL
) STRICT;
CREATE INDEX patients_by_therapist ON patients (therapist_id);

-- Devices running the `agent` binary. A home agent serves one patient; a master agent is the
-- therapist's own robot. Only the SHA-256 of the agent's token is stored.
CREATE TABLE agents (
    id           INTEGER PRIMARY KEY,
    therapist_id INTEGER NOT NULL REFERENCES therapists (id),
    patient_id   INTEGER REFERENCES patients (id),
    name         TEXT    NOT NULL,
    role         TEXT    NOT NULL CHECK (role IN ('home', 'master')),
    token_hash   BLOB    NOT NULL UNIQUE,
    created_ms   INTEGER NOT NULL,
    last_seen_ms INTEGER,
    CHECK ((role = 'home') = (patient_id IS NOT NULL))
) STRICT;
CREATE INDEX agents_by_therapist ON agents (therapist_id);

-- Therapy tasks. Joint vectors are JSON arrays in radians, one entry per joint of the robot
-- that performs the task (master and slave).
CREATE TABLE tasks (
    id                     INTEGER PRIMARY KEY,
    code                   TEXT    NOT NULL UNIQUE,
    name                   TEXT    NOT NULL,
    dof                    INTEGER NOT NULL CHECK (dof IN (1, 2)),
    -- Cartesian axes of the desired impedance, JSON array of names ("y" or "x","y").
    axes                   TEXT    NOT NULL,
    zero_master_joint_rad  TEXT    NOT NULL,
    zero_slave_joint_rad   TEXT    NOT NULL,
    max_joint_speed_rad_s  REAL    NOT NULL CHECK (max_joint_speed_rad_s > 0),
    max_joint_accel_rad_s2 REAL    NOT NULL CHECK (max_joint_accel_rad_s2 > 0),
    max_hand_force_n       REAL    NOT NULL CHECK (max_hand_force_n > 0),
    max_excursion_m        REAL    NOT NULL CHECK (max_excursion_m > 0)
) STRICT;

-- Screwdriving: 1-DOF (thesis ch. 3), the rotation of SIA5F joint 6 (Appendix E: 20 deg/s,
-- 375 deg/s^2), zero at theta = 0. Peg-in-hole: planar 2-DOF (ch. 4), task zero master
-- (-9 deg, 0 deg), slave (-9 deg, +9 deg), SIA5F joint 2 limits (13 deg/s, 255 deg/s^2).
-- Hand-force and excursion limits are clinic defaults, not thesis values.
INSERT INTO tasks (code, name, dof, axes, zero_master_joint_rad, zero_slave_joint_rad,
                   max_joint_speed_rad_s, max_joint_accel_rad_s2, max_hand_force_n,
                   max_excursion_m)
VALUES
    ('screwdriving', 'Screwdriving (1-DOF)', 1, '["y"]', '[0.0]', '[0.0]',
     0.3490658503988659, 6.544984694978735, 40.0, 0.10),
    ('peg_in_hole', 'Peg-in-hole (2-DOF planar)', 2, '["x","y"]',
     '[-0.15707963267948966,0.0]', '[-0.15707963267948966,0.15707963267948966]',
     0.22689280275926285, 4.4505895925855405, 40.0, 0.10);

CREATE TABLE prescriptions (
    id                INTEGER PRIMARY KEY,
    patient_id        INTEGER NOT NULL REFERENCES patients (id),
    task_id           INTEGER NOT NULL REFERENCES tasks (id),
    -- 1, 2, ... per patient.
    version           INTEGER NOT NULL CHECK (version >= 1),
    status            TEXT    NOT NULL CHECK (status IN ('proposed', 'approved', 'superseded')),
    -- Reduced desired impedance for the patient's robot: JSON [{"axis","m","b","k"}] (SI:
    -- kg, N*s/m, N/m).
    impedance         TEXT    NOT NULL,
    -- The desired impedance Z_d it was reduced from (JSON, as produced by `lar`), if any.
    z_d               TEXT,
    -- The TIL session whose recording it was learned from, if any.
    source_session_id INTEGER REFERENCES sessions (id),
    passive           INTEGER NOT NULL CHECK (passive IN (0, 1)),
    -- Smallest damping ratio over the axes.
    zeta_min          REAL    NOT NULL,
    created_by        INTEGER NOT NULL REFERENCES therapists (id),
    created_ms        INTEGER NOT NULL,
    approved_by       INTEGER REFERENCES therapists (id),
    approved_ms       INTEGER,
    dispatched_to     INTEGER REFERENCES agents (id),
    dispatched_ms     INTEGER,
    superseded_by     INTEGER REFERENCES prescriptions (id),
    UNIQUE (patient_id, version),
    CHECK ((status = 'proposed') = (approved_by IS NULL)),
    CHECK ((status = 'superseded') = (superseded_by IS NOT NULL))
) STRICT;
-- At most one approved prescription per patient and task.
CREATE UNIQUE INDEX prescriptions_one_approved ON prescriptions (patient_id, task_id)
    WHERE status = 'approved';

CREATE TABLE sessions (
    id                 INTEGER PRIMARY KEY,
    therapist_id       INTEGER NOT NULL REFERENCES therapists (id),
    patient_id         INTEGER NOT NULL REFERENCES patients (id),
    task_id            INTEGER NOT NULL REFERENCES tasks (id),
    -- TIL: therapist in the loop (master + home agent); TOOL: therapist out of the loop (replay).
    kind               TEXT    NOT NULL CHECK (kind IN ('TIL', 'TOOL')),
    state              TEXT    NOT NULL DEFAULT 'scheduled'
                               CHECK (state IN ('scheduled', 'running', 'completed', 'aborted')),
    scheduled_start_ms INTEGER NOT NULL,
    scheduled_end_ms   INTEGER NOT NULL,
    home_agent_id      INTEGER REFERENCES agents (id),
    master_agent_id    INTEGER REFERENCES agents (id),
    -- The approved prescription a TOOL session replays (fixed when it starts).
    prescription_id    INTEGER REFERENCES prescriptions (id),
    started_ms         INTEGER,
    ended_ms           INTEGER,
    abort_reason       TEXT,
    created_ms         INTEGER NOT NULL,
    CHECK (scheduled_end_ms > scheduled_start_ms),
    CHECK ((state = 'aborted') = (abort_reason IS NOT NULL)),
    CHECK (kind = 'TIL' OR master_agent_id IS NULL)
) STRICT;
CREATE INDEX sessions_by_schedule ON sessions (therapist_id, scheduled_start_ms);
-- A therapist is in at most one running TIL session.
CREATE UNIQUE INDEX sessions_one_running_til ON sessions (therapist_id)
    WHERE kind = 'TIL' AND state = 'running';
-- scheduled -> running -> completed | aborted, nothing else.
CREATE TRIGGER sessions_state_machine BEFORE UPDATE OF state ON sessions
WHEN NOT (OLD.state = NEW.state
          OR (OLD.state = 'scheduled' AND NEW.state = 'running')
          OR (OLD.state = 'running' AND NEW.state IN ('completed', 'aborted')))
BEGIN
    SELECT RAISE(ABORT, 'illegal session state transition');
END;

-- One recording per session: the channel layout shared by all its blocks.
CREATE TABLE recordings (
    session_id     INTEGER PRIMARY KEY REFERENCES sessions (id),
    sample_rate_hz REAL    NOT NULL CHECK (sample_rate_hz > 0),
    -- JSON array of channel names with units, in block column order (e.g. "t_s","x_m","f_n").
    channels       TEXT    NOT NULL,
    created_ms     INTEGER NOT NULL
) STRICT;

-- Telemetry in compact blocks (about one second of 1 kHz data each), encoded as described in
-- `server::recording` (little-endian column-major with a 24-byte header). Duplicates are refused
-- by (session_id, seq).
CREATE TABLE recording_blocks (
    id           INTEGER PRIMARY KEY,
    session_id   INTEGER NOT NULL REFERENCES recordings (session_id),
    seq          INTEGER NOT NULL CHECK (seq >= 0),
    first_sample INTEGER NOT NULL CHECK (first_sample >= 0),
    n_samples    INTEGER NOT NULL CHECK (n_samples > 0),
    data         BLOB    NOT NULL,
    received_ms  INTEGER NOT NULL,
    UNIQUE (session_id, seq)
) STRICT;

-- Identified arm impedance, one row per axis and method (thesis 3.3).
CREATE TABLE identifications (
    id             INTEGER PRIMARY KEY,
    session_id     INTEGER NOT NULL REFERENCES recordings (session_id),
    axis           TEXT    NOT NULL,
    method         TEXT    NOT NULL,
    m              REAL    NOT NULL,
    b              REAL    NOT NULL,
    k              REAL    NOT NULL,
    m_ci_lo        REAL,
    m_ci_hi        REAL,
    b_ci_lo        REAL,
    b_ci_hi        REAL,
    k_ci_lo        REAL,
    k_ci_hi        REAL,
    ci_level       REAL    CHECK (ci_level > 0 AND ci_level < 1),
    window_start_s REAL    NOT NULL,
    window_end_s   REAL    NOT NULL,
    vaf_percent    REAL    NOT NULL,
    created_ms     INTEGER NOT NULL,
    CHECK (window_end_s > window_start_s),
    UNIQUE (session_id, axis, method)
) STRICT;

-- Every access to patient data, granted or denied. Append-only: UPDATE and DELETE are refused.
CREATE TABLE audit_log (
    id           INTEGER PRIMARY KEY,
    at_ms        INTEGER NOT NULL,
    therapist_id INTEGER NOT NULL,
    -- Not a foreign key: denied attempts on ids that do not exist are recorded too.
    patient_id   INTEGER,
    action       TEXT    NOT NULL,
    outcome      TEXT    NOT NULL CHECK (outcome IN ('granted', 'denied')),
    route        TEXT    NOT NULL
) STRICT;
CREATE INDEX audit_log_by_patient ON audit_log (patient_id, at_ms);
CREATE TRIGGER audit_log_no_update BEFORE UPDATE ON audit_log
BEGIN
    SELECT RAISE(ABORT, 'audit_log is append-only');
END;
CREATE TRIGGER audit_log_no_delete BEFORE DELETE ON audit_log
BEGIN
    SELECT RAISE(ABORT, 'audit_log is append-only');
END;
