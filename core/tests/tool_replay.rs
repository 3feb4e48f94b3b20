//! Closed-loop TOOL replay and DFR teleoperation against the simulated robots of
//! `lar_core::sim::robots` (stiction-heavy Motoman slave, sensor quantisation and noise).
//! Deterministic (seeded); a few seconds of 1 kHz loop with 10 kHz plant integration each.

use lar_core::Msd;
use lar_core::control::{
    CosineBlend, Dfr, Estimation, Impedance, JointDifferentiator, TargetModel, TdeConfig,
    TdeImpedance, TdeInput, TdeSwitch,
};
use lar_core::kinematics::planar;
use lar_core::safety::{
    SafetyLimits, SafetySupervisor, SensorSnapshot, SupervisorConfig, TripEvent, TripReason,
};
use lar_core::sim::robots::{ForceSensor, JointEncoder, OneDofRobot, PlanarMaster, PlanarSlave};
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
    tripped: bool,
}

/// TOOL replay, 1-DOF: the slave under (3.22) with the thesis impedance, pushed by the patient;
/// the target model is driven by the force the controller used (5 Hz low-passed measurement).
fn tool_1dof(estimation: Estimation, mbar: f64, seed: u64) -> Run1 {
    let cfg = TdeConfig {
        nominal_inertia_kg_m2: [mbar],
        estimation,
        ..TdeConfig::<1>::THESIS
    };
    let mut ctrl = TdeImpedance::new(cfg, Impedance::THESIS).expect("valid");
    let mut target = TargetModel::new(Impedance::THESIS, [0.0]).expect("valid");
    let mut slave = OneDofRobot::thesis_slave();
    let enc = JointEncoder::MOTOMAN;
    let mut fts = ForceSensor::ati_gamma(seed);
    let mut diff = JointDifferentiator::new();
    let mut safety =
        SafetySupervisor::new(SupervisorConfig::with_limits(SafetyLimits::motoman_1dof()))
            .expect("valid");
    let (mut max_err, mut max_y, mut max_dtau, mut last_tau) = (0.0f64, 0.0f64, 0.0f64, 0.0);
    for k in 0..9000 {
        let t = k as f64 * DT;
        let f = push_n(&PUSHES_1DOF, t);
        let theta = enc.read(slave.state().theta_rad);
        let input = TdeInput {
            theta_rad: [theta],
            theta_dot_rad_s: diff.step(DT, [theta]),
            force_n: [fts.read(f)],
        };
        let cmd = ctrl.step(DT, input)[0];
        let snapshot = SensorSnapshot {
            now_s: t,
            encoder_time_s: t,
            theta_rad: [theta],
            force_time_s: t,
            force_n: input.force_n,
            cart_position_m: [lar_core::kinematics::one_dof::position_m(0.267, theta)],
            peer_last_heard_s: None,
            missed_deadlines: 0,
            estop_local: false,
            estop_remote: false,
        };
        let tau = safety.step(&snapshot, [cmd], DT).torque_n_m[0];
        ctrl.set_applied_torque([tau]);
        let y_target = target.step(DT, ctrl.filtered_force_n())[0];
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
        tripped: safety.is_tripped(),
    }
}

#[test]
fn tool_1dof_tde_tracks_target_model_within_0_2_mm_and_beats_model_only() {
    let tde = tool_1dof(Estimation::Tde, 0.3, 11);
    let model_only = tool_1dof(Estimation::ModelOnly, 0.3, 11);
    println!("1-DOF TDE (M̄=0.3): {tde:?}");
    println!("1-DOF model-only (M̄=0.3): {model_only:?}");
    assert!(
        tde.max_target_m > 3e-3,
        "pushes must displace the target by mm"
    );
    assert!(
        !tde.tripped && !model_only.tripped,
        "the safety layer must not trip in TOOL"
    );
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
    let cfg = TdeConfig::<1>::THESIS;
    let mut ctrl = TdeImpedance::new(cfg, Impedance::THESIS).expect("valid");
    let mut slave = OneDofRobot::thesis_slave();
    slave.friction = lar_core::sim::robots::StribeckFriction::NONE;
    let mut diff = JointDifferentiator::new();
    let mut max_tau = 0.0f64;
    for k in 0..500 {
        let f = if k > 10 { 5.0 } else { 0.0 };
        let th = slave.state().theta_rad;
        let tau = ctrl.step(
            DT,
            TdeInput {
                theta_rad: [th],
                theta_dot_rad_s: diff.step(DT, [th]),
                force_n: [f],
            },
        )[0];
        let tau = tau.clamp(-100.0, 100.0);
        ctrl.set_applied_torque([tau]);
        max_tau = max_tau.max(tau.abs());
        let ext = slave.jacobian_m() * f;
        slave.step(DT, tau, ext);
    }
    assert_eq!(max_tau, 100.0, "expected divergence to the clamp");
}

#[test]
fn impedance_switch_is_bumpless() {
    // Frictionless plant and M̄ = 0.05 < 2 M_s: every torque change comes from the switch.
    let soft = Impedance::diagonal([Msd::new(1.5, 80.0, 1200.0)]);
    let run = |blend: bool| -> (f64, f64) {
        let cfg = TdeConfig {
            nominal_inertia_kg_m2: [0.05],
            ..TdeConfig::<1>::THESIS
        };
        let ctrl = TdeImpedance::new(cfg, Impedance::THESIS).expect("valid");
        let mut sw = TdeSwitch::new(ctrl, 0.5).expect("valid");
        let mut slave = OneDofRobot::thesis_slave();
        slave.friction = lar_core::sim::robots::StribeckFriction::NONE;
        let mut diff = JointDifferentiator::new();
        let (mut before, mut across, mut last) = (0.0f64, 0.0f64, 0.0);
        for k in 0..3000 {
            let f = 10.0 * (1.0 - (-(k as f64) * DT / 0.2).exp());
            if k == 1500 {
                if blend {
                    sw.request(soft).expect("invertible");
                } else {
                    let mut c = sw.active().clone();
                    c.set_impedance(soft).expect("invertible");
                    sw = TdeSwitch::new(c, 0.5).expect("valid");
                }
            }
            let th = slave.state().theta_rad;
            let tau = sw.step(
                DT,
                TdeInput {
                    theta_rad: [th],
                    theta_dot_rad_s: diff.step(DT, [th]),
                    force_n: [f],
                },
            )[0];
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
    println!(
        "|Δτ| per cycle: steady {before:.4}, blended switch {blended:.4}, hard switch {stepped:.4}"
    );
    assert!(
        stepped > 0.5,
        "the hard switch must produce a visible step ({stepped})"
    );
    assert!(
        blended < stepped / 50.0,
        "blended {blended} vs hard {stepped}"
    );
    // The bound of handover.rs: own change + π dt/(2T) of the old/new gap; the gap is the
    // hard-switch step at the switch instant and grows by < 2× while the robot yields.
    let rate = std::f64::consts::PI * DT / (2.0 * 0.5);
    assert!(
        blended <= before + rate * 2.0 * stepped,
        "{blended} > bound"
    );
}

const PUSHES_X: [(f64, f64, f64); 3] = [(0.4, 1.0, 12.0), (2.0, 0.8, -8.0), (3.4, 1.0, 5.0)];
const PUSHES_Y: [(f64, f64, f64); 3] = [(0.9, 0.8, 3.0), (2.4, 1.0, -2.5), (3.6, 0.7, 2.0)];

/// TOOL replay, 2-DOF: (4.43) with the NOTES.md-reduced impedance about the task zero.
fn tool_2dof(
    z: Impedance<2>,
    estimation: Estimation,
    mbar: [f64; 2],
    seed: u64,
) -> (f64, f64, Option<TripEvent>) {
    let th0 = [-9f64.to_radians(), 9f64.to_radians()];
    let p0: [f64; 2] = planar::slave_position_m(planar::THESIS_LINKS_M, th0).into();
    let cfg = TdeConfig {
        setpoint_m: p0,
        nominal_inertia_kg_m2: mbar,
        estimation,
        ..TdeConfig::<2>::THESIS
    };
    let mut ctrl = TdeImpedance::new(cfg, z).expect("valid");
    let mut target = TargetModel::new(z, p0).expect("valid");
    let mut slave = PlanarSlave::thesis(th0);
    let enc = JointEncoder::MOTOMAN;
    let mut fts = ForceSensor::ati_gamma(seed);
    let mut diff = JointDifferentiator::new();
    let mut safety = SafetySupervisor::new(SupervisorConfig::with_limits(
        SafetyLimits::motoman_2dof(p0),
    ))
    .expect("valid");
    let (mut max_err, mut max_disp) = (0.0f64, 0.0f64);
    for k in 0..5000 {
        let t = k as f64 * DT;
        let f = [push_n(&PUSHES_X, t), push_n(&PUSHES_Y, t)];
        let th = enc.read2(slave.state().theta_rad);
        let f_meas = fts.read2(f);
        let cmd = ctrl.step(
            DT,
            TdeInput {
                theta_rad: th,
                theta_dot_rad_s: diff.step(DT, th),
                force_n: f_meas,
            },
        );
        let snapshot = SensorSnapshot {
            now_s: t,
            encoder_time_s: t,
            theta_rad: th,
            force_time_s: t,
            force_n: f_meas,
            cart_position_m: planar::slave_position_m(planar::THESIS_LINKS_M, th).into(),
            peer_last_heard_s: None,
            missed_deadlines: 0,
            estop_local: false,
            estop_remote: false,
        };
        let tau = safety.step(&snapshot, cmd, DT).torque_n_m;
        ctrl.set_applied_torque(tau);
        let pt = target.step(DT, ctrl.filtered_force_n());
        let ext: [f64; 2] = (slave.jacobian().transpose() * Vector2::from(f)).into();
        slave.step(DT, tau, ext);
        let p = slave.position_m();
        max_err = max_err.max(((p[0] - pt[0]).powi(2) + (p[1] - pt[1]).powi(2)).sqrt());
        max_disp = max_disp.max(((pt[0] - p0[0]).powi(2) + (pt[1] - p0[1]).powi(2)).sqrt());
    }
    (max_err, max_disp, safety.trip_event())
}

/// M̄_s of the 2-DOF replays: (4.70)'s 2.5 on joint 1, 0.2 on joint 2. The thesis's 0.3 on
/// joint 2 diverges on this plant (M_s22 = 0.086: the mode of M_s⁻¹M̄_s outside (0, 2) is not
/// held by stiction in 2-DOF); 0.2 is the largest tenth that stays stable.
const MBAR_2DOF: [f64; 2] = [2.5, 0.2];

/// The printed 2-DOF desired impedance (4.67)–(4.69), diagonal.
fn printed_2dof() -> Impedance<2> {
    Impedance::diagonal([Msd::new(9.77, 180.56, 2316.2), Msd::new(1.23, 60.82, 360.2)])
}

#[test]
fn tool_2dof_tde_tracks_printed_impedance_within_0_5_mm() {
    let (err, disp, trip) = tool_2dof(printed_2dof(), Estimation::Tde, MBAR_2DOF, 5);
    let (err_mo, _, trip_mo) = tool_2dof(printed_2dof(), Estimation::ModelOnly, MBAR_2DOF, 5);
    assert!(trip.is_none() && trip_mo.is_none(), "{trip:?} {trip_mo:?}");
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
    let z = Impedance::notes_reduced();
    let (err, disp, trip) = tool_2dof(z, Estimation::Tde, MBAR_2DOF, 5);
    let (err_mo, _, trip_mo) = tool_2dof(z, Estimation::ModelOnly, MBAR_2DOF, 5);
    assert!(trip.is_none() && trip_mo.is_none(), "{trip:?} {trip_mo:?}");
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

#[test]
fn dfr_1dof_slave_tracks_master_and_master_reflects_k_f_times_slave_force() {
    // Therapist: hand spring-damper (Table 3.1 averages B = 55.54, K = 1454.52) to a slow
    // reference; patient: pushes plus a compliant arm (K = 300 N/m, B = 20 N·s/m) on the slave.
    let dfr = Dfr::<1>::thesis();
    let mut master = OneDofRobot::thesis_master();
    let mut slave = OneDofRobot::thesis_slave();
    let (enc_m, enc_s) = (JointEncoder::QUANSER, JointEncoder::MOTOMAN);
    let mut fts = ForceSensor::ati_gamma(21);
    let (mut dm, mut ds) = (JointDifferentiator::new(), JointDifferentiator::new());
    let pushes = [(1.0, 1.2, 10.0), (3.0, 1.2, -8.0)];
    let (mut max_e, mut max_w) = (0.0f64, 0.0f64);
    let mut quasi_static = Vec::new();
    for k in 0..5000 {
        let t = k as f64 * DT;
        let y_ref = 0.008 * (std::f64::consts::TAU * 0.25 * t).sin();
        let (ym, vm) = (
            master.position_m(),
            master.jacobian_m() * master.state().theta_dot_rad_s,
        );
        let f_th = 1454.52 * (y_ref - ym) - 55.54 * vm;
        let (ys, vs) = (
            slave.position_m(),
            slave.jacobian_m() * slave.state().theta_dot_rad_s,
        );
        let f_p = push_n(&pushes, t) - 300.0 * ys - 20.0 * vs;
        let f_meas = fts.read(f_p);
        let (tm, ts) = (
            enc_m.read(master.state().theta_rad),
            enc_s.read(slave.state().theta_rad),
        );
        let (wm, ws) = (dm.step(DT, [tm])[0], ds.step(DT, [ts])[0]);
        let tau_s = dfr.slave_torque([tm], [wm], [ts], [ws])[0];
        let tau_m = dfr.master_torque([tm], [f_meas])[0];
        // (3.4): the master displays K_f × the measured slave force through J_m = L cos θ_m.
        assert!((tau_m - 0.5 * 0.267 * tm.cos() * f_meas).abs() < 1e-12);
        master.step(DT, tau_m, master.jacobian_m() * f_th);
        slave.step(DT, tau_s, slave.jacobian_m() * f_p);
        if k > 500 {
            let e = (master.state().theta_rad - slave.state().theta_rad).abs();
            max_e = max_e.max(e);
            max_w = max_w.max(slave.state().theta_dot_rad_s.abs());
        }
        // Quasi-static check at the push peaks: K_th (y_ref − y_m) − B_th ẏ_m + K_f f_p ≈ 0.
        if k == 1600 || k == 3600 {
            quasi_static.push((ym - y_ref, (0.5 * f_p - 55.54 * vm) / 1454.52));
        }
    }
    // Tracking: the PD must overcome stiction plus viscous drag: |e| ≲ (F_s + B_s |θ̇|) / K_p.
    let bound = (9.0 + 7.92 * max_w) / 1285.03;
    println!(
        "DFR 1-DOF: max |θm − θs| = {:.3} mrad (bound {:.3} mrad); quasi-static {quasi_static:?}",
        max_e * 1e3,
        bound * 1e3
    );
    assert!(max_e <= 1.5 * bound, "{max_e} > {bound}");
    for (dev, pred) in quasi_static {
        assert!(pred.abs() > 1e-3);
        assert!(
            (dev - pred).abs() < 0.05 * pred.abs(),
            "master deviation {dev} vs K_f f_p/K_th {pred}"
        );
    }
}

#[test]
fn dfr_2dof_slave_tracks_q_theta_m_and_reflects_jt_kf_f() {
    let th_m0 = [-9f64.to_radians(), 0.0];
    let dfr = Dfr::<2>::thesis();
    let mut master = PlanarMaster::thesis(th_m0);
    let th_s0 = planar::slave_angles_from_master_angles(th_m0);
    let mut slave = PlanarSlave::thesis(th_s0);
    let p_m0 = master.position_m();
    let (enc_m, enc_s) = (JointEncoder::QUANSER, JointEncoder::MOTOMAN);
    let mut fts = ForceSensor::ati_gamma(8);
    let (mut dm, mut ds) = (JointDifferentiator::new(), JointDifferentiator::new());
    let mut max_e = [0.0f64; 2];
    for k in 0..4000 {
        let t = k as f64 * DT;
        let w = std::f64::consts::TAU * 0.3 * t;
        let r = [p_m0[0] + 0.01 * w.sin(), p_m0[1] + 0.01 * (1.0 - w.cos())];
        let (pm, jm) = (master.position_m(), master.jacobian());
        let vm = jm * Vector2::from(master.state().theta_dot_rad_s);
        let f_th = Vector2::new(
            1454.52 * (r[0] - pm[0]) - 55.54 * vm[0],
            1454.52 * (r[1] - pm[1]) - 55.54 * vm[1],
        );
        let js = slave.jacobian();
        let f_p = Vector2::new(
            push_n(&[(1.0, 1.0, 6.0)], t),
            push_n(&[(2.0, 1.0, -4.0)], t),
        );
        let f_meas = fts.read2(f_p.into());
        let (tm, ts) = (
            enc_m.read2(master.state().theta_rad),
            enc_s.read2(slave.state().theta_rad),
        );
        let (wm, ws) = (dm.step(DT, tm), ds.step(DT, ts));
        let tau_s = dfr.slave_torque(tm, wm, ts, ws);
        let tau_m = dfr.master_torque(tm, f_meas);
        let expect = planar::master_jacobian(planar::THESIS_LINKS_M, tm).transpose()
            * (Vector2::from(f_meas) * 0.3);
        assert!((tau_m[0] - expect[0]).abs() < 1e-12 && (tau_m[1] - expect[1]).abs() < 1e-12);
        master.step(DT, tau_m, (jm.transpose() * f_th).into());
        slave.step(DT, tau_s, (js.transpose() * f_p).into());
        if k > 500 {
            let q = planar::slave_angles_from_master_angles(master.state().theta_rad);
            let s = slave.state().theta_rad;
            for i in 0..2 {
                max_e[i] = max_e[i].max((q[i] - s[i]).abs());
            }
        }
    }
    println!(
        "DFR 2-DOF: max |Qθm − θs| = ({:.3}, {:.3}) mrad",
        max_e[0] * 1e3,
        max_e[1] * 1e3
    );
    // Stiction over the proportional gains: 12/4629.5 = 2.6 mrad, 9/1468.61 = 6.1 mrad.
    assert!(max_e[0] < 2.0 * 12.0 / 4629.5 + 2e-3, "{max_e:?}");
    assert!(max_e[1] < 2.0 * 9.0 / 1468.61 + 2e-3, "{max_e:?}");
}

#[test]
fn phase_start_dfr_to_tde_is_bumpless() {
    // The slave is held by DFR (master fixed at 0) against a 5 N push, then TOOL starts: the
    // torque is cosine-blended from the DFR output to the TDE output over 0.5 s.
    let run = |blend_s: Option<f64>| -> (f64, f64) {
        let dfr = Dfr::<1>::thesis();
        let cfg = TdeConfig {
            nominal_inertia_kg_m2: [0.05],
            ..TdeConfig::<1>::THESIS
        };
        let mut tde = TdeImpedance::new(cfg, Impedance::THESIS).expect("valid");
        let mut blend = CosineBlend::new(blend_s.unwrap_or(1e-3)).expect("valid");
        let mut slave = OneDofRobot::thesis_slave();
        slave.friction = lar_core::sim::robots::StribeckFriction::NONE;
        let mut diff = JointDifferentiator::new();
        let (mut before, mut across, mut last) = (0.0f64, 0.0f64, 0.0);
        for k in 0..2500 {
            let f = 5.0;
            let th = slave.state().theta_rad;
            let w = diff.step(DT, [th]);
            let tau_dfr = dfr.slave_torque([0.0], [0.0], [th], w)[0];
            let tau_tde = tde.step(
                DT,
                TdeInput {
                    theta_rad: [th],
                    theta_dot_rad_s: w,
                    force_n: [f],
                },
            )[0];
            if k == 1000 {
                blend.start();
            }
            let tau = if k < 1000 {
                tau_dfr
            } else {
                blend.step(DT, tau_dfr, tau_tde)
            };
            tde.set_applied_torque([tau]);
            let d = (tau - last).abs();
            if (500..1000).contains(&k) {
                before = before.max(d);
            } else if (1000..1700).contains(&k) {
                across = across.max(d);
            }
            last = tau;
            slave.step(DT, tau, slave.jacobian_m() * f);
        }
        (before, across)
    };
    let (before, blended) = run(Some(0.5));
    let (_, hard) = run(None);
    println!("phase start |Δτ|: steady {before:.5}, blended {blended:.5}, hard {hard:.5}");
    // TDE is incremental (τ = τ̃ + M̄(a_q − θ̈̃) + …), so even a hard start only steps by ≈ M̄ a_q.
    assert!(hard > 0.1, "{hard}");
    assert!(blended < hard / 20.0, "blended {blended} vs hard {hard}");
}

#[test]
fn safety_stops_the_2dof_slave_when_thesis_nominal_inertia_diverges() {
    // (4.70)'s M̄_s22 = 0.3 diverges on the simulated plant; the supervisor must catch it on a
    // rate limit (measured: acceleration of joint 2 at t = 1.694 s).
    let (_, _, trip) = tool_2dof(printed_2dof(), Estimation::Tde, [2.5, 0.3], 5);
    let Some(e) = trip else {
        panic!("expected a trip")
    };
    println!("M̄ = (2.5, 0.3): {e:?}");
    assert!(matches!(
        e.reason,
        TripReason::AccelLimit | TripReason::VelocityLimit | TripReason::Workspace
    ));
}
