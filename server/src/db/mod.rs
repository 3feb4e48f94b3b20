//! Storage: the SQLite pool, its pragmas, the embedded migrations (top-level `migrations/`) and
//! every query the server runs, one submodule per table group. All SQL lives here and is
//! compile-checked (`sqlx::query!`; offline data in the workspace `.sqlx/`). No module outside
//! `db` builds SQL, and nothing here formats SQL from values.

pub mod agents;
pub mod audit;
pub mod auth;
pub mod identification_jobs;
pub mod identifications;
pub mod link;
pub mod notes;
pub mod patients;
pub mod plans;
pub mod prescriptions;
pub mod recording_export;
pub mod recordings;
pub mod safety;
pub mod sessions;
pub mod tasks;

use std::str::FromStr;
use std::time::Duration;

use anyhow::{Context, bail};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Executor, SqliteConnection, SqlitePool};

/// The pragmas every connection must have, read back and checked on each new connection.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Pragmas {
    pub journal_mode: String,
    /// 2 = FULL.
    pub synchronous: i64,
    pub foreign_keys: i64,
}

/// Read the pragmas of one connection.
pub async fn read_pragmas(conn: &mut SqliteConnection) -> sqlx::Result<Pragmas> {
    let journal_mode: String = sqlx::query_scalar("PRAGMA journal_mode")
        .fetch_one(&mut *conn)
        .await?;
    let synchronous: i64 = sqlx::query_scalar("PRAGMA synchronous")
        .fetch_one(&mut *conn)
        .await?;
    let foreign_keys: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
        .fetch_one(&mut *conn)
        .await?;
    Ok(Pragmas {
        journal_mode,
        synchronous,
        foreign_keys,
    })
}

/// Fail unless `p` is WAL, `synchronous=FULL`, foreign keys on.
pub fn check_pragmas(p: &Pragmas) -> anyhow::Result<()> {
    if !p.journal_mode.eq_ignore_ascii_case("wal") {
        bail!("SQLite journal_mode is {:?}, expected wal", p.journal_mode);
    }
    if p.synchronous != 2 {
        bail!("SQLite synchronous is {}, expected 2 (FULL)", p.synchronous);
    }
    if p.foreign_keys != 1 {
        bail!("SQLite foreign_keys is {}, expected 1 (on)", p.foreign_keys);
    }
    Ok(())
}

/// Open (creating the file and its directory if needed) and migrate the database at `url`.
/// Every pooled connection gets WAL, `synchronous=FULL` and foreign keys, and is refused if it
/// does not report them back.
pub async fn connect(url: &str) -> anyhow::Result<SqlitePool> {
    let options = SqliteConnectOptions::from_str(url)
        .with_context(|| format!("bad database URL {url:?}"))?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Full)
        .foreign_keys(true)
        .busy_timeout(Duration::from_secs(5));
    let filename = options.get_filename();
    if let Some(dir) = filename.parent()
        && !dir.as_os_str().is_empty()
    {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create database directory {}", dir.display()))?;
    }
    let pool = SqlitePoolOptions::new()
        .max_connections(8)
        .after_connect(|conn, _meta| {
            Box::pin(async move {
                let pragmas = read_pragmas(conn).await?;
                check_pragmas(&pragmas).map_err(|e| sqlx::Error::Configuration(e.into()))?;
                Ok(())
            })
        })
        .connect_with(options)
        .await
        .with_context(|| format!("cannot open database {url:?}"))?;
    sqlx::migrate!("../migrations")
        .run(&pool)
        .await
        .context("database migration failed")?;
    // Loud start-up check on a pooled connection as well.
    let mut conn = pool.acquire().await?;
    let pragmas = read_pragmas(&mut conn).await?;
    check_pragmas(&pragmas)?;
    conn.execute("PRAGMA optimize").await?;
    Ok(pool)
}

/// Milliseconds since the Unix epoch, now.
pub fn now_ms() -> i64 {
    let now = time::OffsetDateTime::now_utc();
    i64::try_from(now.unix_timestamp_nanos() / 1_000_000).unwrap_or(i64::MAX)
}

/// Whether `err` is a UNIQUE constraint violation.
pub fn is_unique_violation(err: &sqlx::Error) -> bool {
    matches!(err, sqlx::Error::Database(e) if e.is_unique_violation())
}

/// Whether `err` was raised by one of the schema's triggers with `message`.
pub fn is_trigger_abort(err: &sqlx::Error, message: &str) -> bool {
    matches!(err, sqlx::Error::Database(e) if e.message().contains(message))
}

/// Start read-then-write transactions with the write lock taken up front, so concurrent
/// writers wait (busy timeout) instead of failing to upgrade a read lock.
pub const BEGIN_WRITE: &str = "BEGIN IMMEDIATE";
