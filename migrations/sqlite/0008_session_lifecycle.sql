-- Session lifecycle (issue 13, items 2 and 5): the states become the closed set scheduled,
-- running, completed, aborted, missed, cancelled (a scheduled session may be cancelled with a
-- reason; an automatic one is marked missed when its end passes unstarted), TOOL sessions may
-- be automatic (`auto_start`: the scheduler starts and completes them), and every lifecycle
-- step is kept in the append-only `session_events` timeline with who did it (a therapist, the
-- scheduler, an agent).
--
-- SQLite cannot change a CHECK constraint in place: the table is rebuilt inside sqlx's
-- transaction, where `PRAGMA foreign_keys` cannot change (and renaming a parent table would
-- rewrite its children's REFERENCES). So: the rows are copied aside, the table is dropped and
-- made again under its own name, and the rows go back, with the foreign keys deferred to the
-- commit (`defer_foreign_keys`): the drop orphans the rows that reference a session for a
-- moment, the re-insert of the same ids satisfies them again, and the commit checks that none
-- is left. Indexes and triggers go with the old table and are made again.
PRAGMA defer_foreign_keys = ON;
CREATE TEMP TABLE sessions_before_0008 AS SELECT * FROM sessions;
DROP TABLE sessions;
CREATE TABLE sessions (
    id                 INTEGER PRIMARY KEY,
    therapist_id       INTEGER NOT NULL REFERENCES therapists (id),
    patient_id         INTEGER NOT NULL REFERENCES patients (id),
    task_id            INTEGER NOT NULL REFERENCES tasks (id),
    kind               TEXT    NOT NULL CHECK (kind IN ('TIL', 'TOOL')),
    state              TEXT    NOT NULL DEFAULT 'scheduled'
                               CHECK (state IN ('scheduled', 'running', 'completed', 'aborted',
                                                'missed', 'cancelled')),
    scheduled_start_ms INTEGER NOT NULL,
    scheduled_end_ms   INTEGER NOT NULL,
    home_agent_id      INTEGER REFERENCES agents (id),
    master_agent_id    INTEGER REFERENCES agents (id),
    prescription_id    INTEGER REFERENCES prescriptions (id),
    started_ms         INTEGER,
    ended_ms           INTEGER,
    abort_reason       TEXT,
    created_ms         INTEGER NOT NULL,
    cancel_reason      TEXT,
    -- 1: a TOOL session the scheduler starts at its time and completes at its end (and marks
    -- missed if it cannot start before its end); 0: the therapist starts and stops it.
    auto_start         INTEGER NOT NULL DEFAULT 0 CHECK (auto_start IN (0, 1)),
    -- 1: made from the patient's plan (`plans`), replaced when the plan changes.
    from_plan          INTEGER NOT NULL DEFAULT 0 CHECK (from_plan IN (0, 1)),
    CHECK (scheduled_end_ms > scheduled_start_ms),
    CHECK (auto_start = 0 OR kind = 'TOOL'),
    CHECK (from_plan = 0 OR auto_start = 1),
    CHECK ((state = 'aborted') = (abort_reason IS NOT NULL)),
    CHECK ((state = 'cancelled') = (cancel_reason IS NOT NULL)),
    CHECK (kind = 'TIL' OR master_agent_id IS NULL)
) STRICT;
INSERT INTO sessions (id, therapist_id, patient_id, task_id, kind, state,
        scheduled_start_ms, scheduled_end_ms, home_agent_id, master_agent_id, prescription_id,
        started_ms, ended_ms, abort_reason, created_ms)
    SELECT id, therapist_id, patient_id, task_id, kind, state, scheduled_start_ms,
           scheduled_end_ms, home_agent_id, master_agent_id, prescription_id, started_ms,
           ended_ms, abort_reason, created_ms
    FROM sessions_before_0008;
DROP TABLE temp.sessions_before_0008;
CREATE INDEX sessions_by_schedule ON sessions (therapist_id, scheduled_start_ms);
-- The scheduler's scan: scheduled or running sessions by time.
CREATE INDEX sessions_by_state_and_start ON sessions (state, scheduled_start_ms);
-- A therapist is in at most one running TIL session.
CREATE UNIQUE INDEX sessions_one_running_til ON sessions (therapist_id)
    WHERE kind = 'TIL' AND state = 'running';
-- scheduled -> running | cancelled | missed; running -> completed | aborted; nothing else.
CREATE TRIGGER sessions_state_machine BEFORE UPDATE OF state ON sessions
WHEN NOT (OLD.state = NEW.state
          OR (OLD.state = 'scheduled' AND NEW.state IN ('running', 'cancelled', 'missed'))
          OR (OLD.state = 'running' AND NEW.state IN ('completed', 'aborted')))
BEGIN
    SELECT RAISE(ABORT, 'illegal session state transition');
END;
-- Only a scheduled session may be rescheduled.
CREATE TRIGGER sessions_reschedule_only_scheduled
    BEFORE UPDATE OF scheduled_start_ms, scheduled_end_ms ON sessions
WHEN OLD.state <> 'scheduled'
    AND (OLD.scheduled_start_ms <> NEW.scheduled_start_ms
         OR OLD.scheduled_end_ms <> NEW.scheduled_end_ms)
BEGIN
    SELECT RAISE(ABORT, 'only a scheduled session can be rescheduled');
END;

-- A session's timeline: each lifecycle step with who did it. Append-only.
CREATE TABLE session_events (
    id         INTEGER PRIMARY KEY,
    session_id INTEGER NOT NULL REFERENCES sessions (id),
    at_ms      INTEGER NOT NULL,
    event      TEXT    NOT NULL CHECK (event IN ('created', 'rescheduled', 'started', 'completed',
                                                 'aborted', 'cancelled', 'missed',
                                                 'agent_connected', 'agent_disconnected')),
    -- therapist (actor_id = therapist id), scheduler, agent (actor_id = agent id).
    actor      TEXT    NOT NULL CHECK (actor IN ('therapist', 'scheduler', 'agent')),
    actor_id   INTEGER,
    detail     TEXT    CHECK (detail IS NULL OR length(detail) <= 2000),
    CHECK ((actor = 'scheduler') = (actor_id IS NULL))
) STRICT;
CREATE INDEX session_events_by_session ON session_events (session_id, at_ms);
CREATE TRIGGER session_events_no_update BEFORE UPDATE ON session_events
BEGIN
    SELECT RAISE(ABORT, 'session_events is append-only');
END;
CREATE TRIGGER session_events_no_delete BEFORE DELETE ON session_events
BEGIN
    SELECT RAISE(ABORT, 'session_events is append-only');
END;

-- A patient's prescribed dose of home practice (issue 13, item 1): TOOL sessions of `task_id`,
-- `minutes_per_session` long, at the weekly `slots` (JSON `[{"weekday":1..7,"time":"HH:MM"}]`,
-- UTC; their count is the sessions per week), from `valid_from` to `valid_until` (dates,
-- inclusive). One plan per patient; replacing it replaces its future sessions.
CREATE TABLE plans (
    patient_id          INTEGER PRIMARY KEY REFERENCES patients (id),
    task_id             INTEGER NOT NULL REFERENCES tasks (id),
    sessions_per_week   INTEGER NOT NULL CHECK (sessions_per_week BETWEEN 1 AND 28),
    minutes_per_session INTEGER NOT NULL CHECK (minutes_per_session BETWEEN 5 AND 120),
    slots               TEXT    NOT NULL,
    valid_from          TEXT    NOT NULL,
    valid_until         TEXT    NOT NULL CHECK (valid_until >= valid_from),
    updated_by          INTEGER NOT NULL REFERENCES therapists (id),
    updated_ms          INTEGER NOT NULL
) STRICT;
