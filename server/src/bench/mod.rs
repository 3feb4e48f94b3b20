//! Load benchmarks run as `server` subcommands. Each starts the real server as a child
//! process (so its CPU and memory are measured apart from the load generator) and speaks only
//! its public interfaces: the REST API for set-up, the agent link for load, and the database
//! file for verification. Owns no server logic and must not reach into the server's internals
//! beyond `crate::db` queries on the finished database.

pub mod ingest;
