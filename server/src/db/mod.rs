//! Storage: the database (SQLite or PostgreSQL, chosen by the URL at start), its pools, the
//! embedded migrations (top-level `migrations/sqlite/` and `migrations/postgres/`, one history
//! per backend reaching the same schema) and every query the server runs, one submodule per
//! table group. No module outside `db` builds SQL, and nothing here formats SQL from values.
//!
//! Two dialects, one set of functions: each function matches on [`Pool`]. Where both backends
//! accept the same SQL (`$1`, `$2`, … placeholders, which SQLite reads as `?1`, `?2`), it is
//! written once and run on either through [`on_pool!`]; where they differ, the two arms sit
//! side by side. The SQLite arms that were compile-checked (`sqlx::query!`, offline data in
//! the workspace `.sqlx/`) stay so; the PostgreSQL arms are runtime queries, checked by running
//! the server's test suite on PostgreSQL (`scripts/with-postgres.sh`). One enum rather than a
//! trait object: the set of backends is closed, and a match keeps both dialects of a query in
//! one place for review.
//!
//! SQLite writers take turns ([`Db::writing`]): SQLite has one writer at a time and its busy
//! handler polls with growing sleeps, so a REST write competing with the telemetry group
//! commits, which hold the write lock almost back to back at 500 agents, lost the race for
//! seconds and failed at the busy timeout. Every write function here, and the ingest writer for
//! each group, first waits in one FIFO queue (a fair `tokio::sync::Mutex`), so a write waits at
//! most for the writes queued before it, each a short transaction. Reads go to a read-only pool
//! ([`Db::read`]) and never wait for writers (WAL): a write that bypassed the queue would fail
//! there at once instead of racing. On PostgreSQL the queue is not needed ([`Db`]).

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
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, bail};
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Executor, PgPool, SqliteConnection, SqlitePool};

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

/// The database, SQLite or PostgreSQL (chosen by the URL's scheme at start), cheap to clone.
///
/// SQLite: a read-only pool for queries, a pool for writes and the writers' FIFO queue.
/// PostgreSQL: one pool; writers do not queue (row locks and MVCC; several replicas share the
/// database), and the multi-statement write transactions serialise on one transaction-level
/// advisory lock instead ([`BeginWrite`]), which is what SQLite's `BEGIN IMMEDIATE` gives them.
#[derive(Debug, Clone)]
pub struct Db {
    backend: Backend,
}

#[derive(Debug, Clone)]
enum Backend {
    Sqlite {
        read: SqlitePool,
        write: SqlitePool,
        writers: Arc<tokio::sync::Mutex<()>>,
    },
    Postgres(PgPool),
}

/// One backend's pool, for one query. Functions here match on it, with the two dialects side
/// by side, or run the same `$N`-placeholder SQL on either through [`on_pool!`].
#[derive(Debug, Clone, Copy)]
pub enum Pool<'a> {
    Sqlite(&'a SqlitePool),
    Postgres(&'a PgPool),
}

/// Run `$body` with `$p` bound to whichever pool `$pool` ([`Pool`]) holds: for SQL both
/// backends accept as written (`$1`, `$2`, … placeholders, which SQLite reads as `?1`, `?2`).
#[macro_export]
macro_rules! on_pool {
    ($pool:expr, |$p:ident| $body:expr) => {
        match $pool {
            $crate::db::Pool::Sqlite($p) => $body,
            $crate::db::Pool::Postgres($p) => $body,
        }
    };
}
pub use crate::on_pool;

/// One writer's turn: the write pool, for as long as this lives. Hold it for one short
/// transaction or statement, never across anything slow.
#[derive(Debug)]
pub struct WriteTurn<'a> {
    pool: Pool<'a>,
    _turn: Option<tokio::sync::MutexGuard<'a, ()>>,
}

impl WriteTurn<'_> {
    pub fn pool(&self) -> Pool<'_> {
        self.pool
    }
}

/// Key of the PostgreSQL advisory lock the multi-statement write transactions take.
const PG_WRITE_LOCK: i64 = 0x7461_6e64_656d_0001;

/// A write transaction with the write lock taken up front: SQLite's `BEGIN IMMEDIATE` (the
/// database's one write lock, so concurrent writers wait instead of failing to upgrade a read
/// lock); on PostgreSQL a transaction holding [`PG_WRITE_LOCK`], so read-then-write
/// transactions exclude each other across replicas as they do on SQLite.
pub(crate) trait BeginWrite {
    type Database: sqlx::Database;
    async fn begin_write(&self) -> sqlx::Result<sqlx::Transaction<'static, Self::Database>>;
}

impl BeginWrite for SqlitePool {
    type Database = sqlx::Sqlite;
    async fn begin_write(&self) -> sqlx::Result<sqlx::Transaction<'static, sqlx::Sqlite>> {
        self.begin_with(BEGIN_WRITE).await
    }
}

impl BeginWrite for PgPool {
    type Database = sqlx::Postgres;
    async fn begin_write(&self) -> sqlx::Result<sqlx::Transaction<'static, sqlx::Postgres>> {
        let mut tx = self.begin().await?;
        sqlx::query("SELECT pg_advisory_xact_lock($1)")
            .bind(PG_WRITE_LOCK)
            .execute(&mut *tx)
            .await?;
        Ok(tx)
    }
}

impl Db {
    /// The pool for reads.
    pub fn read(&self) -> Pool<'_> {
        match &self.backend {
            Backend::Sqlite { read, .. } => Pool::Sqlite(read),
            Backend::Postgres(p) => Pool::Postgres(p),
        }
    }

    /// Wait for this writer's turn (first come, first served; immediate on PostgreSQL).
    pub async fn writing(&self) -> WriteTurn<'_> {
        match &self.backend {
            Backend::Sqlite { write, writers, .. } => WriteTurn {
                _turn: Some(writers.lock().await),
                pool: Pool::Sqlite(write),
            },
            Backend::Postgres(p) => WriteTurn {
                _turn: None,
                pool: Pool::Postgres(p),
            },
        }
    }

    /// The write pool, for a connection of its own (the ingest writer, which takes its turn
    /// per group through [`Db::writing`] all the same).
    pub fn write_pool(&self) -> Pool<'_> {
        match &self.backend {
            Backend::Sqlite { write, .. } => Pool::Sqlite(write),
            Backend::Postgres(p) => Pool::Postgres(p),
        }
    }

    /// `"sqlite"` or `"postgres"`.
    pub fn backend_name(&self) -> &'static str {
        match &self.backend {
            Backend::Sqlite { .. } => "sqlite",
            Backend::Postgres(_) => "postgres",
        }
    }

    /// Close the pools (graceful shutdown).
    pub async fn close(&self) {
        match &self.backend {
            Backend::Sqlite { read, write, .. } => {
                read.close().await;
                write.close().await;
            }
            Backend::Postgres(p) => p.close().await,
        }
    }

    /// A trivial query: the database answers.
    pub async fn ping(&self) -> sqlx::Result<()> {
        on_pool!(self.read(), |p| sqlx::query("SELECT 1")
            .execute(p)
            .await
            .map(drop))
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

/// Open and migrate the database at `url`: `sqlite://…` (the file and its directory are
/// created if needed) or `postgres://…` / `postgresql://…` (the database must exist).
pub async fn connect(url: &str) -> anyhow::Result<Db> {
    if url.starts_with("postgres://") || url.starts_with("postgresql://") {
        connect_postgres(url).await
    } else if url.starts_with("sqlite:") {
        connect_sqlite(url).await
    } else {
        bail!(
            "database URL {:?} is neither sqlite://… nor postgres://…",
            redact_url(url)
        )
    }
}

async fn connect_postgres(url: &str) -> anyhow::Result<Db> {
    let options = PgConnectOptions::from_str(url)
        .with_context(|| format!("bad database URL {:?}", redact_url(url)))?;
    let pool = PgPoolOptions::new()
        .max_connections(16)
        .acquire_timeout(Duration::from_secs(10))
        .connect_with(options)
        .await
        .with_context(|| format!("cannot open database {:?}", redact_url(url)))?;
    sqlx::migrate!("../migrations/postgres")
        .run(&pool)
        .await
        .context("database migration failed")?;
    Ok(Db {
        backend: Backend::Postgres(pool),
    })
}

/// `url` with any password replaced by `***`, for messages.
pub fn redact_url(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    let Some((userinfo, host)) = rest.split_once('@') else {
        return url.to_owned();
    };
    match userinfo.split_once(':') {
        Some((user, _)) => format!("{scheme}://{user}:***@{host}"),
        None => url.to_owned(),
    }
}

/// Every pooled connection gets WAL, `synchronous=FULL` and foreign keys, and is refused if it
/// does not report them back; the read pool's connections are read-only.
async fn connect_sqlite(url: &str) -> anyhow::Result<Db> {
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
    sqlx::migrate!("../migrations/sqlite")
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
        backend: Backend::Sqlite {
            read,
            write,
            writers: Arc::new(tokio::sync::Mutex::new(())),
        },
    })
}

/// A job that must run on one replica at a time (the scheduler; an identification job):
/// its lease, held while this lives. On SQLite there is one server per database, so the lease
/// is always granted; on PostgreSQL it is a session-level advisory lock
/// (`pg_try_advisory_lock`) on a connection of its own, detached from the pool, so the lock
/// goes with the connection: released when the lease is dropped, or by PostgreSQL when the
/// replica holding it dies.
#[derive(Debug)]
pub enum Lease {
    Local,
    Postgres(sqlx::PgConnection),
}

/// The scheduler's lease key.
pub const SCHEDULER_LEASE: i64 = 0x7461_6e64_656d_0002;

/// The lease key of session `session_id`'s identification job: `2⁴⁰ + id`, a range of its
/// own (session and transaction advisory locks share one key space; [`PG_WRITE_LOCK`] and
/// [`SCHEDULER_LEASE`] are far above it).
pub fn identification_lease(session_id: i64) -> i64 {
    (1_i64 << 40) + session_id.rem_euclid(1_i64 << 40)
}

/// The lease key of session `session_id`'s live identification: `2⁴¹ + id`.
pub fn live_identification_lease(session_id: i64) -> i64 {
    (1_i64 << 41) + session_id.rem_euclid(1_i64 << 40)
}

impl Db {
    /// The lease of `key` if no other replica holds it (see [`Lease`]).
    pub async fn try_lease(&self, key: i64) -> sqlx::Result<Option<Lease>> {
        match &self.backend {
            Backend::Sqlite { .. } => Ok(Some(Lease::Local)),
            Backend::Postgres(pool) => {
                let mut conn = pool.acquire().await?;
                let got: bool = sqlx::query_scalar("SELECT pg_try_advisory_lock($1)")
                    .bind(key)
                    .fetch_one(&mut *conn)
                    .await?;
                // Detached only when the lock is ours (it then lives and dies with this
                // connection); a refused try hands the connection back to the pool.
                Ok(got.then(|| Lease::Postgres(conn.detach())))
            }
        }
    }
}

impl Lease {
    /// Whether the lease still holds (its connection answers).
    pub async fn is_held(&mut self) -> bool {
        match self {
            Self::Local => true,
            Self::Postgres(conn) => sqlx::query("SELECT 1").execute(&mut *conn).await.is_ok(),
        }
    }

    /// Give the lease back now.
    pub async fn release(self) {
        if let Self::Postgres(conn) = self {
            use sqlx::Connection;
            let _ = conn.close().await;
        }
    }
}

/// Create an empty PostgreSQL database `name` (lower-case letters, digits and `_` only; it
/// is an identifier, not a value, so it is checked and quoted rather than bound) on the server
/// that `base_url` (a `postgres://` URL of any database there) points to, and return its URL.
/// For tests and benches, each with a database of its own.
pub async fn create_postgres_database(base_url: &str, name: &str) -> anyhow::Result<String> {
    use sqlx::Connection;
    if name.is_empty()
        || !name
            .bytes()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == b'_')
    {
        bail!("database name {name:?}: only a-z, 0-9 and _ allowed");
    }
    let options = PgConnectOptions::from_str(base_url)
        .with_context(|| format!("bad database URL {:?}", redact_url(base_url)))?;
    let mut conn = sqlx::PgConnection::connect_with(&options)
        .await
        .with_context(|| format!("cannot reach {:?}", redact_url(base_url)))?;
    conn.execute(format!("CREATE DATABASE \"{name}\"").as_str())
        .await
        .with_context(|| format!("cannot create database {name}"))?;
    conn.close().await?;
    let mut url = url_without_database(base_url);
    url.push('/');
    url.push_str(name);
    Ok(url)
}

/// `postgres://user:pw@host:port/db?opts` → `postgres://user:pw@host:port` (query dropped).
fn url_without_database(url: &str) -> String {
    let (scheme, rest) = url.split_once("://").unwrap_or(("postgres", url));
    let rest = rest.split(['?']).next().unwrap_or(rest);
    let authority = rest.split('/').next().unwrap_or(rest);
    format!("{scheme}://{authority}")
}

/// The database URL a test should use, in `dir` for SQLite: a fresh PostgreSQL database on
/// the server of `TANDEM_TEST_POSTGRES_URL` when that is set (the test matrix of
/// `scripts/test.sh`), else `sqlite://DIR/data/tandem.db`.
pub async fn test_database_url(dir: &std::path::Path) -> String {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    match std::env::var("TANDEM_TEST_POSTGRES_URL") {
        Ok(base) if !base.is_empty() => {
            let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.subsec_nanos());
            let name = format!("tandem_test_{}_{n}_{nanos}", std::process::id());
            match create_postgres_database(&base, &name).await {
                Ok(url) => url,
                Err(e) => panic!("TANDEM_TEST_POSTGRES_URL is set but {e:#}"),
            }
        }
        _ => format!("sqlite://{}/data/tandem.db", dir.display()),
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_are_redacted_from_database_urls() {
        assert_eq!(
            redact_url("postgres://tandem:s3cret@db.lan:5432/tandem"),
            "postgres://tandem:***@db.lan:5432/tandem"
        );
        assert_eq!(
            redact_url("postgres://tandem@db.lan/tandem"),
            "postgres://tandem@db.lan/tandem"
        );
        assert_eq!(redact_url("sqlite://data/x.db"), "sqlite://data/x.db");
    }

    #[test]
    fn the_database_part_of_a_postgres_url_is_replaced() {
        assert_eq!(
            url_without_database("postgres://u:p@h:5433/postgres?sslmode=disable"),
            "postgres://u:p@h:5433"
        );
        assert_eq!(url_without_database("postgres://h"), "postgres://h");
    }

    #[tokio::test]
    async fn an_unknown_database_scheme_is_refused_naming_the_url() {
        let err = connect("mysql://u:pw@h/db").await.expect_err("refused");
        let text = format!("{err:#}");
        assert!(text.contains("neither sqlite"), "{text}");
        let err = create_postgres_database("postgres://h/x", "Bad-Name")
            .await
            .expect_err("bad name");
        assert!(format!("{err:#}").contains("only a-z"), "{err:#}");
    }
}
