//! Tandem home agent. Only the package exists so far: the 1 kHz loop, drivers and safety layer
//! are built by their own issue. It links `lar-core` so the workspace stays whole.

fn main() {
    eprintln!(
        "tandem agent {}: not built yet; use `lar` (package lar-core) for the analysis tools",
        env!("CARGO_PKG_VERSION")
    );
    std::process::exit(2);
}
