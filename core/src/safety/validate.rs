//! Validation of a prescription before any impedance is used (the agent "trusts nothing it
//! receives"): finite, within the bounds of (4.59) (3.29 uses the same B and K boxes),
//! passive by Theorem 1 (4.50)–(4.57), and damping ratio ζ ≥ 0.6 per axis (4.49), (4.59).
//!
//! **(4.54) as printed is garbled** (`4 b_xx b_yy ≥ (b_xx + b_yy)²` holds only for
//! b_xx = b_yy). The condition used is `4 b_xx b_yy ≥ (b_xy + b_yx)²`: with (4.53) it is
//! positive semi-definiteness of the symmetric part of B_d, the damping analogue of
//! (4.51)–(4.52) for M_d and (4.56)–(4.57) for K_d. We also check `m_yy, b_yy, k_yy ≥ 0`
//! explicitly: Theorem 1 lists only the xx entries, which implies them when the xx entry is
//! strictly positive but not when it is zero.
//!
//! Every error names the field (`impedance.damping_n_s_m[0][1]`) and the limit or condition.

use serde::{Deserialize, Serialize};

use nalgebra::SMatrix;

use crate::control::{Impedance, TdeConfig, TdeImpedance};
use crate::error::{LarError, Result, finite, positive};
use crate::kinematics::task::{Dof, TaskArm, entry};
use crate::model::Msd;

/// Bounds on a prescription: the maxima of (4.59), physically argued minima, and the minimum
/// damping ratio.
///
/// The minima (not in the thesis, which states only positivity) keep a prescription inside
/// what the home robot can display and a human arm can be:
/// - **mass ≥ 0.5 kg**: below the end-point mass of any human arm (the thesis identifies
///   1.9 kg; reduced prescriptions are 2.6–10 kg) and of the slave's own link inertia at the
///   handle; a smaller display mass turns the hand's force noise into accelerations the joint
///   limits trip on (m = 10⁻⁶ kg tripped `accel_limit` in 139 cycles);
/// - **stiffness ≥ 1 N/m**: a spring back to the task zero (a pure damper is not an arm
///   model, and its damping ratio is infinite);
/// - **natural frequency √(k/m) ≤ 60 rad/s** per axis: the reference must stay well below the
///   TDE error dynamics that track it (ω = 100 rad/s, `agent::session::ERROR_DYNAMICS`); the
///   thesis's 1-DOF impedance is at 29.9 rad/s, the demo's learned ones at 37–38 rad/s.
///
/// Damping needs no minimum of its own: ζ ≥ ζ_min with k ≥ 1 N/m and m ≥ 0.5 kg implies
/// b ≥ 2 ζ_min √(km) > 0.8 N·s/m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImpedanceBounds {
    pub mass_min_kg: f64,
    pub mass_max_kg: f64,
    pub damping_max_n_s_m: f64,
    pub stiffness_min_n_m: f64,
    pub stiffness_max_n_m: f64,
    /// Largest √(k/m) per axis, rad/s.
    pub natural_frequency_max_rad_s: f64,
    /// ζ_min of (4.59): 0.6.
    pub zeta_min: f64,
}

impl ImpedanceBounds {
    /// (4.59): m < 50, b < 1000, k < 10000, ζ > 0.6; with the minima above: m ≥ 0.5 kg,
    /// k ≥ 1 N/m, √(k/m) ≤ 60 rad/s.
    pub const THESIS: Self = Self {
        mass_min_kg: 0.5,
        mass_max_kg: 50.0,
        damping_max_n_s_m: 1000.0,
        stiffness_min_n_m: 1.0,
        stiffness_max_n_m: 10000.0,
        natural_frequency_max_rad_s: 60.0,
        zeta_min: 0.6,
    };
}

fn check_min(field: &str, v: f64, min: f64, unit: &str) -> Result<()> {
    if v < min {
        return Err(LarError::invalid(
            field,
            format!("must be >= {min} {unit}, got {v}"),
        ));
    }
    Ok(())
}

fn check_natural_frequency(field: &str, m: f64, k: f64, max_rad_s: f64) -> Result<()> {
    let w = (k / m).sqrt();
    if w > max_rad_s {
        return Err(LarError::invalid(
            field,
            format!(
                "natural frequency √(k/m) = {w:.2} rad/s is above {max_rad_s} rad/s (the TOOL \
                 reference must stay slower than the tracking loop)"
            ),
        ));
    }
    Ok(())
}

fn check_entry(field: &str, v: f64, max: f64, strictly_positive: bool) -> Result<()> {
    if strictly_positive {
        positive(field, v)?;
    } else {
        finite(field, v)?;
        if v < 0.0 {
            return Err(LarError::invalid(field, format!("must be >= 0, got {v}")));
        }
    }
    if v > max {
        return Err(LarError::invalid(
            field,
            format!("must be <= {max}, got {v}"),
        ));
    }
    Ok(())
}

fn check_zeta(field: &str, axis: Msd, zeta_min: f64) -> Result<()> {
    let z = axis.damping_ratio();
    if z < zeta_min {
        return Err(LarError::invalid(
            field,
            format!("damping ratio ζ = b/(2√(km)) = {z:.4} is below ζ_min = {zeta_min} (4.49)"),
        ));
    }
    Ok(())
}

fn equal(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}

/// Passivity by Theorem 1 (4.50)–(4.57), with (4.54) read as `4 b_xx b_yy ≥ (b_xy + b_yx)²`
/// (module docs): M_d and K_d symmetric positive semi-definite, the symmetric part of B_d
/// positive semi-definite. For `N ≤ 2` the pairwise conditions are exactly the theorem (for
/// `N = 1`: m, b, k ≥ 0); for larger `N` the smallest eigenvalue of each symmetric part is
/// checked as well. All entries must be finite. Errors name the entry and the condition.
pub fn passivity_theorem1<const N: usize>(z: &Impedance<N>) -> Result<()> {
    const M: &str = "impedance.mass_kg";
    const B: &str = "impedance.damping_n_s_m";
    const K: &str = "impedance.stiffness_n_m";
    for (n, a) in [
        (M, &z.mass_kg),
        (B, &z.damping_n_s_m),
        (K, &z.stiffness_n_m),
    ] {
        for i in 0..N {
            for j in 0..N {
                finite(&entry::<N>(n, i, j), a[(i, j)])?;
            }
        }
    }
    let fail = |field: String, why: String| Err(LarError::invalid(field, why));
    let (m, b, k) = (&z.mass_kg, &z.damping_n_s_m, &z.stiffness_n_m);
    // (4.50), (4.55): symmetric M and K.
    for (n, a, eq, sym) in [(M, m, "4.50", "m"), (K, k, "4.55", "k")] {
        for i in 0..N {
            for j in i + 1..N {
                if !equal(a[(i, j)], a[(j, i)]) {
                    return fail(
                        entry::<N>(n, i, j),
                        format!(
                            "({eq}) {sym}[{i}][{j}] = {sym}[{j}][{i}] required, got {} vs {}",
                            a[(i, j)],
                            a[(j, i)]
                        ),
                    );
                }
            }
        }
    }
    // (4.51)/(4.53)/(4.56) per diagonal entry, then (4.52)/(4.54)/(4.57) per pair of axes.
    for (n, a, sym, diag_eq, pair_eq) in [
        (M, m, "m", "4.51", "4.52"),
        (B, b, "b", "4.53", "4.54, corrected"),
        (K, k, "k", "4.56", "4.57"),
    ] {
        for i in 0..N {
            if a[(i, i)] < 0.0 {
                return fail(
                    entry::<N>(n, i, i),
                    format!("({diag_eq}) {sym}[{i}][{i}] >= 0, got {}", a[(i, i)]),
                );
            }
        }
        for i in 0..N {
            for j in i + 1..N {
                let (lhs, rhs) = if sym == "b" {
                    let s = a[(i, j)] + a[(j, i)];
                    (4.0 * a[(i, i)] * a[(j, j)], s * s)
                } else {
                    (a[(i, i)] * a[(j, j)], a[(i, j)] * a[(j, i)])
                };
                if lhs < rhs {
                    return fail(
                        entry::<N>(n, i, j),
                        format!("({pair_eq}) positive semi-definite violated: {lhs} < {rhs}"),
                    );
                }
            }
        }
        if N > 2 {
            // Positive semi-definite up to rounding: Cholesky of the symmetric part nudged by
            // a relative 1e-9 on the diagonal.
            let sym_part: SMatrix<f64, N, N> = (a + a.transpose()) * 0.5;
            let nudge = SMatrix::<f64, N, N>::identity() * (1e-9 * sym_part.abs().max().max(1.0));
            if (sym_part + nudge).cholesky().is_none() {
                return fail(
                    n.to_owned(),
                    "symmetric part not positive semi-definite".to_owned(),
                );
            }
        }
    }
    Ok(())
}

/// A prescription over `N` axes: Theorem 1, every diagonal entry within `bounds` (m > 0),
/// |off-diagonal| within the same bounds, M_d positive definite, and per axis the natural
/// frequency bound and ζ ≥ ζ_min. Errors name `impedance.<field>` (`impedance.<field>[i][j]`
/// for `N > 1`) and the limit.
pub fn validate_impedance<const N: usize>(
    z: &Impedance<N>,
    bounds: &ImpedanceBounds,
) -> Result<()> {
    passivity_theorem1(z)?;
    const M: &str = "impedance.mass_kg";
    const B: &str = "impedance.damping_n_s_m";
    const K: &str = "impedance.stiffness_n_m";
    for i in 0..N {
        let f = entry::<N>(M, i, i);
        check_entry(&f, z.mass_kg[(i, i)], bounds.mass_max_kg, true)?;
        check_min(&f, z.mass_kg[(i, i)], bounds.mass_min_kg, "kg")?;
    }
    for i in 0..N {
        let f = entry::<N>(B, i, i);
        check_entry(&f, z.damping_n_s_m[(i, i)], bounds.damping_max_n_s_m, false)?;
        let f = entry::<N>(K, i, i);
        check_entry(&f, z.stiffness_n_m[(i, i)], bounds.stiffness_max_n_m, false)?;
        check_min(&f, z.stiffness_n_m[(i, i)], bounds.stiffness_min_n_m, "N/m")?;
    }
    for (n, a, max) in [
        (M, &z.mass_kg, bounds.mass_max_kg),
        (B, &z.damping_n_s_m, bounds.damping_max_n_s_m),
        (K, &z.stiffness_n_m, bounds.stiffness_max_n_m),
    ] {
        for i in 0..N {
            for j in 0..N {
                if i != j && a[(i, j)].abs() > max {
                    return Err(LarError::invalid(
                        entry::<N>(n, i, j),
                        format!("|·| must be <= {max}, got {}", a[(i, j)]),
                    ));
                }
            }
        }
    }
    if N > 1 && z.mass_kg.cholesky().is_none() {
        return Err(LarError::invalid(M, "must be positive definite"));
    }
    for (i, axis) in z.axes().into_iter().enumerate() {
        check_natural_frequency(
            &entry::<N>(K, i, i),
            axis.m_kg,
            axis.k_n_m,
            bounds.natural_frequency_max_rad_s,
        )?;
        check_zeta(&entry::<N>(B, i, i), axis, bounds.zeta_min)?;
    }
    Ok(())
}

/// TDE configuration checks (M̄_s > 0, links > 0, finite set-point, filter design). Errors
/// name `tde.<field>`. The controller constructor runs the same checks; this lets the agent
/// reject a configuration before building anything.
pub fn validate_tde_config<const N: usize>(cfg: &TdeConfig<N>) -> Result<()>
where
    Dof<N>: TaskArm<N>,
{
    let unit = Impedance::diagonal([Msd::new(1.0, 1.0, 1.0); N]);
    TdeImpedance::new(*cfg, unit).map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_minima_refuse_what_the_robot_cannot_display() {
        let b = ImpedanceBounds::THESIS;
        let one = |m, d, k| validate_impedance(&Impedance::diagonal([Msd::new(m, d, k)]), &b);
        let field = |r: Result<()>| match r {
            Err(LarError::Invalid { field, reason }) => format!("{field}: {reason}"),
            other => format!("{other:?}"),
        };
        // The hardening probe's cases: a 1 µg display mass, a denormal mass and a huge damping.
        assert!(field(one(1e-6, 1.0, 1e-6)).starts_with("impedance.mass_kg: must be >= 0.5 kg"));
        assert!(field(one(5e-324, 1e308, 1.0)).starts_with("impedance.mass_kg"));
        assert!(field(one(2.0, 1e308, 100.0)).starts_with("impedance.damping_n_s_m: must be <="));
        // No spring: an infinite damping ratio is not a prescription.
        assert!(field(one(2.0, 50.0, 0.0)).starts_with("impedance.stiffness_n_m: must be >= 1"));
        // Too fast for the tracking loop: √(9000/2) = 67 rad/s.
        assert!(field(one(2.0, 200.0, 9000.0)).contains("natural frequency"));
        // The thesis's prescription (29.9 rad/s, ζ = 0.69) and NOTES's 2-DOF one pass.
        assert!(one(3.89, 160.14, 3467.36).is_ok());
        assert!(validate_impedance(&Impedance::notes_reduced(), &b).is_ok());
        let mut z = Impedance::notes_reduced();
        z.mass_kg[(1, 1)] = 0.1;
        assert!(field(validate_impedance(&z, &b)).starts_with("impedance.mass_kg[1][1]"));
    }

    const B: ImpedanceBounds = ImpedanceBounds::THESIS;

    #[test]
    fn thesis_prescriptions_pass() {
        validate_impedance(&Impedance::THESIS, &B).expect("3.29 is valid");
        validate_impedance(&Impedance::notes_reduced(), &B).expect("notes valid");
        validate_tde_config(&TdeConfig::<1>::THESIS).expect("ok");
        validate_tde_config(&TdeConfig::<2>::THESIS).expect("ok");
    }

    #[test]
    fn low_damping_ratio_is_rejected_naming_the_field() {
        let z = Impedance::diagonal([Msd::new(3.89, 50.0, 3467.36)]); // ζ ≈ 0.21
        let e = validate_impedance(&z, &B).expect_err("ζ < 0.6");
        assert_eq!(e.field(), Some("impedance.damping_n_s_m"));
        assert!(e.to_string().contains("ζ_min = 0.6"), "{e}");
        let mut z2 = Impedance::notes_reduced();
        z2.damping_n_s_m[(1, 1)] = 10.0; // ζ_y = 10/(2√(390·3)) = 0.146
        let e = validate_impedance(&z2, &B).expect_err("ζ_y < 0.6");
        assert_eq!(e.field(), Some("impedance.damping_n_s_m[1][1]"));
    }

    #[test]
    fn non_passive_prescriptions_are_rejected_naming_the_field() {
        let neg = Impedance::diagonal([Msd::new(3.89, 160.14, -10.0)]);
        assert_eq!(
            validate_impedance(&neg, &B).expect_err("active").field(),
            Some("impedance.stiffness_n_m")
        );
        let mut z = Impedance::notes_reduced();
        z.mass_kg[(0, 1)] = 1.0; // asymmetric M (4.50)
        let e = validate_impedance(&z, &B).expect_err("4.50");
        assert_eq!(e.field(), Some("impedance.mass_kg[0][1]"));
        assert!(e.to_string().contains("4.50"));
        let mut z = Impedance::notes_reduced();
        z.damping_n_s_m[(0, 1)] = 150.0;
        z.damping_n_s_m[(1, 0)] = 150.0; // (b_xy+b_yx)² = 90000 > 4·226·49 = 44296
        let e = validate_impedance(&z, &B).expect_err("4.54");
        assert_eq!(e.field(), Some("impedance.damping_n_s_m[0][1]"));
        // Skew damping is passive (it does no work): (4.54) corrected accepts it.
        let mut z = Impedance::notes_reduced();
        z.damping_n_s_m[(0, 1)] = 150.0;
        z.damping_n_s_m[(1, 0)] = -150.0;
        passivity_theorem1(&z).expect("skew part is lossless");
        let mut z = Impedance::notes_reduced();
        z.stiffness_n_m[(0, 1)] = 2000.0;
        z.stiffness_n_m[(1, 0)] = 2000.0; // 3400·390 < 4e6 (4.57)
        assert_eq!(
            validate_impedance(&z, &B).expect_err("4.57").field(),
            Some("impedance.stiffness_n_m[0][1]")
        );
        let mut z = Impedance::notes_reduced();
        z.damping_n_s_m[(1, 1)] = -1.0;
        assert_eq!(
            passivity_theorem1(&z).expect_err("b_yy").field(),
            Some("impedance.damping_n_s_m[1][1]")
        );
    }

    #[test]
    fn out_of_bounds_and_non_finite_are_rejected() {
        let z = Impedance::diagonal([Msd::new(60.0, 5000.0, 3467.36)]);
        let e = validate_impedance(&z, &B).expect_err("bounds");
        assert_eq!(e.field(), Some("impedance.mass_kg"));
        assert!(e.to_string().contains("<= 50"));
        let z = Impedance::diagonal([Msd::new(3.89, 160.14, f64::NAN)]);
        assert_eq!(
            validate_impedance(&z, &B).expect_err("nan").field(),
            Some("impedance.stiffness_n_m")
        );
        let mut z2 = Impedance::notes_reduced();
        z2.stiffness_n_m[(0, 0)] = f64::INFINITY;
        assert_eq!(
            validate_impedance(&z2, &B).expect_err("inf").field(),
            Some("impedance.stiffness_n_m[0][0]")
        );
        let cfg = TdeConfig {
            nominal_inertia_kg_m2: [0.0],
            ..TdeConfig::<1>::THESIS
        };
        assert_eq!(
            validate_tde_config(&cfg).expect_err("M̄").field(),
            Some("tde.nominal_inertia_kg_m2")
        );
    }
}
