//! What the tools' tests share: the workspace's other binaries.
#![allow(dead_code)] // each test crate uses a different subset

use std::path::PathBuf;

/// The workspace's `server` binary next to the test executable's directory
/// (`target/debug/server`): `cargo test -p tools` does not build other packages' binaries
/// (`cargo test --workspace` does).
pub fn server_exe() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/debug");
    let p = dir.join(format!("server{}", std::env::consts::EXE_SUFFIX));
    assert!(
        p.exists(),
        "{} is missing: run `cargo build -p server` before `cargo test -p tools`",
        p.display()
    );
    p
}
