//! Tests of the stability module against the thesis's reproducible numbers (NOTES.md) and first
//! principles.

use super::*;
use crate::poly::{Poly, Rational};
use nalgebra::Matrix2;
use num_complex::Complex64;
use proptest::prelude::*;

const M: f64 = 0.015;
const B: f64 = 0.01822;

fn robot() -> MassDamper {
    MassDamper { m: M, b: B }
}

fn set1() -> BilateralPebGains {
    BilateralPebGains {
        kvm: 0.1,
        kpm: 20.0,
        kvs: 0.1,
        kps: 12.0,
    }
}

fn set2() -> BilateralPebGains {
    BilateralPebGains {
        kvm: 0.1,
        kpm: 32.0,
        kvs: 0.1,
        kps: 10.0,
    }
}

fn tri_gains() -> TrilateralPebGains {
    TrilateralPebGains {
        kvm1: 0.1,
        kpm1: 4.0,
        kvm2: 0.1,
        kpm2: 4.0,
        kvs: 0.2,
        kps: 8.0,
    }
}

fn bilateral(g: BilateralPebGains) -> NetworkSpec {
    NetworkSpec::BilateralPeb {
        master: robot(),
        slave: robot(),
        gains: g,
    }
}

fn close(a: Complex64, b: Complex64) -> bool {
    (a - b).norm() <= 1e-9 * (1.0 + b.norm())
}

/// A non-reciprocal two-port with frequency-dependent entries, for the augmentation tests.
fn test_two_port() -> Network {
    Network::from_coefficients(&[
        vec![
            (vec![0.2, 1.5, 30.0], vec![1.0, 0.0]),
            (vec![-0.7, 4.0], vec![1.0, 2.0]),
        ],
        vec![
            (vec![1.3, 9.0], vec![1.0, 0.0]),
            (vec![0.05, 0.8, 12.0], vec![1.0, 0.0]),
        ],
    ])
    .expect("valid network")
}

const OMEGAS: [f64; 5] = [0.03, 0.7, 3.0, 41.0, 900.0];

#[test]
fn table_5_1_inp_inp_and_osp_osp_and_inp_osp() {
    let net = test_two_port();
    let (a, b) = (0.13, 0.4);
    let inp_inp = net
        .augmented(&[Termination::Inp(a), Termination::Inp(b)])
        .expect("two terminations");
    let osp_osp = net
        .augmented(&[Termination::Osp(a), Termination::Osp(b)])
        .expect("two terminations");
    let inp_osp = net
        .augmented(&[Termination::Inp(a), Termination::Osp(b)])
        .expect("two terminations");
    for w in OMEGAS {
        let z = net.eval_jw(w);
        let (z11, z12, z21, z22) = (z[(0, 0)], z[(0, 1)], z[(1, 0)], z[(1, 1)]);
        let det = z11 * z22 - z12 * z21;
        // INP–INP: [[Z11 − a, Z12], [Z21, Z22 − b]].
        let g = inp_inp.eval_jw(w);
        assert!(close(g[(0, 0)], z11 - a) && close(g[(1, 1)], z22 - b));
        assert!(close(g[(0, 1)], z12) && close(g[(1, 0)], z21));
        // OSP–OSP: [[N, Z12], [Z21, M]] / (aN + bZ22 + 1), N = Z11 + bΔ, M = Z22 + aΔ.
        let (n, m) = (z11 + b * det, z22 + a * det);
        let den = a * n + b * z22 + 1.0;
        let g = osp_osp.eval_jw(w);
        assert!(close(g[(0, 0)], n / den) && close(g[(1, 1)], m / den));
        assert!(close(g[(0, 1)], z12 / den) && close(g[(1, 0)], z21 / den));
        // INP–OSP (legible entries): (N − abZ22 − a)/(1 + bZ22), Z12/(1 + bZ22), Z21/(1 + bZ22).
        let g = inp_osp.eval_jw(w);
        let d = 1.0 + b * z22;
        assert!(close(g[(0, 0)], (n - a * b * z22 - a) / d));
        assert!(close(g[(0, 1)], z12 / d) && close(g[(1, 0)], z21 / d));
    }
}

#[test]
fn equation_5_13_three_inp_terminations() {
    let net = Network::trilateral_peb([0.01, 0.02, 0.03], [0.0, 0.1, 0.0], 0.3, tri_gains())
        .expect("valid");
    let (a, b, c) = (0.01, 0.02, 0.05);
    let aug = net
        .augmented(&[
            Termination::Inp(a),
            Termination::Inp(b),
            Termination::Inp(c),
        ])
        .expect("three terminations");
    for w in OMEGAS {
        let z = net.eval_jw(w);
        let g = aug.eval_jw(w);
        let sop = [a, b, c];
        for i in 0..3 {
            for j in 0..3 {
                let want = if i == j {
                    z[(i, j)] - sop[i]
                } else {
                    z[(i, j)]
                };
                assert!(close(g[(i, j)], want), "({i},{j}) at {w}");
            }
        }
    }
}

#[test]
fn rational_augmentation_matches_chain_cascade_for_every_class_pair() {
    let net = test_two_port();
    let classes = [
        Termination::Passive,
        Termination::Isp(0.2),
        Termination::Inp(0.07),
        Termination::Osp(0.6),
        Termination::Onp(0.3),
        Termination::Dnp(0.25),
    ];
    for t1 in classes {
        for t2 in classes {
            let aug = net.augmented(&[t1, t2]).expect("two terminations");
            for w in OMEGAS {
                let z = net.eval_jw(w);
                let z = Matrix2::new(z[(0, 0)], z[(0, 1)], z[(1, 0)], z[(1, 1)]);
                let want = network::augment_by_chain(&z, [t1, t2]).expect("chain form exists");
                let got = aug.eval_jw(w);
                for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    assert!(
                        (got[(i, j)] - want[(i, j)]).norm() <= 1e-7 * (1.0 + want[(i, j)].norm()),
                        "{t1:?}-{t2:?} ({i},{j}) at {w}: {} vs {}",
                        got[(i, j)],
                        want[(i, j)]
                    );
                }
            }
        }
    }
}

/// The augmented network terminated by a passive Z_p sees the same coupled system as the bare
/// network terminated by Z_a = Z_2 + Z_p ‖ Z_1: the driving-point impedance at port 1 with
/// port 2 terminated must agree.
#[test]
fn augmentation_preserves_the_coupled_system() {
    let net = test_two_port();
    let (t1, t2) = (Termination::Dnp(0.25), Termination::Onp(0.3));
    let aug = net.augmented(&[t1, t2]).expect("two terminations");
    let zp2 = Complex64::new(0.8, -1.7);
    let za2 = t2.from_passive(zp2);
    for w in OMEGAS {
        // Input impedance at port 1 with port 2 terminated by z_t: Z11 − Z12 Z21 / (Z22 + z_t).
        let zin = |z: &nalgebra::DMatrix<Complex64>, zt: Complex64| {
            z[(0, 0)] - z[(0, 1)] * z[(1, 0)] / (z[(1, 1)] + zt)
        };
        let bare = zin(&net.eval_jw(w), za2);
        let d1 = t1.series_shunt();
        // Seen through port 1's decomposition from Z_p1: (bare + Z_2) ‖ Z_1.
        let through = 1.0 / (1.0 / (bare + d1.series) + d1.shunt_conductance);
        assert!(close(zin(&aug.eval_jw(w), zp2), through), "at {w}");
    }
}

#[test]
fn bilateral_case_study_matches_the_thesis() {
    let grid = FrequencyGrid::wide();
    let terms = [Termination::Inp(0.01), Termination::Inp(0.01)];
    let r1 = analyze(&bilateral(set1()), &terms, &grid).expect("set 1");
    let r2 = analyze(&bilateral(set2()), &terms, &grid).expect("set 2");
    assert!(r1.llewellyn.stable && r1.series_shunt.stable, "{r1:#?}");
    assert!(r2.llewellyn.stable, "{:#?}", r2.llewellyn);
    assert!(!r2.series_shunt.stable, "{:#?}", r2.series_shunt);
    let cf1 = r1.closed_form.as_ref().expect("(5.16) applies");
    let cf2 = r2.closed_form.as_ref().expect("(5.16) applies");
    assert!(cf1.stable && !cf2.stable);
    assert!(r1.warnings.is_empty() && r2.warnings.is_empty());
    // The binding frequency is ω → 0 (the closed form's limit): the sweep's worst point is the
    // grid's lower edge, and its value there matches the closed form's limit.
    assert!(r2.series_shunt.worst_omega_rad_s <= 2.0 * grid.min_rad_s);
    assert_eq!(
        r2.series_shunt.failed_condition.as_deref(),
        Some("2Re(Z11)Re(Z22) - Re(Z12Z21) - |Z12Z21| >= 0 (5.5)")
    );
    // ω → 0 limit of (5.5c) on (5.15): 2PQ − (K_vm K_ps + K_vs K_pm)²/(2 K_pm K_ps).
    let limit = |g: BilateralPebGains, a: f64| {
        let p = B + g.kvm - a;
        let x = 2.0 * p * p - (g.kvm * g.kps + g.kvs * g.kpm).powi(2) / (2.0 * g.kpm * g.kps);
        x.signum() * (x.abs() / 2.0).sqrt()
    };
    for (r, g) in [(&r1, set1()), (&r2, set2())] {
        assert!(
            (r.series_shunt.margin - limit(g, 0.01)).abs() < 1e-4,
            "{}",
            r.series_shunt.margin
        );
        assert!(
            (r.llewellyn.margin - limit(g, 0.0)).abs() < 1e-4,
            "{}",
            r.llewellyn.margin
        );
    }
}

#[test]
fn trilateral_case_study_is_stable_under_the_thesis_reading() {
    let spec = NetworkSpec::TrilateralPeb {
        masses: [M, M, M],
        dampings: [0.0; 3],
        alpha: 0.5,
        gains: tri_gains(),
    };
    let terms = [
        Termination::Passive,
        Termination::Passive,
        Termination::Inp(0.1),
    ];
    let r = analyze(&spec, &terms, &FrequencyGrid::wide()).expect("valid case");
    let sym = r.symmetrization.expect("three-port");
    assert!(sym.holds && sym.residual < 1e-12, "{sym:?}");
    assert!(r.series_shunt.stable, "{:#?}", r.series_shunt);
    assert!(r.llewellyn.stable);
    assert!(r.closed_form.as_ref().expect("(5.20) applies").stable);
    // The branch-consistent reading fails: the common mode (all robots moving together) has
    // no controller damping and the environment injects c·v². At high frequency (5.11) tends to
    // 2·(¾)·K_vm1·K_vm2·(−c) < 0.
    let c = r
        .series_shunt_consistent_branch
        .as_ref()
        .expect("three-port");
    assert!(!c.stable);
    assert_eq!(r.warnings.len(), 1);
    // And a specific INP termination of SOP 0.09 < c (a negative damper) with free users
    // indeed destabilises it, as does the thesis's own virtual environment 1/(s+√1.25)².
    let net = spec.build().expect("valid");
    let zero = Rational::constant(0.0);
    let neg = Rational::constant(-0.09);
    let cl = closed_loop_poles(&net, &[zero.clone(), zero.clone(), neg]).expect("valid");
    assert!(!cl.stable && cl.max_real_part > 1.0, "{cl:?}");
    let env = Rational::new(
        Poly::constant(1.0),
        Poly::new(vec![1.25, 2.0 * 1.25_f64.sqrt(), 1.0]),
    );
    let cl = closed_loop_poles(&net, &[zero.clone(), zero, env]).expect("valid");
    assert!(!cl.stable && cl.max_real_part > 0.4, "{cl:?}");
}

#[test]
fn symmetrization_holds_only_for_half_authority() {
    let grid = FrequencyGrid::new(0.01, 100.0, 50).expect("valid");
    for (alpha, holds) in [(0.5, true), (0.3, false), (0.8, false)] {
        let net = Network::trilateral_peb([M, M, M], [0.0; 3], alpha, tri_gains()).expect("ok");
        let s = symmetrization(&net, &grid).expect("three-port");
        assert_eq!(s.holds, holds, "α = {alpha}: {s:?}");
    }
    let net = Network::trilateral_peb([M, M, M], [0.0; 3], 0.3, tri_gains()).expect("ok");
    let r = analyze(&NetworkSpec::Matrix(net), &[Termination::Passive; 3], &grid).expect("runs");
    assert!(!r.series_shunt.stable);
    assert!(
        r.series_shunt
            .failed_condition
            .as_deref()
            .is_some_and(|s| s.contains("(5.6)"))
    );
}

#[test]
fn closed_loop_poles_show_set_2_going_unstable() {
    // INP springs with negative damping −0.0099 (SOP 0.0099 < 0.01) at both ports.
    let t = |k: f64| Rational::new(Poly::new(vec![k, -0.0099]), Poly::s());
    let terms = [t(3.162), t(25.12)];
    let n2 = bilateral(set2()).build().expect("valid");
    let n1 = bilateral(set1()).build().expect("valid");
    let c2 = closed_loop_poles(&n2, &terms).expect("valid");
    let c1 = closed_loop_poles(&n1, &terms).expect("valid");
    assert!(!c2.stable && c2.max_real_part > 0.2, "{c2:?}");
    assert!(c1.stable, "{c1:?}");
    // The thesis's virtual operators 1/(s+√12.5)² leave both sets stable (closed loop).
    let op = Rational::new(
        Poly::constant(1.0),
        Poly::new(vec![12.5, 2.0 * 12.5_f64.sqrt(), 1.0]),
    );
    for n in [&n1, &n2] {
        assert!(
            closed_loop_poles(n, &[op.clone(), op.clone()])
                .expect("valid")
                .stable
        );
    }
}

#[test]
fn sop_of_the_virtual_operators() {
    let grid = FrequencyGrid::wide();
    for (k, sop) in [(12.5_f64, 0.01), (1.25, 0.1)] {
        let g = Rational::new(Poly::constant(1.0), Poly::new(vec![k, 2.0 * k.sqrt(), 1.0]));
        let idx = nyquist_indices(&g, &grid).expect("valid");
        assert!((idx.input_index + sop).abs() < 1e-9 * sop, "{idx:?}");
        assert!((idx.input_worst_omega_rad_s - (3.0 * k).sqrt()).abs() < 1e-3);
        assert_eq!(idx.input_class(), Termination::Inp(-idx.input_index));
        assert!(idx.poles_in_open_lhp);
    }
}

#[test]
fn msd_classes_from_the_nyquist_locus() {
    let grid = FrequencyGrid::wide();
    let (m, b, k) = (1.92, 55.54, 1454.52);
    let z = Rational::msd_impedance(m, b, k);
    let zi = nyquist_indices(&z, &grid).expect("valid");
    // Impedance: Re Z = b, ISP with EOP b.
    assert!((zi.input_index - b).abs() < 1e-9 * b);
    assert!(matches!(zi.input_class(), Termination::Isp(d) if (d - b).abs() < 1e-6));
    // Admittance: Re Y / |Y|² = b, OSP with EOP b; |Y| ≤ 1/b at resonance, DNP with ρ = b/2.
    let y = z.recip();
    let yi = nyquist_indices(&y, &grid).expect("valid");
    assert!((yi.output_index - b).abs() < 1e-9 * b, "{yi:?}");
    assert!((yi.dnp_sop - b / 2.0).abs() < 1e-6 * b, "{yi:?}");
    assert!((yi.peak_omega_rad_s - (k / m).sqrt()).abs() < 1e-3 * (k / m).sqrt());
    assert!(yi.poles_in_open_lhp);
    // A mass-spring with negative damping −b is INP with SOP b.
    let zn = Rational::msd_impedance(m, -b, k);
    assert!(
        matches!(nyquist_indices(&zn, &grid).expect("valid").input_class(),
        Termination::Inp(e) if (e - b).abs() < 1e-6)
    );
}

/// Simulate a mass-spring-damper arm driven by a prescribed smooth motion that starts and ends
/// at rest at the origin: the energy it absorbs is exactly `b∫v²`, so the input index is `b`;
/// seen as an admittance (input f, output v) the same record gives the OSP index via `∫f²`.
#[test]
fn msd_classes_from_force_and_velocity() {
    let (m, b, k) = (1.92, 55.54, 1454.52);
    let dt = 1e-4;
    let t_end = 2.0;
    let n = (t_end / dt) as usize + 1;
    let w = 2.0 * std::f64::consts::PI / t_end;
    // x = A sin²(wt/2)·sin(3wt): zero position and velocity at both ends.
    let (mut f, mut v) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for i in 0..n {
        let t = i as f64 * dt;
        let a = 0.02;
        let (s1, c1) = ((w * t / 2.0).sin(), (w * t / 2.0).cos());
        let (s3, c3) = ((3.0 * w * t).sin(), (3.0 * w * t).cos());
        let x = a * s1 * s1 * s3;
        let xd = a * (w * s1 * c1 * s3 + 3.0 * w * s1 * s1 * c3);
        let xdd = a
            * (w * w / 2.0 * (c1 * c1 - s1 * s1) * s3 + 2.0 * 3.0 * w * w * s1 * c1 * c3
                - 9.0 * w * w * s1 * s1 * s3);
        f.push(m * xdd + b * xd + k * x);
        v.push(xd);
    }
    let e = energy_indices(&f, &v, dt, 0.0, 0.1).expect("valid record");
    assert!((e.input_index - b).abs() < 1e-3 * b, "{e:?}");
    assert!(matches!(e.input_class(), Termination::Isp(_)));
    assert!(e.output_index > 0.0 && e.min_energy_j >= -1e-9);
    // Invert the record's power flow (an active arm returning the energy): INP.
    let fneg: Vec<f64> = f.iter().map(|x| -x).collect();
    let e = energy_indices(&fneg, &v, dt, 0.0, 0.1).expect("valid record");
    assert!(
        matches!(e.input_class(), Termination::Inp(s) if s > b * 0.99),
        "{e:?}"
    );
    let err = energy_indices(&f, &v[..10], dt, 0.0, 0.0).expect_err("length mismatch");
    assert_eq!(err.field(), Some("velocity_m_s"));
}

#[test]
fn dfr_impedance_matches_the_equations_of_motion() {
    let t = crate::teleop::OneDofTeleoperator::table_3_2();
    let net = Network::dfr_1dof(&t).expect("valid");
    let (mm, ms, bs) = (
        t.master_inertia_kg_m2,
        t.slave_inertia_kg_m2,
        t.slave_damping_nms_rad,
    );
    for w in OMEGAS {
        let s = Complex64::new(0.0, w);
        let l2 = t.master_link_m * t.master_link_m;
        let cs = t.kv + t.kp / s;
        let zs = ms * s + bs;
        let zm = mm * s;
        // From (3.4)–(3.5) with F_p = Z21 Ẏ_m + Z22 Ẏ_s and F_th = Z11 Ẏ_m + Z12 Ẏ_s.
        let z = net.eval_jw(w);
        assert!(close(z[(0, 0)], (zm + t.kf * cs) / l2));
        assert!(close(z[(0, 1)], -t.kf * (cs + zs) / l2));
        assert!(close(z[(1, 0)], -cs / l2));
        assert!(close(z[(1, 1)], (cs + zs) / l2));
    }
    let r = analyze(
        &NetworkSpec::Dfr1Dof(t),
        &[Termination::Passive, Termination::Passive],
        &FrequencyGrid::wide(),
    )
    .expect("runs");
    // |Z12 Z21| = K_f|C_s||C_s + Z_s|/L⁴ grows like ω while Re Z11·Re Z22 is constant: the
    // ideal DFR teleoperator is not absolutely stable, and the sweep finds it at the grid's top.
    assert!(!r.llewellyn.stable);
    assert!(r.llewellyn.worst_omega_rad_s >= 0.999 * FrequencyGrid::wide().max_rad_s);
}

#[test]
fn closed_form_5_20_requires_equal_ratios() {
    let mut g = tri_gains();
    assert!(closed_form::trilateral_peb_5_20(g, 0.1).stable);
    g.kpm2 = 5.0;
    assert!(!closed_form::trilateral_peb_5_20(g, 0.1).stable);
}

#[test]
fn classify_transfer_function_feeds_the_check() {
    let grid = FrequencyGrid::wide();
    let k: f64 = 1.25;
    let g = Rational::new(Poly::constant(1.0), Poly::new(vec![k, 2.0 * k.sqrt(), 1.0]));
    let t = classify::classify_transfer_function(&g, &grid, classify::Side::Input, "env")
        .expect("stable locus");
    assert!(matches!(t, Termination::Inp(c) if (c - 0.1).abs() < 1e-9));
    let unstable = Rational::from_descending(&[1.0], &[1.0, -1.0]);
    let e = classify::classify_transfer_function(&unstable, &grid, classify::Side::Input, "env")
        .expect_err("RHP pole");
    assert_eq!(e.field(), Some("env"));
}

#[test]
fn malformed_networks_name_the_field() {
    let e = Network::from_coefficients(&[vec![(vec![1.0], vec![1.0])]]).expect_err("1-port");
    assert_eq!(e.field(), Some("z"));
    let e = Network::from_coefficients(&[
        vec![(vec![1.0], vec![1.0]), (vec![1.0], vec![0.0])],
        vec![(vec![1.0], vec![1.0]), (vec![1.0], vec![1.0])],
    ])
    .expect_err("zero denominator");
    assert_eq!(e.field(), Some("z[0][1].den"));
    let e = Network::trilateral_peb([M, M, M], [0.0; 3], 1.5, tri_gains()).expect_err("alpha");
    assert_eq!(e.field(), Some("alpha"));
    let e = FrequencyGrid::new(10.0, 1.0, 10).expect_err("max < min");
    assert_eq!(e.field(), Some("omega_rad_s.max"));
}

fn sweep_grid() -> FrequencyGrid {
    FrequencyGrid::new(1e-4, 1e5, 400).expect("valid")
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// (5.16) is necessary and sufficient: it agrees with the sweep of (5.14) away from the
    /// boundary (where the ω → 0 limit is approached only as ω_min → 0).
    #[test]
    fn closed_form_5_16_agrees_with_the_sweep(
        kvm in 0.0..0.5_f64, kpm in 0.5..50.0_f64, kvs in 0.0..0.5_f64, kps in 0.5..50.0_f64,
        bm in 0.0..0.1_f64, bs in 0.0..0.1_f64, a in -0.05..0.1_f64, b in -0.05..0.1_f64,
    ) {
        let master = MassDamper { m: 0.015, b: bm };
        let slave = MassDamper { m: 0.02, b: bs };
        let gains = BilateralPebGains { kvm, kpm, kvs, kps };
        let cls = |x: f64| if x >= 0.0 { Termination::Inp(x) } else { Termination::Isp(-x) };
        let cf = closed_form::bilateral_peb_5_16(master, slave, gains, a, b);
        let worst = cf.inequalities.iter().map(|i| i.value.abs()).fold(f64::INFINITY, f64::min);
        prop_assume!(worst > 1e-4);
        let spec = NetworkSpec::BilateralPeb { master, slave, gains };
        let r = analyze(&spec, &[cls(a), cls(b)], &sweep_grid()).expect("valid case");
        prop_assert_eq!(cf.stable, r.series_shunt.stable, "{:?} {:?}", cf, r.series_shunt);
    }

    /// (5.20) on its manifold K_vm1/K_pm1 = K_vm2/K_pm2 is exactly Lemma 5.5 (principal roots)
    /// on the augmented (5.19); off it, (5.20) never holds.
    #[test]
    fn closed_form_5_20_agrees_with_the_sweep(
        kvm1 in 0.02..1.0_f64, r in 0.005..0.2_f64, scale2 in 0.2..5.0_f64,
        kvs in 0.02..1.0_f64, kps in 0.5..40.0_f64, c in 0.0..0.3_f64,
    ) {
        let gains = TrilateralPebGains {
            kvm1, kpm1: kvm1 / r, kvm2: kvm1 * scale2, kpm2: kvm1 * scale2 / r, kvs, kps,
        };
        let cf = closed_form::trilateral_peb_5_20(gains, c);
        let near = cf.inequalities.iter().skip(2).chain(cf.inequalities.first())
            .map(|i| i.value.abs()).fold(f64::INFINITY, f64::min);
        prop_assume!(near > 1e-3);
        let spec = NetworkSpec::TrilateralPeb {
            masses: [0.015, 0.02, 0.01], dampings: [0.0; 3], alpha: 0.5, gains,
        };
        let terms = [Termination::Passive, Termination::Passive, Termination::Inp(c)];
        let res = analyze(&spec, &terms, &sweep_grid()).expect("valid case");
        prop_assert_eq!(cf.stable, res.series_shunt.stable, "{:?} {:?}", cf, res.series_shunt);
    }
}

/// The random gain sets of the property tests are not all on one side: with a fixed seed, 60
/// sets of each family agree with the sweep and at least 10 fall on each side.
#[test]
fn random_gain_sets_cover_both_verdicts() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(20141214);
    let grid = sweep_grid();
    let (mut counts, mut n) = ([0usize; 2], 0);
    while n < 60 {
        let master = MassDamper {
            m: 0.015,
            b: rng.random_range(0.0..0.1),
        };
        let slave = MassDamper {
            m: 0.02,
            b: rng.random_range(0.0..0.1),
        };
        let gains = BilateralPebGains {
            kvm: rng.random_range(0.0..0.5),
            kpm: rng.random_range(0.5..50.0),
            kvs: rng.random_range(0.0..0.5),
            kps: rng.random_range(0.5..50.0),
        };
        let (a, b) = (rng.random_range(0.0..0.1), rng.random_range(0.0..0.1));
        let cf = closed_form::bilateral_peb_5_16(master, slave, gains, a, b);
        if cf.inequalities.iter().any(|i| i.value.abs() < 1e-4) {
            continue;
        }
        let spec = NetworkSpec::BilateralPeb {
            master,
            slave,
            gains,
        };
        let r = analyze(&spec, &[Termination::Inp(a), Termination::Inp(b)], &grid).expect("ok");
        assert_eq!(cf.stable, r.series_shunt.stable, "{cf:?}");
        counts[usize::from(cf.stable)] += 1;
        n += 1;
    }
    assert!(counts.iter().all(|c| *c >= 10), "(5.16) {counts:?}");
    let (mut counts, mut n) = ([0usize; 2], 0);
    while n < 60 {
        let r = rng.random_range(0.005..0.2);
        let kvm1 = rng.random_range(0.02..1.0);
        let kvm2 = rng.random_range(0.02..1.0);
        let gains = TrilateralPebGains {
            kvm1,
            kpm1: kvm1 / r,
            kvm2,
            kpm2: kvm2 / r,
            kvs: rng.random_range(0.02..1.0),
            kps: rng.random_range(0.5..40.0),
        };
        let c = rng.random_range(0.0..0.3);
        let cf = closed_form::trilateral_peb_5_20(gains, c);
        if cf
            .inequalities
            .iter()
            .skip(2)
            .chain(cf.inequalities.first())
            .any(|i| i.value.abs() < 1e-3)
        {
            continue;
        }
        let spec = NetworkSpec::TrilateralPeb {
            masses: [0.015, 0.02, 0.01],
            dampings: [0.0; 3],
            alpha: 0.5,
            gains,
        };
        let terms = [
            Termination::Passive,
            Termination::Passive,
            Termination::Inp(c),
        ];
        let res = analyze(&spec, &terms, &grid).expect("ok");
        assert_eq!(cf.stable, res.series_shunt.stable, "{cf:?}");
        counts[usize::from(cf.stable)] += 1;
        n += 1;
    }
    assert!(counts.iter().all(|c| *c >= 10), "(5.20) {counts:?}");
}
