//! `tandem`: the developer tools (`tandem demo`, `tandem bench-ingest`). Parsing, logging set-up
//! and signal handling only; everything else is in the library.

use std::process::ExitCode;

use clap::Parser;
use tools::cli::{BenchIngestArgs, Cli, Command};
use tracing_subscriber::EnvFilter;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Runtime::new() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async {
        match cli.command {
            Command::Demo(args) => tools::demo::run(args, server::shutdown_signal()).await,
            Command::BenchIngest(args) => bench_ingest(&args).await,
            Command::BenchCodec(args) => bench_codec(&args).await,
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

async fn bench_codec(args: &tools::cli::BenchCodecArgs) -> anyhow::Result<()> {
    let report = tools::bench::codec::run(args).await?;
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", report.table());
    }
    Ok(())
}

async fn bench_ingest(args: &BenchIngestArgs) -> anyhow::Result<()> {
    // Interrupted (Ctrl-C, SIGTERM): dropping the run kills the server children (kill_on_drop)
    // and removes the spools and the temporary database, as on every other exit path.
    let reports = match args.database.as_deref() {
        None | Some("") => {
            let report = tokio::select! {
                r = tools::bench::ingest::run(args) => r?,
                () = server::shutdown_signal() => anyhow::bail!("interrupted; the server child was stopped"),
            };
            if args.json {
                println!("{}", serde_json::to_string(&report)?);
            } else {
                print!("{}", report.table());
            }
            vec![report]
        }
        Some(url) if url.starts_with("postgres://") || url.starts_with("postgresql://") => {
            let both = tokio::select! {
                r = tools::bench::ingest::compare(args, url) => r?,
                () = server::shutdown_signal() => anyhow::bail!("interrupted; the server children were stopped"),
            };
            if args.json {
                println!("{}", serde_json::to_string(&both)?);
            } else {
                if let Some(s) = &both.sqlite {
                    println!("{}", s.table());
                }
                print!("{}", both.postgres.table());
            }
            both.sqlite.into_iter().chain([both.postgres]).collect()
        }
        Some(other) => anyhow::bail!(
            "--database must be a postgres:// URL (the default is a fresh SQLite file), got {:?}",
            server::db::redact_url(other)
        ),
    };
    if reports.iter().any(|r| !r.verified) {
        anyhow::bail!("verification failed: acknowledged samples lost, duplicated or not stored");
    }
    Ok(())
}
