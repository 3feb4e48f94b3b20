-- Sign-in attempts per (client address, email) within the current window, counted before the
-- password is checked (one atomic upsert) and cleared by a successful sign-in. The email is
-- stored as its SHA-256 (of the trimmed, lower-cased address), so unknown addresses leave no
-- plain text. Replaces the per-account `login_failures` count (kept, no longer written).
CREATE TABLE login_throttle (
    client          TEXT    NOT NULL,
    account_hash    BLOB    NOT NULL,
    attempts        INTEGER NOT NULL,
    window_start_ms INTEGER NOT NULL,
    PRIMARY KEY (client, account_hash)
) STRICT, WITHOUT ROWID;
