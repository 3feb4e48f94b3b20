//! `kill -9` of the real `server serve` process in the middle of a TOOL recording, with a real
//! `agent run --server …` process replaying the thesis's 1-DOF desired impedance: the agent
//! keeps replaying on its last validated prescription and spools; the server restarts on the
//! same database file and port, the agent reconnects and resends, and the recording is one
//! continuous run of samples — nothing the server acknowledged before the kill is lost, nothing
//! is stored twice.
//!
//! Needs `target/debug/agent` (`cargo build -p agent`; `scripts/test.sh` builds the workspace
//! first). The server binary is this package's own (`CARGO_BIN_EXE_server`).

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use reqwest::StatusCode;

mod common;
use common::procs::*;
use common::*;

/// The thesis's 1-DOF desired impedance (M_d, B_d, K_d), section 3.4.
const THESIS_ZD: [f64; 3] = [3.89, 160.14, 3467.36];
/// Generous bound for anything a loaded 2-core VM does (process start, reconnect, resend).
const SLOW: Duration = Duration::from_secs(60);

/// Poll until the stored seqs of `sid` include every seq below `n`.
async fn wait_all_below(pool: &server::db::Db, sid: i64, n: u64) -> Vec<(i64, i64, i64)> {
    let end = Instant::now() + SLOW;
    loop {
        let rows = block_rows(pool, sid).await;
        let have: BTreeSet<u64> = rows.iter().map(|r| r.0.unsigned_abs()).collect();
        if (0..n).all(|q| have.contains(&q)) {
            return rows;
        }
        assert!(
            Instant::now() < end,
            "batches below {n} not all stored after {SLOW:?}: {} rows",
            rows.len()
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sigkilled_server_restarted_on_its_database_loses_and_duplicates_no_sample() {
    let c = clinic().await;
    let addr = free_tcp();
    let log = c._dir.path().join("server.log");
    let srv = ServerProc::start(&c.db_url, addr, &log).await;
    let s = srv.handle();
    let t = therapist(&c, &s, "kill9@clinic.test").await;
    let pid = prescribe(&t.client, &s, t.patient_id, THESIS_ZD).await;
    let spool = c.spool_dir.join("home");
    let mut home = AgentProc::spawn(&s.ws_url(), &t.home_token, &spool, "home", None);
    home.wait("prescription", SLOW, |v| {
        v["event"] == "prescription" && v["prescription_id"] == pid
    });
    let (st, body) = create_session(&t.client, &s, t.patient_id, "TOOL", t.home_id, None).await;
    assert_eq!(st, StatusCode::CREATED, "{body}");
    let sid = body["id"].as_i64().expect("id");
    let (st, body) = start_session(&t.client, &s, sid).await;
    assert_eq!(st, StatusCode::OK, "{body}");
    let started = home.session_event("session_start", sid, SLOW);
    assert_eq!(started["mode"], "tool", "{started}");
    assert_eq!(started["sample_offset"], 0, "{started}");

    // Several seconds of upload (30 batches of 0.1 s committed), then SIGKILL — preferably
    // while a batch is in flight (spooled, not yet acked: sent, being committed, or committed
    // with its ack on the way), so that the restart has a batch to resend and, when it was
    // committed, to recognise as a duplicate. Polled for up to 5 s; killed regardless then.
    wait_blocks(&c.pool, sid, 30, SLOW).await;
    let polling = Instant::now();
    while spool_state(&spool, sid).1.is_empty() && polling.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_micros(500));
    }
    let before = block_rows(&c.pool, sid).await;
    srv.kill9();
    let lost = home.wait("server_link lost", SLOW, |v| {
        v["event"] == "server_link" && v["connected"] == false
    });
    let lost_at = home.seen.len();
    assert_eq!(lost["session_id"], sid, "{lost}");
    assert_eq!(
        lost["policy"], "tool_continues_on_last_validated_prescription",
        "{lost}"
    );

    // What the server acknowledged: the agent deletes a spooled batch only on its ack, and no
    // ack arrives after the link is lost. `next` is read before the listing, so every batch
    // below it was on disk before: one no longer there was acked.
    let (next_at_kill, unacked, rejected) = spool_state(&spool, sid);
    assert!(rejected.is_empty(), "refused before the kill: {rejected:?}");
    let acked: Vec<u64> = (0..next_at_kill).filter(|q| !unacked.contains(q)).collect();
    // The database as the crash left it (the test's own connection on the same file).
    let at_kill = block_rows(&c.pool, sid).await;
    let committed: BTreeSet<u64> = at_kill.iter().map(|r| r.0.unsigned_abs()).collect();
    let lost_acks: Vec<u64> = acked
        .iter()
        .copied()
        .filter(|q| !committed.contains(q))
        .collect();
    assert!(
        lost_acks.is_empty(),
        "acknowledged but not in the database after kill -9: {lost_acks:?}"
    );
    assert_eq!(
        &at_kill[..before.len()],
        &before[..],
        "committed rows unchanged"
    );
    assert!(committed.iter().all(|&q| q < next_at_kill), "{committed:?}");
    let committed_unacked = unacked.iter().filter(|q| committed.contains(q)).count();
    println!(
        "at the kill: {} batches acked, {} committed, {} unacked in the spool ({committed_unacked} of them committed; next seq {next_at_kill})",
        acked.len(),
        committed.len(),
        unacked.len()
    );

    // The server is gone: the agent keeps its loop and spools. Wait for 2 s of new batches.
    let end = Instant::now() + SLOW;
    let next_at_restart = loop {
        let (next, _, _) = spool_state(&spool, sid);
        if next >= next_at_kill + 20 {
            break next;
        }
        assert!(
            Instant::now() < end,
            "the agent stopped spooling: next {next}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };

    // Restart on the same database file and port.
    let srv = ServerProc::start(&c.db_url, addr, &log).await;
    let s = srv.handle();
    home.wait("server_link back", SLOW, |v| {
        v["event"] == "server_link" && v["connected"] == true && v["session_id"] == sid
    });
    // While the server was gone the agent neither ended, restarted nor refused the session.
    let outage: Vec<&serde_json::Value> = home.seen[lost_at..]
        .iter()
        .take_while(|v| v["event"] != "server_link")
        .collect();
    assert!(
        outage
            .iter()
            .all(|v| !["session_end", "session_start", "refused"]
                .contains(&v["event"].as_str().unwrap_or(""))),
        "session state changed during the outage: {outage:?}"
    );
    // The spool is resent; the replay keeps recording on the restarted server.
    let resent = wait_all_below(&c.pool, sid, next_at_restart).await;
    wait_blocks(&c.pool, sid, resent.len() + 10, SLOW).await;
    stop_session(&t.client, &s, sid).await;
    let end = home.session_event("session_end", sid, SLOW);
    println!("TOOL session end: {end}");
    assert_eq!(end["outcome"], "completed", "{end}");
    assert_tool_end(&end, &home.seen);
    home.command("stop");
    let summary = home.event("summary", SLOW);
    assert_eq!(summary["spooled_batches"], 0, "{summary}");

    // One continuous recording: seq 0, 1, 2, … and each block starting where the last ended.
    let rows = block_rows(&c.pool, sid).await;
    let mut next_sample = 0;
    for (i, &(seq, first, n)) in rows.iter().enumerate() {
        assert_eq!(
            seq,
            i64::try_from(i).expect("fits"),
            "seq continues: {rows:?}"
        );
        assert_eq!(first, next_sample, "block {seq}: gap or overlap: {rows:?}");
        next_sample = first + n;
    }
    assert_eq!(
        &rows[..at_kill.len()],
        &at_kill[..],
        "pre-kill rows unchanged"
    );
    // Sample by sample: indices 0, 1, 2, … and the agent's loop clock t_s = index / 1 kHz.
    let (channels, samples) = stored_samples(&c.pool, sid).await;
    assert_eq!(channels, ["t_s", "y_m", "fy_n", "target_y_m", "shaping"]);
    for (i, (index, v)) in samples.iter().enumerate() {
        assert_eq!(*index, i as u64, "sample index continues");
        assert!(
            (v[0] - i as f64 * 1e-3).abs() < 1e-9,
            "t_s of sample {i}: {v:?}"
        );
    }
    let stored = samples.len() as u64;
    // Every cycle of the loop is stored, or was in a batch that reached the server after the
    // stop and was refused (the session had ended; kept in `spool/rejected/`, never resent).
    let cycles = end["cycles"].as_u64().expect("cycles");
    let after_stop = rejected_samples(&spool);
    assert_eq!(stored + after_stop, cycles, "{end}");

    // The CSV export of the same recording: one row per sample, t = index / 1 kHz, the values
    // exactly the stored ones.
    let csv = recording_csv(&t.client, &s, sid).await;
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("t,y,fy"));
    let mut n_rows = 0usize;
    for (i, line) in lines.enumerate() {
        let f: Vec<f64> = line
            .split(',')
            .map(|x| x.parse().expect("a number"))
            .collect();
        assert!((f[0] - i as f64 * 1e-3).abs() < 1e-9, "CSV row {i}: {line}");
        assert_eq!(
            [f[1], f[2]],
            [samples[i].1[1], samples[i].1[2]],
            "CSV row {i}"
        );
        n_rows += 1;
    }
    assert_eq!(n_rows as u64, stored);

    // The robot while the server was gone, from its telemetry (the samples of the batches
    // spooled during the outage). The documented policy: a TOOL replay continues on the last
    // validated prescription under the local supervisor — the measured position follows the
    // target impedance model, which the patient's force keeps moving. A loop that tripped
    // (tolerated above: only after a VM stall) stays in its latched safe state from the trip
    // on instead: not driving, the target model held at the task zero, no reset.
    let by_seq = |q: u64| rows[usize::try_from(q).expect("fits")];
    let from = usize::try_from(by_seq(next_at_kill).1).expect("fits");
    let to = {
        let (_, first, n) = by_seq(next_at_restart - 1);
        usize::try_from(first + n).expect("fits")
    };
    let window = &samples[from..to];
    let err: Vec<f64> = window.iter().map(|(_, v)| (v[1] - v[3]).abs()).collect();
    let rms_mm = (err.iter().map(|e| e * e).sum::<f64>() / err.len() as f64).sqrt() * 1e3;
    let target_span_mm = {
        let (lo, hi) = window
            .iter()
            .fold((f64::MAX, f64::MIN), |(lo, hi), (_, v)| {
                (lo.min(v[3]), hi.max(v[3]))
            });
        (hi - lo) * 1e3
    };
    let peak_force_n = window.iter().map(|(_, v)| v[2].abs()).fold(0.0, f64::max);
    println!(
        "outage: samples {from}..{to} ({} s), tracking rms {rms_mm:.4} mm, target span {target_span_mm:.3} mm, peak patient force {peak_force_n:.2} N",
        (to - from) as f64 / 1e3
    );
    println!(
        "recording: {} blocks, {stored} samples of {cycles} cycles, {after_stop} refused after the stop",
        rows.len()
    );
    // The loop's cycle is the sample index (offset 0: the agent never restarted).
    let trip_cycle = home
        .seen
        .iter()
        .find(|v| v["event"] == "trip")
        .map(|v| usize::try_from(v["cycle"].as_u64().expect("trip cycle")).expect("fits"));
    assert_eq!(trip_cycle.is_some(), end["tripped"] == true, "{end}");
    match trip_cycle.filter(|&c| c < to) {
        // Driving through the whole outage (a trip, if any, came after it).
        None => {
            assert!(
                rms_mm < 0.2,
                "replay tracking during the outage: {rms_mm} mm"
            );
            assert!(
                target_span_mm > 1e-4,
                "the target model moved during the outage: {target_span_mm} mm"
            );
            println!("the replay went on through the outage");
        }
        Some(c) => {
            // From the cycle after the trip on: not driving, target at the task zero.
            let held = &samples[(c + 1).max(from)..to];
            assert!(
                held.iter().all(|(_, v)| v[3] == 0.0),
                "not driving after the trip: target held at the task zero"
            );
            assert!(
                home.seen.iter().all(|v| v["event"] != "reset"),
                "the trip stayed latched"
            );
            println!(
                "tripped at sample {c} (VM stall): the safe state held for {} of the outage's samples",
                held.len()
            );
        }
    }
}
