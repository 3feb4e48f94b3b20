//! `agent run` as real processes: a TIL pair over 127.0.0.1 on the real clock, and the CLI's
//! handling of a TOOL run and of a rejected prescription. No timing is asserted.

use std::io::{BufRead, BufReader, Write};
use std::process::{Command, Stdio};
use std::time::Duration;

use serde_json::Value;

const AGENT: &str = env!("CARGO_BIN_EXE_agent");
const KEY: &str = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff";

fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .expect("bind")
        .local_addr()
        .expect("addr")
        .port()
}

fn summary(lines: &[String]) -> Value {
    let last = lines.last().expect("a summary line");
    let v: Value = serde_json::from_str(last).expect("JSON");
    assert_eq!(v["event"], "summary", "{last}");
    v
}

/// `agent run` on one end of a real-clock TIL link over loopback, with `key`.
fn spawn_til(role: &str, bind: u16, peer: u16, key: &str) -> std::process::Child {
    Command::new(AGENT)
        .args([
            "run", "--driver", "sim", "--role", role, "--mode", "til", "--dof", "1",
        ])
        .args(["--bind", &format!("127.0.0.1:{bind}")])
        .args(["--peer", &format!("127.0.0.1:{peer}")])
        .args([
            "--session-id",
            "7",
            "--key-hex",
            key,
            "--clock",
            "real",
            "--no-realtime",
        ])
        .args(["--seconds", "30"])
        // This shared 2-core VM preempts processes for several ms (see the bench figures):
        // the test checks the link, not the host's timing, so the timing guards are wide.
        .args([
            "--peer-timeout-ms",
            "1000",
            "--max-consecutive-misses",
            "500",
        ])
        .args(["--max-misses-per-s", "900"])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn agent")
}

/// A thread collecting `child`'s stdout lines.
fn reader(child: &mut std::process::Child) -> std::thread::JoinHandle<Vec<String>> {
    let out = child.stdout.take().expect("stdout");
    std::thread::spawn(move || {
        BufReader::new(out)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    })
}

#[test]
fn mismatched_til_keys_are_reported_not_silently_dropped() {
    let (pm, ph) = (free_port(), free_port());
    let other = "ff".repeat(32);
    let mut master = spawn_til("master", pm, ph, KEY);
    let mut home = spawn_til("home", ph, pm, &other);
    let (rm, rh) = (reader(&mut master), reader(&mut home));
    std::thread::sleep(Duration::from_millis(1500));
    for c in [&mut master, &mut home] {
        let stdin = c.stdin.as_mut().expect("stdin");
        stdin.write_all(b"stop\n").expect("write stop");
        stdin.flush().expect("flush");
    }
    let (sm, sh) = (master.wait().expect("master"), home.wait().expect("home"));
    assert!(sm.code().is_some() && sh.code().is_some());
    for (name, lines) in [
        ("master", rm.join().expect("lines")),
        ("home", rh.join().expect("lines")),
    ] {
        let warned = lines
            .iter()
            .filter(|l| l.contains("\"event\":\"peer_auth_failed\""))
            .count();
        assert_eq!(warned, 1, "{name}: reported once: {}", lines.join("\n"));
        let s = summary(&lines);
        assert!(
            s["teleop"]["stats"]["bad_mac"].as_u64() > Some(0),
            "{name}: {s}"
        );
        assert!(
            !lines.iter().any(|l| l.contains("\"event\":\"driving\"")),
            "{name} never drives on an unauthenticated link"
        );
    }
}

#[test]
fn two_agent_processes_run_til_over_loopback() {
    let (pm, ph) = (free_port(), free_port());
    let mut master = spawn_til("master", pm, ph, KEY);
    let mut home = spawn_til("home", ph, pm, KEY);
    let (rm, rh) = (reader(&mut master), reader(&mut home));
    std::thread::sleep(Duration::from_secs(2));
    for c in [&mut master, &mut home] {
        let stdin = c.stdin.as_mut().expect("stdin");
        stdin.write_all(b"stop\n").expect("write stop");
        stdin.flush().expect("flush");
    }
    let (sm, sh) = (master.wait().expect("master"), home.wait().expect("home"));
    assert!(sm.success() && sh.success());
    let (lm, lh) = (rm.join().expect("lines"), rh.join().expect("lines"));
    println!("master: {}\nhome: {}", lm.join("\n"), lh.join("\n"));
    for (name, lines) in [("master", &lm), ("home", &lh)] {
        let s = summary(lines);
        assert_eq!(s["exit"], "Stopped", "{name}");
        assert_eq!(s["tripped"], false, "{name}: {s}");
        let packets = s["peer_packets"].as_u64().expect("count");
        assert!(packets > 100, "{name} received {packets} packets");
        assert_eq!(s["teleop"]["stats"]["bad_mac"], 0);
        assert!(
            lines.iter().any(|l| l.contains("\"event\":\"driving\"")),
            "{name} started driving"
        );
    }
}

#[test]
fn cli_tool_run_on_the_sim_clock_prints_a_summary() {
    let out = Command::new(AGENT)
        .args([
            "run",
            "--role",
            "home",
            "--mode",
            "tool",
            "--impedance",
            "3.89,160.14,3467.36",
        ])
        .args([
            "--seconds",
            "3",
            "--clock",
            "sim",
            "--no-realtime",
            "--seed",
            "2",
        ])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("run");
    assert!(out.status.success());
    let lines: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_owned)
        .collect();
    let s = summary(&lines);
    assert_eq!(s["cycles"], 3000);
    assert_eq!(s["tripped"], false);
    assert!(s["tracking_error_mm"]["max"].as_f64().expect("max") < 5.0);
}

#[test]
fn cli_rejects_a_low_damping_prescription_naming_the_field() {
    let out = Command::new(AGENT)
        .args([
            "run",
            "--role",
            "home",
            "--mode",
            "tool",
            "--impedance",
            "3.89,50,3467.36",
        ])
        .args(["--seconds", "1", "--clock", "sim", "--no-realtime"])
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("run");
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("impedance.damping_n_s_m") && err.contains("0.6"),
        "{err}"
    );
    assert!(out.stdout.is_empty(), "nothing ran");
}

#[test]
fn cli_pair_on_the_sim_clock_records_the_identify_csv() {
    let dir = std::env::temp_dir().join(format!("tandem-agent-pair-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    let csv = dir.join("til.csv");
    let out = Command::new(AGENT)
        .args([
            "run",
            "--role",
            "pair",
            "--mode",
            "til",
            "--dof",
            "2",
            "--seconds",
            "4",
        ])
        .args(["--clock", "sim", "--no-realtime", "--seed", "3", "--record"])
        .arg(&csv)
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<String> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_owned)
        .collect();
    let s = summary(&lines);
    assert_eq!(s["master"]["tripped"], false, "{s}");
    assert_eq!(s["home"]["tripped"], false, "{s}");
    assert_eq!(s["record"]["rows"], 4000);
    let text = std::fs::read_to_string(&csv).expect("renamed into place");
    assert!(text.starts_with("t,x,y,fx,fy\n"));
    assert_eq!(text.lines().count(), 4001);
    assert!(!dir.join("til.csv.partial").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
