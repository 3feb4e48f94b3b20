//! TOOL replay over whole simulated sessions and many seeds, as `agent simulate --phase tool
//! --seconds 60 --seed N` runs them: the default simulated patient (screwdriving pushes of
//! 3–10 N, 20–26 a minute; peg-in-hole wiggles and insertions), patient arm damping, the
//! stiction-heavy Motoman plant, sensor noise and quantisation, the simulated clock.
//!
//! Floors (issue 10): 1-DOF max tracking error ≤ 0.2 mm on every seed 1–20 for the thesis
//! impedance, a stiffer and a softer passive prescription, no safety trip, the reference never
//! shaped for the thesis and the stiffer one; (1.5, 60, 800) replays without a trip; 2-DOF
//! ≤ 0.25 mm on seeds 1–20 with the NOTES impedance. The model-only law (no TDE term) on the
//! same sessions still misses by ≥ 2 mm: the plant's friction is there.

mod common;

use agent::drivers::sim::{SimConfig, SimRole};
use agent::session::{AgentConfig, CycleStats, Prescription};
use common::tool::{run_sim, tool_cycle};
use lar_core::control::Estimation;
use lar_core::safety::TripEvent;

const SECONDS: f64 = 60.0;
const SEEDS: std::ops::RangeInclusive<u64> = 1..=20;

fn session(
    sim: SimConfig,
    p: Prescription,
    configure: impl Fn(&mut AgentConfig),
) -> (CycleStats, Option<TripEvent>) {
    run_sim(tool_cycle(sim, p, configure), SECONDS)
}

fn screwdriving(seed: u64) -> SimConfig {
    SimConfig::new(SimRole::Home, 1, seed, SECONDS)
}

fn one(m: f64, b: f64, k: f64) -> Prescription {
    Prescription::from_axes(&[[m, b, k]]).expect("one axis")
}

#[derive(Debug, Default)]
struct Sweep {
    max_mm: Vec<f64>,
    shaping_share_max: f64,
    shaping_cycles: u64,
    peak_accel_share: f64,
}

impl Sweep {
    fn median_worst(&self) -> (f64, f64) {
        let mut v = self.max_mm.clone();
        v.sort_by(f64::total_cmp);
        (v[v.len() / 2], v[v.len() - 1])
    }
}

/// Sweep seeds 1–20 of one prescription; asserts no trip and the tracking floor on each.
fn sweep_1dof(name: &str, p: Prescription, floor_mm: f64) -> Sweep {
    let mut out = Sweep::default();
    for seed in SEEDS {
        let (s, trip) = session(screwdriving(seed), p, |_| {});
        assert!(trip.is_none(), "{name} seed {seed}: tripped {trip:?}");
        assert!(
            s.target_max_m > 1e-3,
            "{name} seed {seed}: pushes move the target"
        );
        let mm = s.tracking_max_m * 1e3;
        assert!(
            mm <= floor_mm,
            "{name} seed {seed}: max tracking error {mm:.4} mm > {floor_mm} mm"
        );
        out.max_mm.push(mm);
        out.shaping_cycles += s.shaping_cycles;
        out.shaping_share_max = out.shaping_share_max.max(s.shaping_share());
        out.peak_accel_share = out.peak_accel_share.max(s.peak_accel_share);
    }
    let (med, worst) = out.median_worst();
    println!(
        "{name}: max tracking error median {med:.4} mm, worst {worst:.4} mm over seeds 1-20; \
         shaping {} cycles (largest share {:.5}); peak accel {:.2} of the limit",
        out.shaping_cycles, out.shaping_share_max, out.peak_accel_share
    );
    out
}

#[test]
fn thesis_impedance_tracks_within_0_2_mm_on_every_seed_without_shaping() {
    let s = sweep_1dof(
        "thesis (3.89, 160.14, 3467.36)",
        one(3.89, 160.14, 3467.36),
        0.2,
    );
    assert_eq!(s.shaping_cycles, 0, "the thesis impedance is never shaped");
}

#[test]
fn stiffer_prescription_tracks_within_0_2_mm_without_shaping() {
    let s = sweep_1dof("stiffer (5, 250, 5000)", one(5.0, 250.0, 5000.0), 0.2);
    assert_eq!(s.shaping_cycles, 0, "the stiffer impedance is never shaped");
}

#[test]
fn softer_prescriptions_track_their_reference_within_0_2_mm_without_trips() {
    sweep_1dof("softer (3, 120, 2000)", one(3.0, 120.0, 2000.0), 0.2);
    // Light and soft: the target model asks for more than the envelope on some pushes; the
    // reference is shaped (and the practice goes on) instead of the supervisor tripping.
    let s = sweep_1dof("light (1.5, 60, 800)", one(1.5, 60.0, 800.0), 0.2);
    assert!(
        s.shaping_cycles > 0,
        "(1.5, 60, 800) is shaped on some pushes"
    );
    assert!(
        s.shaping_share_max < 0.05,
        "shaping stays rare: {}",
        s.shaping_share_max
    );
}

#[test]
fn model_only_law_still_misses_by_2_mm_on_the_same_sessions() {
    // Same plant, same patient, same model-following form, no TDE term: the friction the
    // TDE compensates is still in the simulated joint.
    for seed in [1, 7, 13] {
        let (s, _) = session(screwdriving(seed), one(3.89, 160.14, 3467.36), |c| {
            c.estimation = Estimation::ModelOnly;
        });
        let mm = s.tracking_max_m * 1e3;
        println!("model-only seed {seed}: max {mm:.3} mm");
        assert!(mm >= 2.0, "seed {seed}: model-only {mm} mm");
    }
}

#[test]
fn sharp_heavy_pushes_on_a_light_prescription_are_shaped_not_tripped() {
    // 12–18 N screwdriving pushes (rises from 100 ms) against (1.5, 60, 800) with no patient
    // damping: the target model alone would exceed the joint-6 acceleration limit.
    for seed in [2, 5, 11] {
        let mut sim = screwdriving(seed);
        sim.push_amplitude_n = (12.0, 18.0);
        sim.patient_damping_n_s_m = 0.0;
        let (s, trip) = session(sim.clone(), one(1.5, 60.0, 800.0), |_| {});
        println!(
            "seed {seed}: shaping share {:.4}, deviation up to {:.3} mm, tracking {:.4} mm, \
             peak accel {:.2} of the limit, trip {trip:?}",
            s.shaping_share(),
            s.shaping_deviation_max_m * 1e3,
            s.tracking_max_m * 1e3,
            s.peak_accel_share
        );
        assert!(trip.is_none(), "seed {seed}: {trip:?}");
        assert!(
            s.shaping_cycles > 0,
            "seed {seed}: the reference was shaped"
        );
        assert!(s.shaping_deviation_max_m > 0.0);
        assert!(
            s.tracking_max_m <= 0.2e-3,
            "seed {seed}: {} m",
            s.tracking_max_m
        );
        // Without shaping the same session leaves the envelope.
        let (u, trip_u) = session(sim, one(1.5, 60.0, 800.0), |c| c.envelope = None);
        println!(
            "seed {seed} unshaped: peak accel {:.2} of the limit, trip {trip_u:?}",
            u.peak_accel_share
        );
        assert!(
            trip_u.is_some() || u.peak_accel_share > s.peak_accel_share,
            "shaping lowers the peak acceleration"
        );
    }
}

#[test]
fn notes_2dof_impedance_tracks_within_0_25_mm_on_every_seed() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/desired_impedance_2dof.json"
    );
    let text = std::fs::read_to_string(path).expect("bundled case");
    let out = lar_core::cases::desired_impedance::evaluate(&text).expect("case evaluates");
    let p = Prescription::parse_json(&out.to_string()).expect("prescription");
    let mut v = Vec::new();
    for seed in SEEDS {
        let (s, trip) = session(SimConfig::new(SimRole::Home, 2, seed, SECONDS), p, |_| {});
        assert!(trip.is_none(), "seed {seed}: {trip:?}");
        assert!(
            s.target_max_m > 5e-3,
            "seed {seed}: the patient moves the target"
        );
        let mm = s.tracking_max_m * 1e3;
        assert!(mm <= 0.25, "seed {seed}: {mm:.4} mm");
        v.push(mm);
    }
    v.sort_by(f64::total_cmp);
    println!(
        "2-DOF NOTES impedance: max tracking error median {:.4} mm, worst {:.4} mm over seeds 1-20",
        v[v.len() / 2],
        v[v.len() - 1]
    );
}
