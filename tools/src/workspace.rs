//! The other binaries of this cargo workspace, found next to the running `tandem` binary (all
//! of a profile land in the same `target/<profile>/` directory), and built with cargo when
//! missing and running under `cargo run` (which sets `CARGO`).

use std::path::{Path, PathBuf};
use std::process::Stdio;

use anyhow::{Context, bail};

/// `name` (plus the platform's executable suffix) next to the running executable.
pub fn sibling_bin(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the running executable")?;
    let Some(dir) = exe.parent() else {
        bail!("{} has no parent directory", exe.display());
    };
    Ok(dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX)))
}

/// Under `cargo run`, build package `package` so that `bin` (a sibling of this binary, see
/// [`sibling_bin`]) exists, in the same profile (`--release` when `bin` is in a `release`
/// directory). Does nothing outside cargo; failures are reported on stderr, not fatal
/// (`what` names the caller in the messages).
pub async fn build_with_cargo(what: &str, package: &str, bin: &Path) {
    let Ok(cargo) = std::env::var("CARGO") else {
        return;
    };
    let release = bin
        .parent()
        .and_then(Path::file_name)
        .is_some_and(|d| d == "release");
    let mut args = vec!["build", "-p", package];
    if release {
        args.push("--release");
    }
    eprintln!("{what}: building the {package}: cargo {}", args.join(" "));
    match tokio::process::Command::new(cargo)
        .args(&args)
        .stdin(Stdio::null())
        .status()
        .await
    {
        Ok(s) if s.success() => {}
        Ok(s) => eprintln!("{what}: cargo {} failed ({s})", args.join(" ")),
        Err(e) => eprintln!("{what}: cannot run cargo: {e}"),
    }
}
