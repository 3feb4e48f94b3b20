//! The field's own readers, for the export tests: the pinned Python venv of
//! `scripts/checkers-venv.sh` and a runner for its check scripts (`scripts/*_check.py`), which
//! print one JSON verdict line.
#![allow(dead_code)] // each test crate uses a different subset

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The checkers venv's python (built on first use from the pinned requirements).
pub fn checkers_python() -> String {
    let out = Command::new("bash")
        .arg(root().join("scripts/checkers-venv.sh"))
        .output()
        .expect("scripts/checkers-venv.sh runs");
    assert!(
        out.status.success(),
        "scripts/checkers-venv.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).trim().to_owned()
}

/// Run `scripts/<script>` with `args` under `python`; its JSON verdict.
pub fn run_check(python: &str, script: &str, args: &[&std::ffi::OsStr]) -> Value {
    let out = Command::new(python)
        .arg(root().join("scripts").join(script))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("{script} runs: {e}"));
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.trim()).unwrap_or_else(|e| {
        panic!(
            "{script} printed no JSON ({e}): {text} {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}
