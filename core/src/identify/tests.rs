//! Identification on simulated sessions (crate::sim) with known arm impedance.

use super::*;
use crate::sim::{ArmImpedance, AxisConfig, SessionConfig, VoluntaryCorrection, simulate_screwdriving};

fn session(arm: ArmImpedance, voluntary_ratio: f64, seed: u64, seconds: f64) -> (Vec<f64>, Vec<f64>) {
    let voluntary = (voluntary_ratio > 0.0).then_some(VoluntaryCorrection {
        stiffness_n_m: voluntary_ratio * arm.k_n_m,
        delay_s: 0.18,
    });
    let axis = AxisConfig::screwdriving(arm, voluntary);
    let s = simulate_screwdriving(&SessionConfig::new(seconds, seed), &axis, (3.0, 15.0))
        .expect("simulates");
    let a = &s.axes[0];
    (a.position_m.clone(), a.force_n.clone())
}

fn rel(est: f64, truth: f64) -> f64 {
    (est - truth).abs() / truth
}

#[test]
#[ignore = "exploration; run with --ignored --nocapture"]
fn explore() {
    let arms = [
        ArmImpedance::table_3_1_average(),
        ArmImpedance::new(1.48, 60.87, 1085.8).expect("ok"),
        ArmImpedance::new(2.61, 53.23, 1543.95).expect("ok"),
    ];
    for arm in arms {
        for vol in [0.0, 0.25] {
            for seed in 1..4 {
                let (p, f) = session(arm, vol, seed, 60.0);
                let cfg = IdentifyConfig::default();
                let (kin, on) = prepare_axis("y", &p, &f, 1000.0, &cfg).expect("prep");
                let th = thesis_method("y", &kin, &on, &cfg).map(|t| t.result);
                let po = pooled_estimate("y", &kin, &on, &cfg.pooled);
                match (th, po) {
                    (Ok(t), Ok(q)) => println!(
                        "arm {:?} vol {vol} seed {seed}: n {} thesis Tw {} M {:+.1}% B {:+.1}% K {:+.1}% | pooled M {:+.1}% B {:+.1}% K {:+.1}% tau {:?} kc {:?} vaf {:.1} rel {} ci {:?}",
                        (arm.m_kg, arm.b_n_s_m, arm.k_n_m), on.len(), t.window_ms,
                        100.0 * (t.m / arm.m_kg - 1.0), 100.0 * (t.b / arm.b_n_s_m - 1.0), 100.0 * (t.k / arm.k_n_m - 1.0),
                        100.0 * (q.result.m / arm.m_kg - 1.0), 100.0 * (q.result.b / arm.b_n_s_m - 1.0), 100.0 * (q.result.k / arm.k_n_m - 1.0),
                        q.correction_delay_s, q.correction_stiffness_n_m, q.result.vaf, q.result.reliable, q.result.ci95
                    ),
                    (t, q) => println!("arm {arm:?} vol {vol} seed {seed}: {:?} {:?}", t.err(), q.err()),
                }
            }
        }
    }
    let _ = rel(1.0, 1.0);
}
