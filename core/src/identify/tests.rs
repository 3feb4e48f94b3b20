//! Identification on simulated sessions (crate::sim) with known arm impedance.

use super::*;
use crate::sim::{
    AxisConfig, Msd, SessionConfig, VoluntaryCorrection, simulate_peg_in_hole,
    simulate_screwdriving,
};

/// A simulated 1-DOF session: (position, force) at 1 kHz. `voluntary_ratio` is the corrective
/// stiffness as a fraction of K, acting after a 180 ms reflex delay.
fn session(
    arm: Msd,
    voluntary_ratio: f64,
    seed: u64,
    seconds: f64,
    amplitude_n: (f64, f64),
) -> (Vec<f64>, Vec<f64>) {
    let voluntary = (voluntary_ratio > 0.0).then_some(VoluntaryCorrection {
        stiffness_n_m: voluntary_ratio * arm.k_n_m,
        delay_s: 0.18,
    });
    let axis = AxisConfig::screwdriving(arm, voluntary);
    let s = simulate_screwdriving(&SessionConfig::new(seconds, seed), &axis, amplitude_n)
        .expect("simulates");
    let a = &s.axes[0];
    (a.position_m.clone(), a.force_n.clone())
}

fn assert_within(est: &AxisIdentification, arm: Msd, tol: f64, what: &str) {
    for (name, e, t) in [
        ("M", est.m, arm.m_kg),
        ("B", est.b, arm.b_n_s_m),
        ("K", est.k, arm.k_n_m),
    ] {
        let rel = (e - t).abs() / t;
        assert!(
            rel <= tol,
            "{what}: {name} = {e:.4} vs true {t} ({:.1} %)",
            100.0 * rel
        );
    }
}

const SESSION_3: (f64, f64, f64) = (2.61, 53.23, 1543.95);

fn arm(p: (f64, f64, f64)) -> Msd {
    Msd::arm(p.0, p.1, p.2).expect("valid arm")
}

#[test]
fn thesis_method_recovers_the_table_3_1_arm_within_15_percent() {
    let truth = Msd::table_3_1_average();
    let cfg = IdentifyConfig::default();
    for seed in 1..=3 {
        let (p, f) = session(truth, 0.0, seed, 60.0, (3.0, 15.0));
        let est = identify_axis("y", &p, &f, 1000.0, Method::Thesis, &cfg).expect("identifies");
        assert!(
            est.n_total >= 15,
            "seed {seed}: only {} onsets",
            est.n_total
        );
        assert!(est.vaf >= 95.0 && (100..=1000).contains(&est.window_ms));
        assert_within(&est, truth, 0.15, &format!("thesis, seed {seed}"));
    }
}

#[test]
fn pooled_recovers_arms_within_5_percent_with_voluntary_correction() {
    let cfg = IdentifyConfig::default();
    for (truth, seed) in [
        (Msd::table_3_1_average(), 1),
        (Msd::table_3_1_average(), 2),
        (Msd::table_3_1_average(), 3),
        (arm(SESSION_3), 1),
        (arm(SESSION_3), 2),
    ] {
        let (p, f) = session(truth, 0.25, seed, 60.0, (3.0, 15.0));
        let (kin, onsets) = prepare_axis("y", &p, &f, 1000.0, &cfg).expect("prepares");
        let est = pooled_estimate("y", &kin, &onsets, &cfg.pooled).expect("identifies");
        let what = format!("pooled, {truth:?}, seed {seed}");
        assert_within(&est.result, truth, 0.05, &what);
        assert!(est.result.reliable, "{what}: not reliable");
        // The correction is found where it is: ~180 ms, ~K/4.
        let delay = est.correction_delay_s.expect("correction detected");
        assert!((delay - 0.18).abs() <= 0.02, "{what}: delay {delay}");
        let kc = est.correction_stiffness_n_m.expect("correction detected");
        assert!(
            (kc / (0.25 * truth.k_n_m) - 1.0).abs() < 0.15,
            "{what}: K_c {kc}"
        );
    }
}

#[test]
fn pooled_is_accurate_without_voluntary_correction_and_drops_the_term() {
    let cfg = IdentifyConfig::default();
    let truth = Msd::table_3_1_average();
    for seed in 1..=2 {
        let (p, f) = session(truth, 0.0, seed, 60.0, (3.0, 15.0));
        let (kin, onsets) = prepare_axis("y", &p, &f, 1000.0, &cfg).expect("prepares");
        let est = pooled_estimate("y", &kin, &onsets, &cfg.pooled).expect("identifies");
        assert_within(&est.result, truth, 0.05, &format!("pooled, seed {seed}"));
        assert_eq!(est.correction_delay_s, None);
        let ci = est.result.ci95;
        assert!(
            ci.k[0] < truth.k_n_m && truth.k_n_m < ci.k[1],
            "K CI {:?}",
            ci.k
        );
    }
}

#[test]
fn no_usable_perturbations_is_not_reliable() {
    let cfg = IdentifyConfig::default();
    let truth = Msd::table_3_1_average();
    // No pushes at all: nothing but sensor noise and sway — no onset, an Infeasible error.
    let (p, f) = session(truth, 0.0, 5, 20.0, (0.0, 1e-9));
    let err = identify_axis("y", &p, &f, 1000.0, Method::Pooled, &cfg).expect_err("no onsets");
    assert!(
        matches!(err, LarError::Infeasible { ref field, .. } if field == "y"),
        "{err}"
    );
    // Two pushes in 7 s: an estimate, but not a reliable one.
    let (p, f) = session(truth, 0.0, 5, 7.0, (10.0, 15.0));
    let est = identify_axis("y", &p, &f, 1000.0, Method::Pooled, &cfg).expect("estimates");
    assert!(
        est.n_total >= 2 && est.n_positive < MIN_RELIABLE_PERTURBATIONS,
        "{est:?}"
    );
    assert!(!est.reliable);
    // Feeble pushes: barely above noise.
    let (p, f) = session(truth, 0.0, 6, 30.0, (0.8, 1.2));
    match identify_axis("y", &p, &f, 1000.0, Method::Pooled, &cfg) {
        Ok(est) => assert!(!est.reliable, "{est:?}"),
        Err(e) => assert!(matches!(e, LarError::Infeasible { .. }), "{e}"),
    }
}

#[test]
fn two_dof_axes_are_identified_independently() {
    let x_arm = arm((3.379, 25.15, 980.552));
    let y_arm = arm((0.518, 12.96, 112.617));
    let s = simulate_peg_in_hole(
        &SessionConfig::new(60.0, 4),
        &AxisConfig::peg_in_hole_x(x_arm, None),
        &AxisConfig::peg_in_hole_y(y_arm, None),
        (5.0, 15.0),
    )
    .expect("simulates");
    let cfg = IdentifyConfig::default();
    for (name, truth) in [("x", x_arm), ("y", y_arm)] {
        let a = s.axis(name).expect("axis");
        let est = identify_axis(
            name,
            &a.position_m,
            &a.force_n,
            1000.0,
            Method::Pooled,
            &cfg,
        )
        .expect("identifies");
        assert!(est.n_total >= 7, "{name}: {} onsets", est.n_total);
        assert_within(&est, truth, 0.15, &format!("2-DOF {name}"));
    }
}

#[test]
fn onsets_follow_the_pushes() {
    let truth = Msd::table_3_1_average();
    let axis = AxisConfig::screwdriving(truth, None);
    let s =
        simulate_screwdriving(&SessionConfig::new(30.0, 2), &axis, (3.0, 15.0)).expect("simulates");
    let a = &s.axes[0];
    let cfg = IdentifyConfig::default();
    let (_, onsets) = prepare_axis("y", &a.position_m, &a.force_n, 1000.0, &cfg).expect("ok");
    // Every detected onset lies within 250 ms (a slow rise) of a true push onset, and pushes are not
    // double-counted.
    for &i in &onsets {
        let t = i as f64 / 1000.0;
        let nearest = a
            .push_onsets_s
            .iter()
            .map(|p| (p - t).abs())
            .fold(f64::INFINITY, f64::min);
        assert!(nearest < 0.25, "onset at {t} s is {nearest} s from a push");
    }
    assert!(onsets.len() <= a.push_onsets_s.len());
}

#[test]
#[ignore = "exploration table; run with --release --ignored --nocapture"]
fn explore() {
    let arms = [
        Msd::table_3_1_average(),
        arm((1.48, 60.87, 1085.8)),
        arm(SESSION_3),
    ];
    let cfg = IdentifyConfig::default();
    for truth in arms {
        for vol in [0.0, 0.25] {
            for seed in 1..=3 {
                let (p, f) = session(truth, vol, seed, 60.0, (3.0, 15.0));
                let (kin, on) = prepare_axis("y", &p, &f, 1000.0, &cfg).expect("prep");
                let t = thesis_method("y", &kin, &on, &cfg).map(|t| t.result);
                let q = pooled_estimate("y", &kin, &on, &cfg.pooled);
                let pct = |e: f64, t: f64| 100.0 * (e / t - 1.0);
                let line = |r: &AxisIdentification| {
                    format!(
                        "M {:+.1}% B {:+.1}% K {:+.1}%",
                        pct(r.m, truth.m_kg),
                        pct(r.b, truth.b_n_s_m),
                        pct(r.k, truth.k_n_m)
                    )
                };
                println!(
                    "{truth:?} vol {vol} seed {seed} n {} | thesis {} | pooled {}",
                    on.len(),
                    t.as_ref()
                        .map(|r| format!("Tw {} {}", r.window_ms, line(r)))
                        .unwrap_or_else(|e| e.to_string()),
                    q.as_ref()
                        .map(|r| {
                            let c = r.result.ci95;
                            let covers = |ci: [f64; 2], t: f64| ci[0] <= t && t <= ci[1];
                            format!(
                                "{} tau {:?} rel {} CI covers M/B/K {}/{}/{}",
                                line(&r.result),
                                r.correction_delay_s,
                                r.result.reliable,
                                covers(c.m, truth.m_kg),
                                covers(c.b, truth.b_n_s_m),
                                covers(c.k, truth.k_n_m)
                            )
                        })
                        .unwrap_or_else(|e| e.to_string()),
                );
            }
        }
    }
}

#[test]
#[ignore = "diagnostics; run with --release --ignored --nocapture"]
fn diag() {
    let truth = Msd::table_3_1_average();
    let mut cfg = IdentifyConfig::default();
    let env = |k: &str| std::env::var(k).ok();
    if let Some(v) = env("POOL_DRIFT") {
        cfg.pooled.drift_corner_hz = v.parse().ok();
    }
    if let Some(v) = env("POOL_STEP") {
        cfg.pooled.delay_step_ms = v.parse().expect("step");
    }
    if let Some(v) = env("POOL_REFINE") {
        cfg.pooled.delay_refine_step_ms = v.parse().expect("refine");
    }
    if env("POOL_TREND").is_some() {
        cfg.pooled.per_window_trend = true;
    }
    if let Some(v) = env("POOL_WIN") {
        cfg.pooled.window_ms = v.parse().expect("win");
    }
    let variant = std::env::var("DIAG").unwrap_or_default();
    let seeds: u64 = std::env::var("SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(16);
    let vol: f64 = std::env::var("VOL")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0.25);
    for seed in 1..=seeds {
        let voluntary = (vol > 0.0).then_some(VoluntaryCorrection {
            stiffness_n_m: vol * truth.k_n_m,
            delay_s: env("DELAY").and_then(|d| d.parse().ok()).unwrap_or(0.18),
        });
        let mut axis = AxisConfig::screwdriving(truth, voluntary);
        let mut sc = SessionConfig::new(60.0, seed);
        if variant.contains("nosway") {
            axis.sway.rms_n = 0.0;
        }
        if variant.contains("nonoise") {
            sc.sensors.force_noise_rms_n = 0.0;
            sc.sensors.force_resolution_n = 0.0;
            sc.sensors.encoder_counts_per_rev = 1e12;
        }
        let s = simulate_screwdriving(&sc, &axis, (3.0, 15.0)).expect("sim");
        let a = &s.axes[0];
        let (kin, on) = prepare_axis("y", &a.position_m, &a.force_n, 1000.0, &cfg).expect("prep");
        let t = thesis_method("y", &kin, &on, &cfg).map(|t| t.result);
        let t0 = std::time::Instant::now();
        let q = pooled_estimate("y", &kin, &on, &cfg.pooled).expect("pooled");
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let pct = |e: f64, t: f64| 100.0 * (e / t - 1.0);
        let line = |r: &AxisIdentification| {
            format!(
                "M {:+6.1} B {:+6.1} K {:+6.1}",
                pct(r.m, truth.m_kg),
                pct(r.b, truth.b_n_s_m),
                pct(r.k, truth.k_n_m)
            )
        };
        let c = q.result.ci95;
        let cov = |ci: [f64; 2], t: f64| u8::from(ci[0] <= t && t <= ci[1]);
        println!(
            "seed {seed:2} n {:2} | thesis {} | pooled {} tau {:?} kc {:?} gain {:.3} rel {} cov {}{}{} {ms:.1}ms",
            on.len(),
            t.as_ref().map(line).unwrap_or_else(|e| e.to_string()),
            line(&q.result),
            q.correction_delay_s,
            q.correction_stiffness_n_m
                .map(|k| (k / truth.k_n_m * 1000.0).round() / 1000.0),
            q.correction_rss_gain,
            q.result.reliable,
            cov(c.m, truth.m_kg),
            cov(c.b, truth.b_n_s_m),
            cov(c.k, truth.k_n_m),
        );
    }
}

/// Relative errors (M, B, K) of an estimate against the truth.
fn rel_errors(est: &AxisIdentification, truth: Msd) -> [f64; 3] {
    [
        est.m / truth.m_kg - 1.0,
        est.b / truth.b_n_s_m - 1.0,
        est.k / truth.k_n_m - 1.0,
    ]
}

#[test]
fn pooled_is_within_5_percent_over_six_seeds_with_voluntary_correction() {
    // Postural sway (0.1 N rms) is on in every session; it is what made the 600 ms, 10 ms-grid
    // estimator miss M by up to 11 % on some seeds.
    let truth = Msd::table_3_1_average();
    let cfg = IdentifyConfig::default();
    for seed in 1..=6 {
        let (p, f) = session(truth, 0.25, seed, 60.0, (3.0, 15.0));
        let (kin, onsets) = prepare_axis("y", &p, &f, 1000.0, &cfg).expect("prepares");
        let est = pooled_estimate("y", &kin, &onsets, &cfg.pooled).expect("identifies");
        let what = format!("pooled, voluntary 0.25, seed {seed}");
        assert_within(&est.result, truth, 0.05, &what);
        assert!(est.result.reliable, "{what}: not reliable");
        let delay = est.correction_delay_s.expect("correction detected");
        assert!((delay - 0.18).abs() <= 0.01, "{what}: delay {delay}");
    }
}

#[test]
#[ignore = "many-seed sweep (18 sessions); run with --release --ignored --nocapture"]
fn many_seed_sweep() {
    let truth = Msd::table_3_1_average();
    let cfg = IdentifyConfig::default();
    let pct = |e: [f64; 3]| {
        format!(
            "{:+6.1} {:+6.1} {:+6.1}",
            100.0 * e[0],
            100.0 * e[1],
            100.0 * e[2]
        )
    };
    let mut failures = Vec::new();
    println!("vol  seed | thesis M/B/K %        | pooled M/B/K %        | tau ms");
    for (vol, seeds) in [(0.25, 1..=12u64), (0.0, 1..=6u64)] {
        for seed in seeds {
            let (p, f) = session(truth, vol, seed, 60.0, (3.0, 15.0));
            let (kin, onsets) = prepare_axis("y", &p, &f, 1000.0, &cfg).expect("prepares");
            let thesis = thesis_method("y", &kin, &onsets, &cfg)
                .expect("thesis")
                .result;
            let pooled = pooled_estimate("y", &kin, &onsets, &cfg.pooled).expect("pooled");
            let (et, ep) = (
                rel_errors(&thesis, truth),
                rel_errors(&pooled.result, truth),
            );
            println!(
                "{vol:4} {seed:4} | {} | {} | {:?}",
                pct(et),
                pct(ep),
                pooled.correction_delay_s.map(|d| 1000.0 * d)
            );
            // B and K within 5 % everywhere; M, the least excited parameter (its regressor is
            // the acceleration, nearly collinear with the delayed correction), within 10 %.
            let pooled_ok = ep[0].abs() <= 0.10 && ep[1].abs() <= 0.05 && ep[2].abs() <= 0.05;
            if !pooled_ok {
                failures.push(format!("pooled vol {vol} seed {seed}: {}", pct(ep)));
            }
            if vol == 0.0 && et.iter().any(|e| e.abs() > 0.15) {
                failures.push(format!("thesis seed {seed}: {}", pct(et)));
            }
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
