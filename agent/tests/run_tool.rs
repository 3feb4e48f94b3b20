//! TOOL replay through the agent: sim driver (stiction-heavy Motoman + simulated patient),
//! the 1 kHz loop on the simulated clock, TDE via `TdeSwitch`, the safety supervisor — the
//! same patient pushes as `core/tests/tool_replay.rs` (raised cosines), so the figures compare.

mod common;

use agent::drivers::sim::{SimConfig, SimRole};
use agent::session::{AgentConfig, CycleStats, Prescription};
use common::tool::{run_sim, tool_cycle};
use lar_core::control::Estimation;
use lar_core::sim::{Push, PushSchedule};

/// Raised-cosine pushes `(start_s, duration_s, peak_n)` (rise = fall = duration/2), shifted by
/// 1 s so they start after the 0.5 s phase-start handover.
fn schedule(pushes: &[(f64, f64, f64)]) -> PushSchedule {
    PushSchedule {
        pushes: pushes
            .iter()
            .map(|&(s, d, a)| Push {
                onset_s: s + 1.0,
                amplitude_n: a,
                rise_s: d / 2.0,
                hold_s: 0.0,
                fall_s: d / 2.0,
            })
            .collect(),
    }
}

const PUSHES_1DOF: [(f64, f64, f64); 6] = [
    (0.5, 0.8, 6.0),
    (2.0, 1.0, 15.0),
    (3.6, 0.6, -8.0),
    (4.8, 1.2, 12.0),
    (6.5, 0.5, 3.0),
    (7.5, 1.0, -15.0),
];
const PUSHES_X: [(f64, f64, f64); 3] = [(0.4, 1.0, 12.0), (2.0, 0.8, -8.0), (3.4, 1.0, 5.0)];
const PUSHES_Y: [(f64, f64, f64); 3] = [(0.9, 0.8, 3.0), (2.4, 1.0, -2.5), (3.6, 0.7, 2.0)];

fn tool(
    n_dof: usize,
    p: Prescription,
    estimation: Estimation,
    pushes: [PushSchedule; 2],
    seconds: f64,
    seed: u64,
) -> (CycleStats, bool) {
    let mut sim = SimConfig::new(SimRole::Home, n_dof, seed, seconds);
    sim.pushes = Some(pushes);
    // The patient as a pure force source, as in core/tests/tool_replay.rs.
    sim.patient_damping_n_s_m = 0.0;
    let cycle = tool_cycle(sim, p, |c| c.estimation = estimation);
    let (stats, trip) = run_sim(cycle, seconds);
    (stats, trip.is_some())
}

#[test]
fn tool_1dof_thesis_impedance_tracks_within_0_2_mm_and_beats_model_only() {
    let p = Prescription::from_axes(&[[3.89, 160.14, 3467.36]]).expect("thesis");
    let pushes = || [schedule(&PUSHES_1DOF), PushSchedule::default()];
    let (tde, trip) = tool(1, p, Estimation::Tde, pushes(), 10.0, 11);
    let (mo, trip_mo) = tool(1, p, Estimation::ModelOnly, pushes(), 10.0, 11);
    println!(
        "1-DOF (3.89, 160.14, 3467.36), M̄ = 0.3: TDE max {:.4} mm rms {:.4} mm (target up to {:.3} mm); model-only max {:.4} mm",
        tde.tracking_max_m * 1e3,
        tde.tracking_rms_m() * 1e3,
        tde.target_max_m * 1e3,
        mo.tracking_max_m * 1e3
    );
    assert!(!trip && !trip_mo, "no safety trip in TOOL");
    assert!(tde.target_max_m > 3e-3, "pushes displace the target by mm");
    assert!(
        tde.tracking_max_m <= 0.2e-3,
        "TDE max error {} m",
        tde.tracking_max_m
    );
    assert!(mo.tracking_max_m >= 3.0 * tde.tracking_max_m);
}

#[test]
fn tool_2dof_printed_impedance_tracks_within_0_5_mm_and_beats_model_only() {
    let p =
        Prescription::from_axes(&[[9.77, 180.56, 2316.2], [1.23, 60.82, 360.2]]).expect("two axes");
    let pushes = || [schedule(&PUSHES_X), schedule(&PUSHES_Y)];
    let (tde, trip) = tool(2, p, Estimation::Tde, pushes(), 6.0, 5);
    let (mo, trip_mo) = tool(2, p, Estimation::ModelOnly, pushes(), 6.0, 5);
    println!(
        "2-DOF printed (4.67)-(4.69), agent defaults: TDE max {:.4} mm rms {:.4} mm (target up to {:.3} mm); model-only max {:.4} mm (tripped: {trip_mo})",
        tde.tracking_max_m * 1e3,
        tde.tracking_rms_m() * 1e3,
        tde.target_max_m * 1e3,
        mo.tracking_max_m * 1e3
    );
    // Model-only may trip the acceleration limit at a stiction breakaway (that is the point).
    assert!(!trip, "no safety trip in TOOL with TDE");
    assert!(tde.target_max_m > 2e-3);
    assert!(
        tde.tracking_max_m <= 0.5e-3,
        "TDE max error {} m",
        tde.tracking_max_m
    );
    assert!(mo.tracking_max_m >= 3.0 * tde.tracking_max_m);
}

/// The NOTES.md 2-DOF desired impedance: `lar desired-impedance` on the bundled section 4.5.1
/// case (x 10.35 / 225.7 / 3419, y 2.98 / 49.05 / 386; the Y axis is light).
fn notes_2dof() -> Prescription {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../examples/desired_impedance_2dof.json"
    );
    let text = std::fs::read_to_string(path).expect("bundled case");
    let out = lar_core::cases::desired_impedance::evaluate(&text).expect("case evaluates");
    let p = Prescription::parse_json(&out.to_string()).expect("prescription");
    let z = p.axes();
    assert!(z.len() == 2, "2-DOF case");
    assert!((z[1].m_kg - 2.98).abs() < 0.01 && (z[0].k_n_m - 3419.0).abs() < 1.0);
    p
}

/// TOOL replay of the default simulated peg-in-hole patient (drawn Y wiggles and X pushes,
/// patient arm damping 10 N·s/m), as `agent simulate --task peg-in-hole --phase tool` runs it.
fn peg_in_hole(
    p: Prescription,
    configure: impl Fn(&mut AgentConfig),
    seconds: f64,
    seed: u64,
) -> (CycleStats, Option<lar_core::safety::TripEvent>) {
    let sim = SimConfig::new(SimRole::Home, 2, seed, seconds);
    run_sim(tool_cycle(sim, p, configure), seconds)
}

#[test]
fn tool_2dof_notes_impedance_peg_in_hole_tracks_within_0_5_mm_on_seeds_1_to_5() {
    let p = notes_2dof();
    let mut worst = 0.0f64;
    for seed in 1..=5 {
        let (s, trip) = peg_in_hole(p, |_| {}, 30.0, seed);
        println!(
            "seed {seed}: TDE (M̄ = {:?}, error ω = 60 rad/s) max {:.4} mm rms {:.4} mm, target up to {:.3} mm",
            agent::session::MBAR_2DOF,
            s.tracking_max_m * 1e3,
            s.tracking_rms_m() * 1e3,
            s.target_max_m * 1e3
        );
        assert!(trip.is_none(), "seed {seed}: {trip:?}");
        assert!(
            s.target_max_m > 5e-3,
            "the patient displaces the target by mm"
        );
        assert!(
            s.tracking_max_m <= 0.5e-3,
            "seed {seed}: {} m",
            s.tracking_max_m
        );
        worst = worst.max(s.tracking_max_m);
    }
    // Without the TDE term (same M̄, same error dynamics) the stiction is not compensated:
    // millimetres behind the target, or the joint breaks away hard enough to trip the
    // Appendix E acceleration limit.
    let (mo, trip_mo) = peg_in_hole(p, |c| c.estimation = Estimation::ModelOnly, 30.0, 1);
    println!(
        "seed 1 model-only: max {:.4} mm rms {:.4} mm, trip {trip_mo:?}",
        mo.tracking_max_m * 1e3,
        mo.tracking_rms_m() * 1e3
    );
    assert!(
        mo.tracking_max_m >= 5.0 * worst,
        "model-only {} m",
        mo.tracking_max_m
    );
    // (4.43) as printed (error decaying with the light Y impedance's own 11 rad/s) with the
    // thesis-tuned M̄ = (2.5, 0.2): the breakaway lag after each Y reversal stays > 0.5 mm.
    let (printed, trip_pr) = peg_in_hole(
        p,
        |c| {
            c.error_dynamics = None;
            c.nominal_inertia = Some([2.5, 0.2]);
        },
        30.0,
        1,
    );
    println!(
        "seed 1 printed (4.43), M̄ = (2.5, 0.2): max {:.4} mm rms {:.4} mm",
        printed.tracking_max_m * 1e3,
        printed.tracking_rms_m() * 1e3
    );
    assert!(trip_pr.is_none());
    assert!(printed.tracking_max_m > 0.5e-3 && printed.tracking_max_m > 2.0 * worst);
}
