//! Closed-loop TOOL replay and DFR teleoperation against the simulated robots of
//! `lar_core::sim::robots` (stiction-heavy Motoman slave, sensor quantisation and noise).
//! Deterministic (seeded); a few seconds of 1 kHz loop with 10 kHz plant integration each.

use lar_core::control::{
    CosineBlend, Dfr1, Dfr2, Estimation, Impedance1, Impedance2, JointDifferentiator1,
    JointDifferentiator2, TargetModel1, TargetModel2, TdeConfig1, TdeConfig2, TdeImpedance1,
    TdeImpedance2, TdeInput1, TdeInput2, TdeSwitch1,
};
use lar_core::kinematics::planar;
use lar_core::sim::robots::{Encoder, ForceSensor, OneDofRobot, PlanarMaster, PlanarSlave};
use nalgebra::Vector2;

const DT: f64 = 1e-3;

/// A screwdriving-like push sequence: raised-cosine pushes `(start_s, duration_s, peak_n)`.
fn push_n(pushes: &[(f64, f64, f64)], t: f64) -> f64 {
    pushes
        .iter()
        .filter(|(s, d, _)| t >= *s && t < s + d)
        .map(|(s, d, a)| a * 0.5 * (1.0 - (std::f64::consts::TAU * (t - s) / d).cos()))
        .sum()
}

const PUSHES_1DOF: [(f64, f64, f64); 6] = [
    (0.5, 0.8, 6.0),
    (2.0, 1.0, 15.0),
    (3.6, 0.6, -8.0),
    (4.8, 1.2, 12.0),
    (6.5, 0.5, 3.0),
    (7.5, 1.0, -15.0),
];

#[derive(Debug)]
struct Run1 {
    max_err_m: f64,
    max_target_m: f64,
    max_dtau_n_m: f64,
}

/// TOOL replay, 1-DOF: the slave under (3.22) with the thesis impedance, pushed by the patient;
/// the target model is driven by the force the controller used (5 Hz low-passed measurement).
fn tool_1dof(estimation: Estimation, mbar: f64, seed: u64) -> Run1 {
    let cfg = TdeConfig1 {
        nominal_inertia_kg_m2: mbar,
        estimation,
        ..TdeConfig1::THESIS
    };
    let mut ctrl = TdeImpedance1::new(cfg, Impedance1::THESIS).expect("valid");
    let mut target = TargetModel1::new(Impedance1::THESIS, 0.0).expect("valid");
    let mut slave = OneDofRobot::thesis_slave();
    let enc = Encoder::MOTOMAN;
    let mut fts = ForceSensor::ati_gamma(seed);
    let mut diff = JointDifferentiator1::new();
    let (mut max_err, mut max_y, mut max_dtau, mut last_tau) = (0.0f64, 0.0f64, 0.0f64, 0.0);
    for k in 0..9000 {
        let t = k as f64 * DT;
        let f = push_n(&PUSHES_1DOF, t);
        let theta = enc.read(slave.state().theta_rad);
        let input = TdeInput1 {
            theta_rad: theta,
            theta_dot_rad_s: diff.step(DT, theta),
            force_n: fts.read(f),
        };
        let tau = ctrl.step(DT, input);
        let y_target = target.step(DT, ctrl.filtered_force_n());
        let ext = slave.jacobian_m() * f;
        slave.step(DT, tau, ext);
        max_err = max_err.max((slave.position_m() - y_target).abs());
        max_y = max_y.max(y_target.abs());
        if k > 0 {
            max_dtau = max_dtau.max((tau - last_tau).abs());
        }
        last_tau = tau;
    }
    Run1 {
        max_err_m: max_err,
        max_target_m: max_y,
        max_dtau_n_m: max_dtau,
    }
}

#[test]
fn tool_1dof_tde_tracks_target_model_within_0_2_mm_and_beats_model_only() {
    let tde = tool_1dof(Estimation::Tde, 0.3, 11);
    let model_only = tool_1dof(Estimation::ModelOnly, 0.3, 11);
    println!("1-DOF TDE (M̄=0.3): {tde:?}");
    println!("1-DOF model-only (M̄=0.3): {model_only:?}");
    assert!(tde.max_target_m > 3e-3, "pushes must displace the target by mm");
    assert!(tde.max_err_m <= 0.2e-3, "TDE max error {} m", tde.max_err_m);
    assert!(
        model_only.max_err_m >= 3.0 * tde.max_err_m,
        "model-only {} vs TDE {}",
        model_only.max_err_m,
        tde.max_err_m
    );
}

#[test]
fn tool_1dof_smaller_nominal_inertia_is_smooth_but_slower_through_stiction() {
    // Inside the TDE stability bound (M̄ < 2 M_s = 0.144) the torque is smooth; the stiction
    // error is larger. Documents the trade-off behind the thesis's choice of M̄ = 0.3.
    let smooth = tool_1dof(Estimation::Tde, 0.1, 11);
    let edge = tool_1dof(Estimation::Tde, 0.3, 11);
    println!("1-DOF TDE (M̄=0.1): {smooth:?}");
    assert!(smooth.max_dtau_n_m < edge.max_dtau_n_m / 3.0);
    assert!(smooth.max_err_m > edge.max_err_m);
    assert!(smooth.max_err_m < 1e-3);
}

#[test]
fn tde_with_thesis_nominal_inertia_diverges_without_stiction() {
    // M̄ = 0.3 > 2 M_s: with the dry friction removed the delayed-estimate loop is unstable.
    let cfg = TdeConfig1::THESIS;
    let mut ctrl = TdeImpedance1::new(cfg, Impedance1::THESIS).expect("valid");
    let mut slave = OneDofRobot::thesis_slave();
    slave.friction = lar_core::sim::robots::StribeckFriction::NONE;
    let mut diff = JointDifferentiator1::new();
    let mut max_tau = 0.0f64;
    for k in 0..500 {
        let f = if k > 10 { 5.0 } else { 0.0 };
        let th = slave.state().theta_rad;
        let tau = ctrl.step(
            DT,
            TdeInput1 {
                theta_rad: th,
                theta_dot_rad_s: diff.step(DT, th),
                force_n: f,
            },
        );
        let tau = tau.clamp(-100.0, 100.0);
        ctrl.set_applied_torque(tau);
        max_tau = max_tau.max(tau.abs());
        let ext = slave.jacobian_m() * f;
        slave.step(DT, tau, ext);
    }
    assert_eq!(max_tau, 100.0, "expected divergence to the clamp");
}

#[test]
fn impedance_switch_is_bumpless() {
    // Frictionless plant and M̄ = 0.05 < 2 M_s: every torque change comes from the switch.
    let soft = Impedance1 {
        mass_kg: 1.5,
        damping_n_s_m: 80.0,
        stiffness_n_m: 1200.0,
    };
    let run = |blend: bool| -> (f64, f64) {
        let cfg = TdeConfig1 {
            nominal_inertia_kg_m2: 0.05,
            ..TdeConfig1::THESIS
        };
        let ctrl = TdeImpedance1::new(cfg, Impedance1::THESIS).expect("valid");
        let mut sw = TdeSwitch1::new(ctrl, 0.5).expect("valid");
        let mut slave = OneDofRobot::thesis_slave();
        slave.friction = lar_core::sim::robots::StribeckFriction::NONE;
        let mut diff = JointDifferentiator1::new();
        let (mut before, mut across, mut last) = (0.0f64, 0.0f64, 0.0);
        for k in 0..3000 {
            let f = 10.0 * (1.0 - (-(k as f64) * DT / 0.2).exp());
            if k == 1500 {
                if blend {
                    sw.request(soft);
                } else {
                    let mut c = sw.active().clone();
                    c.set_impedance(soft);
                    sw = TdeSwitch1::new(c, 0.5).expect("valid");
                }
            }
            let th = slave.state().theta_rad;
            let tau = sw.step(
                DT,
                TdeInput1 {
                    theta_rad: th,
                    theta_dot_rad_s: diff.step(DT, th),
                    force_n: f,
                },
            );
            let d = (tau - last).abs();
            if (1000..1500).contains(&k) {
                before = before.max(d);
            } else if (1500..2100).contains(&k) {
                across = across.max(d);
            }
            last = tau;
            let ext = slave.jacobian_m() * f;
            slave.step(DT, tau, ext);
        }
        (before, across)
    };
    let (before, blended) = run(true);
    let (_, stepped) = run(false);
    println!("|Δτ| per cycle: steady {before:.4}, blended switch {blended:.4}, hard switch {stepped:.4}");
    assert!(stepped > 0.5, "the hard switch must produce a visible step ({stepped})");
    assert!(blended < stepped / 50.0, "blended {blended} vs hard {stepped}");
    // The bound of handover.rs: own change + π dt/(2T) of the old/new gap; the gap is the
    // hard-switch step at the switch instant and grows by < 2× while the robot yields.
    let rate = std::f64::consts::PI * DT / (2.0 * 0.5);
    assert!(blended <= before + rate * 2.0 * stepped, "{blended} > bound");
}

const PUSHES_X: [(f64, f64, f64); 3] = [(0.4, 1.0, 12.0), (2.0, 0.8, -8.0), (3.4, 1.0, 5.0)];
const PUSHES_Y: [(f64, f64, f64); 3] = [(0.9, 0.8, 3.0), (2.4, 1.0, -2.5), (3.6, 0.7, 2.0)];

/// TOOL replay, 2-DOF: (4.43) with the NOTES.md-reduced impedance about the task zero.
fn tool_2dof(z: Impedance2, estimation: Estimation, mbar: [f64; 2], seed: u64) -> (f64, f64) {
    let th0 = [-9f64.to_radians(), 9f64.to_radians()];
    let p0: [f64; 2] = planar::slave_position_m(planar::THESIS_LINKS_M, th0).into();
    let cfg = TdeConfig2 {
        setpoint_m: p0,
        nominal_inertia_kg_m2: mbar,
        estimation,
        ..TdeConfig2::THESIS
    };
    let mut ctrl = TdeImpedance2::new(cfg, z).expect("valid");
    let mut target = TargetModel2::new(z, p0).expect("valid");
    let mut slave = PlanarSlave::thesis(th0);
    let enc = Encoder::MOTOMAN;
    let mut fts = ForceSensor::ati_gamma(seed);
    let mut diff = JointDifferentiator2::new();
    let (mut max_err, mut max_disp) = (0.0f64, 0.0f64);
    for k in 0..5000 {
        let t = k as f64 * DT;
        let f = [push_n(&PUSHES_X, t), push_n(&PUSHES_Y, t)];
        let th = enc.read2(slave.state().theta_rad);
        let tau = ctrl.step(
            DT,
            TdeInput2 {
                theta_rad: th,
                theta_dot_rad_s: diff.step(DT, th),
                force_n: fts.read2(f),
            },
        );
        let pt = target.step(DT, ctrl.filtered_force_n());
        let ext: [f64; 2] = (slave.jacobian().transpose() * Vector2::from(f)).into();
        slave.step(DT, tau, ext);
        let p = slave.position_m();
        max_err = max_err.max(((p[0] - pt[0]).powi(2) + (p[1] - pt[1]).powi(2)).sqrt());
        max_disp = max_disp.max(((pt[0] - p0[0]).powi(2) + (pt[1] - p0[1]).powi(2)).sqrt());
    }
    (max_err, max_disp)
}

/// M̄_s of the 2-DOF replays: (4.70)'s 2.5 on joint 1, 0.2 on joint 2. The thesis's 0.3 on
/// joint 2 diverges on this plant (M_s22 = 0.086: the mode of M_s⁻¹M̄_s outside (0, 2) is not
/// held by stiction in 2-DOF); 0.2 is the largest tenth that stays stable.
const MBAR_2DOF: [f64; 2] = [2.5, 0.2];

/// The printed 2-DOF desired impedance (4.67)–(4.69), diagonal.
fn printed_2dof() -> Impedance2 {
    Impedance2::diagonal([9.77, 1.23], [180.56, 60.82], [2316.2, 360.2])
}

#[test]
fn tool_2dof_tde_tracks_printed_impedance_within_0_5_mm() {
    let (err, disp) = tool_2dof(printed_2dof(), Estimation::Tde, MBAR_2DOF, 5);
    let (err_mo, _) = tool_2dof(printed_2dof(), Estimation::ModelOnly, MBAR_2DOF, 5);
    println!(
        "2-DOF printed Z_d: TDE max error {:.4} mm (target displacement {:.3} mm); model-only {:.4} mm",
        err * 1e3,
        disp * 1e3,
        err_mo * 1e3
    );
    assert!(disp > 2e-3);
    assert!(err <= 0.5e-3, "2-DOF TDE max error {err} m");
    assert!(err_mo >= 3.0 * err);
}

#[test]
fn tool_2dof_tde_tracks_notes_reduced_impedance_within_1_mm() {
    // The soft Y axis (K/M = 130 s⁻²) builds the joint-6 breakaway torque slowly, so slow
    // returns creep behind the target: ~0.73 mm, not the 0.5 mm of the stiffer printed Z_d.
    let z = Impedance2::notes_reduced();
    let (err, disp) = tool_2dof(z, Estimation::Tde, MBAR_2DOF, 5);
    let (err_mo, _) = tool_2dof(z, Estimation::ModelOnly, MBAR_2DOF, 5);
    println!(
        "2-DOF NOTES Z_d: TDE max error {:.4} mm (target displacement {:.3} mm); model-only {:.4} mm",
        err * 1e3,
        disp * 1e3,
        err_mo * 1e3
    );
    assert!(disp > 5e-3);
    assert!(err <= 1.0e-3, "2-DOF TDE max error {err} m");
    assert!(err_mo >= 3.0 * err);
}
