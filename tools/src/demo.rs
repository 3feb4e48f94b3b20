//! `tandem demo`: a self-contained demonstration clinic. Builds the dashboard if it is missing,
//! creates a fresh database, seeds it **through the server's own REST handlers** (sign-in,
//! patients, agents, a prescription derived by the real Z_d derivation and reduction, sessions,
//! approval, start), serves API and dashboard, and runs one real `agent` process per registered
//! agent on a simulated robot, restarting any that exits (with backoff) until Ctrl-C.
//!
//! Owns nothing the API does not: every record is created by a request any client could send.
//! Never fakes agent behaviour — what the dashboard shows live comes from the agent processes.

use std::future::Future;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use anyhow::{Context, bail};
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use lar_core::Msd;
use lar_core::cases::desired_impedance::OneDofCase;
use serde_json::{Value, json};
use tokio::sync::watch;
use tower::ServiceExt;

use server::http::prescriptions::ZETA_MIN;
use server::{AppState, Settings, db};

use crate::cli::DemoArgs;
use crate::workspace::{build_with_cargo, sibling_bin};

/// The demo therapist's sign-in.
pub const DEMO_EMAIL: &str = "therapist@demo.tandem";
/// The demo therapist's password.
pub const DEMO_PASSWORD: &str = "tandem-demo";
/// The thesis's reduced 1-DOF desired impedance (3.29): M_d (kg), B_d (N·s/m), K_d (N/m).
pub const THESIS_1DOF_MBK: [f64; 3] = [3.89, 160.14, 3467.36];

/// One agent process to keep running.
#[derive(Debug, Clone)]
pub struct AgentSpec {
    pub name: String,
    pub role: &'static str,
    pub token: String,
    pub seed: u64,
}

/// What the seeding created (ids are the database's).
#[derive(Debug, Clone)]
pub struct Seeded {
    pub agents: Vec<AgentSpec>,
    /// Patient 1's running TOOL session (prescription derived by the magnitude fit).
    pub tool_session_id: i64,
    /// Patient 3's running TOOL session (the thesis's printed 1-DOF reduction (3.29)).
    pub second_tool_session_id: i64,
    /// Patient 2's TIL session, ready to start (with it, three sessions are live).
    pub til_session_id: i64,
    /// Patient 2's TOOL session after the TIL: startable once the learned prescription is
    /// approved.
    pub later_session_id: i64,
}

/// Run the demo until `shutdown` resolves.
pub async fn run(
    args: DemoArgs,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let web_dir = args.web.dir();
    if let Some(dir) = &web_dir
        && !server::web::is_built(dir)
    {
        if args.no_build_web {
            eprintln!(
                "demo: no dashboard build in {} (--no-build-web given); API only",
                dir.display()
            );
        } else {
            build_web(dir).await?;
        }
    }
    let agent_bin = match &args.agent_bin {
        Some(p) => p.clone(),
        // `agent` next to this `tandem` binary (both land in the same cargo target directory).
        None => sibling_bin("agent")?,
    };
    if !agent_bin.is_file() && args.agent_bin.is_none() {
        // Under `cargo run`, build the agent of the same profile, so `cargo run --release -p
        // tools -- demo` sets everything up.
        build_with_cargo("demo", "agent", &agent_bin).await;
    }
    if !agent_bin.is_file() {
        eprintln!(
            "demo: warning: no agent binary at {} (build it: cargo build --release -p agent); \
             the supervisor will keep retrying",
            agent_bin.display()
        );
    }

    let stamp = db::now_ms() / 1000;
    std::fs::create_dir_all(&args.data_dir)
        .with_context(|| format!("cannot create {}", args.data_dir.display()))?;
    let db_path = args.data_dir.join(format!("demo-{stamp}.db"));
    let spool_root = args.data_dir.join(format!("demo-{stamp}-agents"));
    std::fs::create_dir_all(&spool_root)
        .with_context(|| format!("cannot create {}", spool_root.display()))?;
    let url = format!("sqlite://{}", db_path.display());
    let pool = db::connect(&url).await?;

    let settings = Settings {
        // Plain HTTP on loopback: the browser would not send a Secure cookie back.
        cookie_secure: false,
        ..Settings::production()
    };
    let hashing = settings.password_hashing;
    server::auth::create_therapist(
        &pool,
        DEMO_EMAIL,
        "Demo Therapist",
        DEMO_PASSWORD.to_owned(),
        hashing,
    )
    .await?;
    let state = AppState::new(pool, settings);
    let listener = tokio::net::TcpListener::bind(args.bind)
        .await
        .with_context(|| format!("cannot listen on {}", args.bind))?;
    let addr = listener.local_addr()?;
    let seeded = seed(&state).await?;

    let (stop_tx, stop_rx) = watch::channel(false);
    let server_stop = {
        let mut rx = stop_rx.clone();
        async move {
            let _ = rx.wait_for(|s| *s).await;
        }
    };
    let serving = tokio::spawn(server::run_with_web(
        listener,
        state,
        web_dir.clone(),
        server_stop,
    ));

    let ws = format!("ws://{addr}/api/v1/agents/ws");
    let mut supervisors = Vec::new();
    for spec in &seeded.agents {
        let dir = spool_root.join(&spec.name);
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create {}", dir.display()))?;
        // Every agent gets a loopback UDP address for TIL teleoperation (kept across restarts;
        // the agent announces it in its hello and the server hands it to the TIL peer).
        let til_bind = free_udp_addr()?;
        supervisors.push(tokio::spawn(supervise(
            agent_bin.clone(),
            ws.clone(),
            spec.clone(),
            til_bind,
            dir,
            stop_rx.clone(),
        )));
    }

    println!();
    println!("Tandem demo is running.");
    println!("  dashboard:  http://{addr}/");
    println!("  sign in:    {DEMO_EMAIL} / {DEMO_PASSWORD}");
    println!("  database:   {}", db_path.display());
    println!(
        "  agents:     {} processes of {} (logs in {})",
        seeded.agents.len(),
        agent_bin.display(),
        spool_root.display()
    );
    println!(
        "  sessions:   #{} and #{} TOOL running, #{} TIL ready to start, #{} TOOL after it",
        seeded.tool_session_id,
        seeded.second_tool_session_id,
        seeded.til_session_id,
        seeded.later_session_id
    );
    if web_dir.as_deref().is_none_or(|d| !server::web::is_built(d)) {
        println!("  (no dashboard build: API only)");
    }
    println!("Ctrl-C stops the server and the agents.");
    println!("TANDEM_DEMO_URL=http://{addr}/");

    shutdown.await;
    eprintln!("demo: stopping agents");
    let _ = stop_tx.send(true);
    for s in supervisors {
        let _ = s.await;
    }
    match serving.await {
        Ok(r) => r?,
        Err(e) => bail!("server task failed: {e}"),
    }
    eprintln!("demo: stopped");
    Ok(())
}

/// A free loopback UDP address (the OS picks the port; released for the agent to bind).
fn free_udp_addr() -> anyhow::Result<SocketAddr> {
    let s = std::net::UdpSocket::bind("127.0.0.1:0").context("cannot bind a loopback UDP port")?;
    Ok(s.local_addr()?)
}

/// `npm ci` (when `node_modules` is missing) and `npm run build` in the `web/` directory that
/// contains `dist_dir`.
async fn build_web(dist_dir: &Path) -> anyhow::Result<()> {
    let Some(web) = dist_dir.parent() else {
        bail!("dashboard directory {} has no parent", dist_dir.display());
    };
    if !web.join("package.json").is_file() {
        bail!(
            "no dashboard build in {} and no web/package.json next to it to build one",
            dist_dir.display()
        );
    }
    let mut steps: Vec<&[&str]> = Vec::new();
    if !web.join("node_modules").is_dir() {
        steps.push(&["ci", "--no-audit", "--no-fund"]);
    }
    steps.push(&["run", "build"]);
    for step in steps {
        eprintln!(
            "demo: building the dashboard: (cd {} && npm {})",
            web.display(),
            step.join(" ")
        );
        let status = tokio::process::Command::new("npm")
            .args(step)
            .current_dir(web)
            .stdin(Stdio::null())
            .status()
            .await
            .context("cannot run npm (Node 20 and npm are needed to build the dashboard)")?;
        if !status.success() {
            bail!(
                "npm {} failed in {} ({status})",
                step.join(" "),
                web.display()
            );
        }
    }
    Ok(())
}

/// Keep one agent process running until `stop`; exits are logged and restarted with backoff
/// (0.5 s doubling to 30 s, reset after a minute of uptime). On stop: SIGTERM, then kill after 5 s.
async fn supervise(
    bin: PathBuf,
    ws: String,
    spec: AgentSpec,
    til_bind: SocketAddr,
    dir: PathBuf,
    mut stop: watch::Receiver<bool>,
) {
    let mut backoff = Duration::from_millis(500);
    let log_path = dir.join("agent.log");
    loop {
        if *stop.borrow() {
            return;
        }
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_path);
        let (out, err) = match log.and_then(|f| Ok((f.try_clone()?, f))) {
            Ok((a, b)) => (Stdio::from(a), Stdio::from(b)),
            Err(_) => (Stdio::null(), Stdio::null()),
        };
        let mut cmd = tokio::process::Command::new(&bin);
        cmd.arg("run")
            .args(["--server", &ws, "--token", &spec.token])
            .arg("--spool-dir")
            .arg(&dir)
            .args(["--driver", "sim", "--role", spec.role, "--dof", "1"])
            .args(["--seed", &spec.seed.to_string(), "--clock", "real"])
            // Simulated robots on a shared VM: this machine stalls processes for tens of ms
            // (hypervisor preemption), which the default deadline watchdog (5 consecutive misses,
            // 25 a second) rightly treats as a stalled loop. The demo's agents drive simulated
            // plants, so they tolerate longer stalls, as the process-level tests do; a real
            // robot keeps the defaults.
            .args([
                "--max-consecutive-misses",
                "200",
                "--max-misses-per-s",
                "400",
            ])
            .args(["--peer-timeout-ms", "200"])
            .args(["--til-bind", &til_bind.to_string()])
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .kill_on_drop(true);
        let started = std::time::Instant::now();
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) => {
                tracing::warn!(agent = %spec.name, bin = %bin.display(), error = %e, "cannot start agent");
                if wait_or_stop(&mut stop, backoff).await {
                    return;
                }
                backoff = (backoff * 2).min(Duration::from_secs(30));
                continue;
            }
        };
        tracing::info!(agent = %spec.name, role = spec.role, pid = child.id(), log = %log_path.display(), "agent started");
        let mut stopping = stop.clone();
        let exited = tokio::select! {
            status = child.wait() => Some(status),
            _ = stopping.wait_for(|s| *s) => None,
        };
        let Some(status) = exited else {
            terminate(&mut child, &spec.name).await;
            return;
        };
        tracing::warn!(agent = %spec.name, status = ?status.ok(), log = %log_path.display(), "agent exited; restarting");
        if started.elapsed() > Duration::from_secs(60) {
            backoff = Duration::from_millis(500);
        }
        if wait_or_stop(&mut stop, backoff).await {
            return;
        }
        backoff = (backoff * 2).min(Duration::from_secs(30));
    }
}

/// Sleep `d`, returning true early if `stop` is raised.
async fn wait_or_stop(stop: &mut watch::Receiver<bool>, d: Duration) -> bool {
    let mut waiting = stop.clone();
    tokio::select! {
        () = tokio::time::sleep(d) => {}
        _ = waiting.wait_for(|s| *s) => {}
    }
    *stop.borrow()
}

/// SIGTERM (through `kill`, to avoid an FFI dependency), then SIGKILL after 5 s.
async fn terminate(child: &mut tokio::process::Child, name: &str) {
    if let Some(pid) = child.id() {
        let _ = tokio::process::Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status()
            .await;
        if let Ok(status) = tokio::time::timeout(Duration::from_secs(5), child.wait()).await {
            tracing::info!(agent = %name, status = ?status.ok(), "agent stopped");
            return;
        }
    }
    let _ = child.kill().await;
    tracing::info!(agent = %name, "agent killed");
}

/// Seed the demo clinic through the REST handlers, signed in as the demo therapist.
pub async fn seed(state: &AppState) -> anyhow::Result<Seeded> {
    let app = server::http::app(state.clone());
    let mut api = InProcess { app, cookie: None };
    api.login().await?;

    let names = [
        (
            "Ada Lovelace",
            "1961-03-02",
            "Right arm, screwdriving. In home replay.",
        ),
        (
            "Bram Stoker",
            "1955-11-08",
            "Left arm, screwdriving. TIL session today, home replay afterwards.",
        ),
        (
            "Clara Schumann",
            "1970-09-13",
            "Right arm, screwdriving. In home replay (thesis prescription).",
        ),
    ];
    let mut patients = Vec::new();
    for (name, dob, notes) in names {
        let p = api
            .post(
                "/api/v1/patients",
                json!({"name": name, "date_of_birth": dob, "notes": notes}),
            )
            .await?;
        patients.push(id_of(&p)?);
    }
    let mut agents = Vec::new();
    let mut home = Vec::new();
    for (i, pid) in patients.iter().enumerate() {
        let name = format!("home-{}", i + 1);
        let r = api
            .post(
                "/api/v1/agents",
                json!({"name": name, "role": "home", "patient_id": pid}),
            )
            .await?;
        home.push(id_of(&r["agent"])?);
        agents.push(AgentSpec {
            name,
            role: "home",
            token: token_of(&r)?,
            seed: 11 + i as u64,
        });
    }
    let r = api
        .post(
            "/api/v1/agents",
            json!({"name": "master-1", "role": "master", "patient_id": null}),
        )
        .await?;
    let master = id_of(&r["agent"])?;
    agents.push(AgentSpec {
        name: "master-1".to_owned(),
        role: "master",
        token: token_of(&r)?,
        seed: 21,
    });

    // Patient 1's prescription: Z_d (3.20) of the simulated therapist's arm (Table 3.1 average)
    // on the Table 3.2 teleoperator, reduced to a passive MSD with ζ ≥ ζ_min, by the same
    // `/analysis/desired-impedance` computation the identification job runs.
    let arm = Msd::table_3_1_average();
    let case = OneDofCase::thesis_screwdriving(arm, ZETA_MIN);
    let z_d = api
        .post(
            "/api/v1/analysis/desired-impedance",
            serde_json::to_value(&case)?,
        )
        .await?;
    let desired = &z_d["desired"];
    let axis = |k: &str| {
        desired[k]
            .as_f64()
            .with_context(|| format!("desired impedance without `{k}`"))
    };
    let prescription = api
        .post(
            &format!("/api/v1/patients/{}/prescriptions", patients[0]),
            json!({
                "task": "screwdriving",
                "axes": [{"axis": "y", "m": axis("m")?, "b": axis("b")?, "k": axis("k")?}],
                "z_d": z_d,
                "source_session_id": null,
            }),
        )
        .await?;
    let prescription_id = id_of(&prescription)?;
    api.post(
        &format!("/api/v1/prescriptions/{prescription_id}/approve"),
        json!({}),
    )
    .await?;

    // Patient 3's prescription: the thesis's own 1-DOF reduction (3.29) of the same Z_d,
    // M_d = 3.89 kg, B_d = 160.14 N·s/m, K_d = 3467.36 N/m (ζ = 0.69), filed with that Z_d.
    let thesis = api
        .post(
            &format!("/api/v1/patients/{}/prescriptions", patients[2]),
            json!({
                "task": "screwdriving",
                "axes": [{"axis": "y", "m": THESIS_1DOF_MBK[0], "b": THESIS_1DOF_MBK[1], "k": THESIS_1DOF_MBK[2]}],
                "z_d": z_d,
                "source_session_id": null,
            }),
        )
        .await?;
    let thesis_id = id_of(&thesis)?;
    api.post(
        &format!("/api/v1/prescriptions/{thesis_id}/approve"),
        json!({}),
    )
    .await?;

    let now = db::now_ms();
    let min = 60_000;
    let at = server::http::rfc3339;
    let session =
        |patient: i64, kind: &str, start: i64, end: i64, home: i64, master: Option<i64>| {
            json!({
                "patient_id": patient, "task": "screwdriving", "kind": kind,
                "scheduled_start": at(start), "scheduled_end": at(end),
                "home_agent_id": home, "master_agent_id": master,
            })
        };
    let tool = id_of(
        &api.post(
            "/api/v1/sessions",
            session(
                patients[0],
                "TOOL",
                now - 5 * min,
                now + 55 * min,
                home[0],
                None,
            ),
        )
        .await?,
    )?;
    api.post(&format!("/api/v1/sessions/{tool}/start"), json!({}))
        .await?;
    let second_tool = id_of(
        &api.post(
            "/api/v1/sessions",
            session(
                patients[2],
                "TOOL",
                now - 3 * min,
                now + 57 * min,
                home[2],
                None,
            ),
        )
        .await?,
    )?;
    api.post(&format!("/api/v1/sessions/{second_tool}/start"), json!({}))
        .await?;
    let til = id_of(
        &api.post(
            "/api/v1/sessions",
            session(
                patients[1],
                "TIL",
                now + 2 * min,
                now + 47 * min,
                home[1],
                Some(master),
            ),
        )
        .await?,
    )?;
    let later = id_of(
        &api.post(
            "/api/v1/sessions",
            session(
                patients[1],
                "TOOL",
                now + 50 * min,
                now + 110 * min,
                home[1],
                None,
            ),
        )
        .await?,
    )?;
    Ok(Seeded {
        agents,
        tool_session_id: tool,
        second_tool_session_id: second_tool,
        til_session_id: til,
        later_session_id: later,
    })
}

fn id_of(v: &Value) -> anyhow::Result<i64> {
    v["id"]
        .as_i64()
        .with_context(|| format!("response without an id: {v}"))
}

fn token_of(v: &Value) -> anyhow::Result<String> {
    v["token"]
        .as_str()
        .map(str::to_owned)
        .context("agent registration without a token")
}

/// Requests into the router without a socket, carrying the sign-in cookie.
struct InProcess {
    app: axum::Router,
    cookie: Option<String>,
}

impl InProcess {
    async fn login(&mut self) -> anyhow::Result<()> {
        let req = Request::post("/api/v1/auth/login")
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(
                json!({"email": DEMO_EMAIL, "password": DEMO_PASSWORD}).to_string(),
            ))?;
        let res = self.app.clone().oneshot(req).await?;
        if res.status() != StatusCode::OK {
            bail!("demo sign-in failed: {}", res.status());
        }
        let cookie = res
            .headers()
            .get_all(header::SET_COOKIE)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .find(|v| v.starts_with(server::auth::SESSION_COOKIE))
            .and_then(|v| v.split(';').next())
            .context("sign-in set no session cookie")?;
        self.cookie = Some(cookie.to_owned());
        Ok(())
    }

    async fn post(&mut self, path: &str, body: Value) -> anyhow::Result<Value> {
        let mut req = Request::post(path).header(header::CONTENT_TYPE, "application/json");
        if let Some(c) = &self.cookie {
            req = req.header(header::COOKIE, c);
        }
        let res = self
            .app
            .clone()
            .oneshot(req.body(Body::from(body.to_string()))?)
            .await?;
        let status = res.status();
        let bytes = axum::body::to_bytes(res.into_body(), 16 << 20).await?;
        if !status.is_success() {
            bail!(
                "demo set-up: POST {path} answered {status}: {}",
                String::from_utf8_lossy(&bytes)
            );
        }
        if bytes.is_empty() {
            return Ok(Value::Null);
        }
        Ok(serde_json::from_slice(&bytes)?)
    }
}
