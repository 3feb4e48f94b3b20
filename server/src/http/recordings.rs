//! `GET /sessions/{id}/recording?format=csv|mcap`: a session's telemetry, streamed.
//!
//! - `csv`: the `lar identify` session CSV of the task's axes (`t,y,fy` or `t,x,y,fx,fy`),
//!   built from the channels `<a>_m` and `f<a>_n` (`lar_core::cases::channels`); `t` is the
//!   sample index over the recording's sample rate (the loop's own clock, uniform by
//!   construction). Values are written in Rust's shortest round-trip form, so parsing the CSV
//!   gives back exactly the stored samples.
//! - `mcap`: every recorded channel as its own MCAP channel (topic `/<channel name>`, `json`
//!   messages `{"value": x}`, each channel with its JSON Schema), log time = session start +
//!   index / rate in nanoseconds (the uploading agent's loop clock: the master's in TIL, whose
//!   upload holds both sides, `slave_*` for the patient's; the home agent's in TOOL), zstd
//!   chunks with CRCs, and one `Metadata` record `tandem.session` (session, kind, task, patient
//!   pseudonym, prescription and its version, agents, software version), so Foxglove and
//!   Lichtblick open and plot it and the field's readers check it
//!   (`server/tests/mcap_conformance.rs` with the Python `mcap` reader).
//!
//! A blocking producer reads the blocks a page at a time and writes the file through a bounded
//! channel into the response body, so a long session is never held in memory.

use std::collections::BTreeMap;
use std::io::Write;

use axum::body::{Body, Bytes};
use axum::extract::State;
use axum::http::header;
use axum::response::Response;
use lar_core::cases::channels;
use serde::Deserialize;
use tokio::sync::mpsc;

use super::error::{ApiError, ErrorBody};
use super::extract::{ApiPath, ApiQuery};
use super::sessions::own_session;
use crate::AppState;
use crate::db;
use crate::recording::Block;

/// Blocks per database page.
const PAGE: i64 = 32;
/// Bytes per body chunk.
const CHUNK: usize = 64 * 1024;

#[derive(Debug, Deserialize, utoipa::IntoParams)]
pub struct RecordingQuery {
    /// "csv" (default) or "mcap".
    pub format: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Csv,
    Mcap,
}

/// The session's recording as the `lar identify` CSV or as MCAP.
#[utoipa::path(get, path = "/sessions/{id}/recording", tag = "sessions",
    params(("id" = i64, Path, description = "Session id"), RecordingQuery),
    security(("cookie" = []), ("bearer" = [])),
    responses((status = 200, description = "text/csv or application/x-mcap, streamed"),
        (status = 400, body = ErrorBody), (status = 401, body = ErrorBody),
        (status = 404, body = ErrorBody, description = "No such session, or no recording"),
        (status = 409, body = ErrorBody, description = "CSV: the recording lacks the task's position/force channels"),
        (status = 422, body = ErrorBody)))]
pub async fn export(
    State(state): State<AppState>,
    caller: crate::auth::Caller,
    ApiPath(id): ApiPath<i64>,
    ApiQuery(q): ApiQuery<RecordingQuery>,
) -> Result<Response, ApiError> {
    let format = match q.format.as_deref().unwrap_or("csv") {
        "csv" => Format::Csv,
        "mcap" => Format::Mcap,
        other => {
            return Err(ApiError::invalid(
                "format",
                format!("must be \"csv\" or \"mcap\", got {other:?}"),
            ));
        }
    };
    let session = own_session(
        &state,
        caller,
        id,
        "recording.export",
        "GET /api/v1/sessions/{id}/recording",
    )
    .await?;
    let Some(layout) = db::recording_export::layout(&state.db, id).await? else {
        return Err(ApiError::NotFound("recording"));
    };
    let names: Vec<String> = serde_json::from_str(&layout.channels)
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("recording {id}: channel list: {e}")))?;
    let axes = db::tasks::by_id(&state.db, session.task_id)
        .await?
        .map(|t| t.axis_names())
        .unwrap_or_default();
    let start_ns = u64::try_from(session.started_ms.unwrap_or(layout.created_ms))
        .unwrap_or(0)
        .saturating_mul(1_000_000);
    let plan = match format {
        Format::Csv => {
            let refs: Vec<&str> = axes.iter().map(String::as_str).collect();
            let cols = channels::axis_columns(&names, &refs).map_err(|missing| {
                ApiError::Conflict(format!(
                    "the recording has no channel `{missing}`; CSV export needs {}",
                    refs.iter()
                        .flat_map(|a| [channels::position(a), channels::force(a)])
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            })?;
            Plan::Csv {
                header: channels::csv_header(&refs),
                columns: cols
                    .iter()
                    .map(|c| c.0)
                    .chain(cols.iter().map(|c| c.1))
                    .collect(),
            }
        }
        Format::Mcap => Plan::Mcap {
            channels: names.clone(),
            start_ns,
            metadata: mcap_metadata(&state, &session).await?,
        },
    };
    let (tx, mut rx) = mpsc::channel::<std::io::Result<Bytes>>(4);
    let db = state.db.clone();
    let rate_hz = layout.sample_rate_hz;
    let handle = tokio::runtime::Handle::current();
    tokio::task::spawn_blocking(move || {
        let mut sink = ChunkSink {
            tx: tx.clone(),
            buf: Vec::with_capacity(CHUNK),
        };
        let result = produce(&handle, &db, id, rate_hz, names.len(), &plan, &mut sink);
        match result.and_then(|()| sink.flush()) {
            Ok(()) => {}
            Err(e) => {
                tracing::warn!(session_id = id, error = %e, "recording export aborted");
                let _ = tx.blocking_send(Err(e));
            }
        }
    });
    let stream = futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx));
    let (content_type, ext) = match format {
        Format::Csv => ("text/csv; charset=utf-8", "csv"),
        Format::Mcap => ("application/x-mcap", "mcap"),
    };
    Response::builder()
        .header(header::CONTENT_TYPE, content_type)
        .header(
            header::CONTENT_DISPOSITION,
            format!("attachment; filename=\"session-{id}.{ext}\""),
        )
        .body(Body::from_stream(stream))
        .map_err(|e| ApiError::Internal(anyhow::anyhow!("response: {e}")))
}

#[derive(Debug)]
enum Plan {
    Csv {
        header: String,
        columns: Vec<usize>,
    },
    Mcap {
        channels: Vec<String>,
        start_ns: u64,
        metadata: BTreeMap<String, String>,
    },
}

/// The `tandem.session` metadata of an MCAP export. The patient is named by a pseudonym
/// (`patient-<id>`), never by name.
async fn mcap_metadata(
    state: &AppState,
    s: &crate::clinic::Session,
) -> Result<BTreeMap<String, String>, ApiError> {
    let task = db::tasks::by_id(&state.db, s.task_id)
        .await?
        .map(|t| t.code)
        .unwrap_or_default();
    let mut m = BTreeMap::new();
    m.insert("session_id".to_owned(), s.id.to_string());
    m.insert("kind".to_owned(), s.kind.as_str().to_owned());
    m.insert("task".to_owned(), task);
    m.insert("patient".to_owned(), format!("patient-{}", s.patient_id));
    if let Some(pid) = s.prescription_id {
        m.insert("prescription_id".to_owned(), pid.to_string());
        if let Some(p) = db::prescriptions::get(&state.db, pid).await? {
            m.insert("prescription_version".to_owned(), p.version.to_string());
        }
    }
    if let Some(a) = s.home_agent_id {
        m.insert("home_agent_id".to_owned(), a.to_string());
    }
    if let Some(a) = s.master_agent_id {
        m.insert("master_agent_id".to_owned(), a.to_string());
    }
    m.insert(
        "clock".to_owned(),
        "the uploading agent's loop: session start + sample index / sample rate".to_owned(),
    );
    m.insert(
        "software".to_owned(),
        format!("tandem-server {}", env!("CARGO_PKG_VERSION")),
    );
    Ok(m)
}

/// A `Write` that hands the body out in chunks of about [`CHUNK`] bytes; it blocks while the
/// client is slow (bounded channel), and fails once the client has gone.
struct ChunkSink {
    tx: mpsc::Sender<std::io::Result<Bytes>>,
    buf: Vec<u8>,
}

impl Write for ChunkSink {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(data);
        if self.buf.len() >= CHUNK {
            self.flush()?;
        }
        Ok(data.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let chunk = Bytes::from(std::mem::replace(&mut self.buf, Vec::with_capacity(CHUNK)));
        self.tx
            .blocking_send(Ok(chunk))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "client went away"))
    }
}

fn io_err(e: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

/// Visit every block of the recording in sequence order, a page at a time.
fn for_each_block(
    handle: &tokio::runtime::Handle,
    db: &crate::db::Db,
    session_id: i64,
    n_channels: usize,
    mut visit: impl FnMut(&Block) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let mut after = -1;
    loop {
        let page = handle
            .block_on(db::recording_export::blocks_after(
                db, session_id, after, PAGE,
            ))
            .map_err(io_err)?;
        let Some(last) = page.last() else {
            return Ok(());
        };
        after = last.seq;
        for row in &page {
            let block = Block::decode(&row.data).map_err(io_err)?;
            if block.columns.len() != n_channels {
                return Err(io_err(format!(
                    "block {} has {} channels, the recording {n_channels}",
                    row.seq,
                    block.columns.len()
                )));
            }
            visit(&block)?;
        }
    }
}

fn produce(
    handle: &tokio::runtime::Handle,
    db: &crate::db::Db,
    session_id: i64,
    rate_hz: f64,
    n_channels: usize,
    plan: &Plan,
    sink: &mut ChunkSink,
) -> std::io::Result<()> {
    match plan {
        Plan::Csv { header, columns } => {
            writeln!(sink, "{header}")?;
            for_each_block(handle, db, session_id, n_channels, |block| {
                let mut line = String::with_capacity(16 * (columns.len() + 1));
                for i in 0..block.n_samples() {
                    line.clear();
                    let t = (block.first_sample + i as u64) as f64 / rate_hz;
                    use std::fmt::Write as _;
                    let _ = write!(line, "{t}");
                    for &c in columns {
                        let _ = write!(line, ",{}", block.columns[c][i]);
                    }
                    line.push('\n');
                    sink.write_all(line.as_bytes())?;
                }
                Ok(())
            })
        }
        Plan::Mcap {
            channels,
            start_ns,
            metadata,
        } => {
            let mut writer = mcap::WriteOptions::new()
                .compression(Some(mcap::Compression::Zstd))
                .disable_seeking(true)
                .library("tandem-server")
                .create(mcap::write::NoSeek::new(&mut *sink))
                .map_err(io_err)?;
            let mut ids = Vec::with_capacity(channels.len());
            for name in channels {
                let schema = writer
                    .add_schema(
                        &format!("tandem.{name}"),
                        "jsonschema",
                        br#"{"type":"object","properties":{"value":{"type":["number","null"]}},"required":["value"]}"#,
                    )
                    .map_err(io_err)?;
                let mut meta = BTreeMap::new();
                meta.insert("sample_rate_hz".to_owned(), rate_hz.to_string());
                let id = writer
                    .add_channel(schema, &format!("/{name}"), "json", &meta)
                    .map_err(io_err)?;
                ids.push(id);
            }
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: "tandem.session".to_owned(),
                    metadata: metadata.clone(),
                })
                .map_err(io_err)?;
            let period_ns = 1e9 / rate_hz;
            let mut msg = String::with_capacity(48);
            for_each_block(handle, db, session_id, n_channels, |block| {
                for i in 0..block.n_samples() {
                    let index = block.first_sample + i as u64;
                    let log_time = start_ns + (index as f64 * period_ns).round() as u64;
                    for (c, &channel_id) in ids.iter().enumerate() {
                        let v = block.columns[c][i];
                        msg.clear();
                        use std::fmt::Write as _;
                        if v.is_finite() {
                            let _ = write!(msg, "{{\"value\":{v}}}");
                        } else {
                            msg.push_str("{\"value\":null}");
                        }
                        writer
                            .write_to_known_channel(
                                &mcap::records::MessageHeader {
                                    channel_id,
                                    sequence: u32::try_from(index).unwrap_or(u32::MAX),
                                    log_time,
                                    publish_time: log_time,
                                },
                                msg.as_bytes(),
                            )
                            .map_err(io_err)?;
                    }
                }
                Ok(())
            })?;
            writer.finish().map_err(io_err)?;
            Ok(())
        }
    }
}
