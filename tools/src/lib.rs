//! Tandem developer tools, kept out of the production binaries: the `tandem` command.
//!
//! - [`demo`] (`tandem demo`): a self-contained demonstration clinic: fresh database seeded
//!   through the server's REST handlers, the server in-process, real `agent` processes.
//! - [`bench`] (`tandem bench-ingest`): load benchmarks against a `server serve` child,
//!   driven by the agent's own link client.
//!
//! [`cli`] holds the command line; [`workspace`] finds (and under `cargo run` builds) the
//! sibling `server` and `agent` binaries. `main.rs` only parses, sets up logging and signals,
//! and calls into here. Depends on `server`, `agent` and `lar-core` as libraries; neither of
//! them depends on this crate.

pub mod bench;
pub mod cli;
pub mod demo;
pub mod workspace;
