//! `server`: boots the Tandem hospital server. Parsing, logging set-up and signal handling
//! only; everything else is in the library.

use std::io::BufRead;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use server::config::{AdminCommand, Cli, Command, ServeArgs, Settings};
use server::{AppState, db};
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
            Command::Serve(args) => serve(args).await,
            Command::Admin(AdminCommand::CreateTherapist { email, name, db }) => {
                create_therapist(&email, &name, &db.database_url).await
            }
            Command::Admin(AdminCommand::SetPassword { email, db }) => {
                set_password(&email, &db.database_url).await
            }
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

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let pool = db::connect(&args.db.database_url).await?;
    let backend = pool.backend_name();
    let listener = tokio::net::TcpListener::bind(args.bind)
        .await
        .with_context(|| format!("cannot listen on {}", args.bind))?;
    tracing::info!(addr = %listener.local_addr()?, database = %db::redact_url(&args.db.database_url), backend, "serving");
    let mut link = server::agents::LinkSettings::default();
    link.ingest.max_group_batches = args.ingest_max_group_batches as usize;
    link.ingest.checkpoint_interval = std::time::Duration::from_millis(args.ingest_checkpoint_ms);
    let state = AppState::with_link(
        pool,
        Settings::from_serve_args(&args),
        link,
        server::live::LiveSettings::default(),
    );
    if let Some(url) = &args.nats_url {
        if backend == "sqlite" {
            tracing::warn!(
                "--nats-url with a SQLite database: replicas need a shared PostgreSQL database"
            );
        }
        let replica = args.replica_id.clone().unwrap_or_else(|| {
            // Unique without configuration: host, pid (repeats across containers) and a
            // random suffix.
            let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "server".to_owned());
            let suffix: u32 = rand::random();
            format!("{host}-{}-{suffix:08x}", std::process::id())
        });
        let cluster = server::cluster::Cluster::connect(url, &replica, &state.metrics).await?;
        cluster
            .attach(&state.agents, &state.live, state.agents.shutdown_signal())
            .await?;
        tracing::info!(nats = %url, replica = %replica, "replica of a cluster");
    }
    let web_dir = args.web.dir();
    if let Some(dir) = &web_dir
        && !server::web::is_built(dir)
    {
        tracing::warn!(dir = %dir.display(), "no dashboard build there (npm ci && npm run build in web/); serving the API only at its routes");
    }
    server::run_with_web(listener, state, web_dir, server::shutdown_signal()).await?;
    tracing::info!("stopped");
    Ok(())
}

/// One line of standard input, without its line break.
fn read_password(email: &str) -> anyhow::Result<String> {
    eprintln!("password for {email} (one line on standard input):");
    let mut password = String::new();
    std::io::stdin()
        .lock()
        .read_line(&mut password)
        .context("cannot read the password from standard input")?;
    Ok(password.trim_end_matches(['\r', '\n']).to_owned())
}

async fn set_password(email: &str, database_url: &str) -> anyhow::Result<()> {
    let password = read_password(email)?;
    let (id, revoked) = server::auth::set_password(
        &db::connect(database_url).await?,
        email,
        password,
        Settings::production().password_hashing,
    )
    .await?;
    println!(
        "password of therapist {id} <{}> set; browser sessions ended, {revoked} API token(s) revoked",
        email.trim()
    );
    Ok(())
}

async fn create_therapist(email: &str, name: &str, database_url: &str) -> anyhow::Result<()> {
    let password = read_password(email)?;
    let id = server::auth::create_therapist(
        &db::connect(database_url).await?,
        email,
        name,
        password,
        Settings::production().password_hashing,
    )
    .await?;
    println!("created therapist {id} <{}>", email.trim());
    Ok(())
}
