//! Benchmarks run as `tandem` subcommands. `codec` times the stored block encoding on a
//! finished database. The load benchmarks start the real server as a child
//! process (so its CPU and memory are measured apart from the load generator) and speaks only
//! its public interfaces: the REST API for set-up, the agent link for load (through the
//! agent's own link client, `agent::server_link`), and the database file for verification.
//! Owns no server or agent logic and must not reach into the server's internals beyond
//! `server::db` queries on the finished database.

pub mod codec;
pub mod ingest;
