//! Tandem hospital server. Only the package exists so far: the clinic (REST API, agent link,
//! recordings, jobs) is built by its own issue. It links `lar-core` so the workspace stays whole.

fn main() {
    eprintln!(
        "tandem server {}: not built yet; use `lar` (package lar-core) for the analysis tools",
        env!("CARGO_PKG_VERSION")
    );
    std::process::exit(2);
}
