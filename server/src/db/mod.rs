//! Storage: the SQLite pool, its pragmas, the embedded migrations (top-level `migrations/`) and
//! every query the server runs, one submodule per table group. All SQL lives here and is
//! compile-checked (`sqlx::query!`; offline data in the workspace `.sqlx/`). No module outside
//! `db` builds SQL, and nothing here formats SQL from values.
//!
//! Writers take turns ([`Db::writing`]): SQLite has one writer at a time and its busy handler
//! polls with growing sleeps, so a REST write competing with the telemetry group commits,
//! which hold the write lock almost back to back at 500 agents, lost the race for seconds and
//! failed at the busy timeout. Every write function here, and the ingest writer for each
//! group, first waits in one FIFO queue (a fair `tokio::sync::Mutex`), so a write waits at most
//! for the writes queued before it, each a short transaction. Reads go to a read-only pool
//! ([`Db`] derefs to it) and never wait for writers (WAL): a write that bypassed the queue
//! would fail there at once instead of racing.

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

use std::ops::Deref;
use std::str::FromStr;
use std::sync::Arc;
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

/// The database: a read-only pool for queries (what `Db` derefs to), a pool for writes and
/// the writers' FIFO queue. Cheap to clone.
#[derive(Debug, Clone)]
pub struct Db {
    read: SqlitePool,
    write: SqlitePool,
    writers: Arc<tokio::sync::Mutex<()>>,
}

/// One writer's turn: the write pool, for as long as this lives. Hold it for one short
/// transaction or statement, never across anything slow.
#[derive(Debug)]
pub struct WriteTurn<'a> {
    pool: &'a SqlitePool,
    _turn: tokio::sync::MutexGuard<'a, ()>,
}

impl WriteTurn<'_> {
    pub fn pool(&self) -> &SqlitePool {
        self.pool
    }
}

impl Deref for Db {
    type Target = SqlitePool;
    fn deref(&self) -> &SqlitePool {
        &self.read
    }
}

impl Db {
    /// Wait for this writer's turn (first come, first served).
    pub async fn writing(&self) -> WriteTurn<'_> {
        WriteTurn {
            _turn: self.writers.lock().await,
            pool: &self.write,
        }
    }

    /// The write pool, for a connection of its own (the ingest writer, which takes its turn
    /// per group through [`Db::writing`] all the same).
    pub fn write_pool(&self) -> &SqlitePool {
        &self.write
    }

    /// Close both pools (graceful shutdown).
    pub async fn close(&self) {
        self.read.close().await;
        self.write.close().await;
    }
}

fn check_each_connection(options: SqlitePoolOptions) -> SqlitePoolOptions {
    options.after_connect(|conn, _meta| {
        Box::pin(async move {
            let pragmas = read_pragmas(conn).await?;
            check_pragmas(&pragmas).map_err(|e| sqlx::Error::Configuration(e.into()))?;
            Ok(())
        })
    })
}

/// Open (creating the file and its directory if needed) and migrate the database at `url`.
/// Every pooled connection gets WAL, `synchronous=FULL` and foreign keys, and is refused if it
/// does not report them back; the read pool's connections are read-only.
pub async fn connect(url: &str) -> anyhow::Result<Db> {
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
    // Writes are one at a time anyway; two connections let the ingest writer detach one of
    // its own while a REST write still has one. One stays open so the WAL index exists for
    // the read-only connections.
    let write = check_each_connection(
        SqlitePoolOptions::new()
            .max_connections(2)
            .min_connections(1),
    )
    .connect_with(options.clone())
    .await
    .with_context(|| format!("cannot open database {url:?}"))?;
    sqlx::migrate!("../migrations")
        .run(&write)
        .await
        .context("database migration failed")?;
    let read = check_each_connection(SqlitePoolOptions::new().max_connections(8))
        .connect_with(options.read_only(true).create_if_missing(false))
        .await
        .with_context(|| format!("cannot open database {url:?} for reading"))?;
    // Loud start-up check on a pooled connection of each pool as well.
    for pool in [&write, &read] {
        let mut conn = pool.acquire().await?;
        let pragmas = read_pragmas(&mut conn).await?;
        check_pragmas(&pragmas)?;
    }
    write.acquire().await?.execute("PRAGMA optimize").await?;
    Ok(Db {
        read,
        write,
        writers: Arc::new(tokio::sync::Mutex::new(())),
    })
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
