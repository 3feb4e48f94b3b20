//! Integration tests: each test starts the real server (`server::run` on 127.0.0.1:0) with a
//! fresh SQLite database in a temporary directory and talks to it over HTTP with `reqwest`.

mod harness;

mod access;
mod audit;
mod auth;
mod notes;
mod openapi;
mod recordings;
mod sessions;
mod validation;
