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

use crate::control::{Impedance1, Impedance2, TdeConfig1, TdeConfig2};
use crate::error::{LarError, Result, finite, positive};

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

fn check_zeta(field: &str, m: f64, b: f64, k: f64, zeta_min: f64) -> Result<()> {
    let z = Impedance1 {
        mass_kg: m,
        damping_n_s_m: b,
        stiffness_n_m: k,
    }
    .damping_ratio();
    if z < zeta_min {
        return Err(LarError::invalid(
            field,
            format!("damping ratio ζ = b/(2√(km)) = {z:.4} is below ζ_min = {zeta_min} (4.49)"),
        ));
    }
    Ok(())
}

/// 1-DOF prescription: M_d > 0, B_d ≥ 0, K_d ≥ 0 (passive), within `bounds`, ζ ≥ ζ_min.
/// Errors name `impedance.<field>`.
pub fn validate_impedance1(z: &Impedance1, bounds: &ImpedanceBounds) -> Result<()> {
    check_entry("impedance.mass_kg", z.mass_kg, bounds.mass_max_kg, true)?;
    check_min("impedance.mass_kg", z.mass_kg, bounds.mass_min_kg, "kg")?;
    check_entry(
        "impedance.damping_n_s_m",
        z.damping_n_s_m,
        bounds.damping_max_n_s_m,
        false,
    )?;
    check_entry(
        "impedance.stiffness_n_m",
        z.stiffness_n_m,
        bounds.stiffness_max_n_m,
        false,
    )?;
    check_min(
        "impedance.stiffness_n_m",
        z.stiffness_n_m,
        bounds.stiffness_min_n_m,
        "N/m",
    )?;
    check_natural_frequency(
        "impedance.stiffness_n_m",
        z.mass_kg,
        z.stiffness_n_m,
        bounds.natural_frequency_max_rad_s,
    )?;
    check_zeta(
        "impedance.damping_n_s_m",
        z.mass_kg,
        z.damping_n_s_m,
        z.stiffness_n_m,
        bounds.zeta_min,
    )
}

fn equal(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1.0)
}

/// Theorem 1 (4.50)–(4.57), with (4.54) read as `4 b_xx b_yy ≥ (b_xy + b_yx)²` (module docs).
/// All entries must be finite. Errors name the entry and the condition.
pub fn passivity_theorem1(z: &Impedance2) -> Result<()> {
    let names = [
        ("impedance.mass_kg", &z.mass_kg),
        ("impedance.damping_n_s_m", &z.damping_n_s_m),
        ("impedance.stiffness_n_m", &z.stiffness_n_m),
    ];
    for (n, a) in names {
        for i in 0..2 {
            for j in 0..2 {
                finite(&format!("{n}[{i}][{j}]"), a[i][j])?;
            }
        }
    }
    let (m, b, k) = (&z.mass_kg, &z.damping_n_s_m, &z.stiffness_n_m);
    let fail = |field: &str, why: String| Err(LarError::invalid(field, why));
    if !equal(m[0][1], m[1][0]) {
        return fail(
            "impedance.mass_kg[0][1]",
            format!(
                "(4.50) m_xy = m_yx required, got {} vs {}",
                m[0][1], m[1][0]
            ),
        );
    }
    if m[0][0] < 0.0 {
        return fail(
            "impedance.mass_kg[0][0]",
            format!("(4.51) m_xx >= 0, got {}", m[0][0]),
        );
    }
    if m[1][1] < 0.0 {
        return fail(
            "impedance.mass_kg[1][1]",
            format!("m_yy >= 0, got {}", m[1][1]),
        );
    }
    if m[0][0] * m[1][1] < m[0][1] * m[1][0] {
        return fail(
            "impedance.mass_kg[0][1]",
            "(4.52) m_xx m_yy >= m_xy m_yx violated".to_string(),
        );
    }
    if b[0][0] < 0.0 {
        return fail(
            "impedance.damping_n_s_m[0][0]",
            format!("(4.53) b_xx >= 0, got {}", b[0][0]),
        );
    }
    if b[1][1] < 0.0 {
        return fail(
            "impedance.damping_n_s_m[1][1]",
            format!("b_yy >= 0, got {}", b[1][1]),
        );
    }
    let s = b[0][1] + b[1][0];
    if 4.0 * b[0][0] * b[1][1] < s * s {
        return fail(
            "impedance.damping_n_s_m[0][1]",
            format!(
                "(4.54, corrected) 4 b_xx b_yy >= (b_xy + b_yx)² violated: {} < {}",
                4.0 * b[0][0] * b[1][1],
                s * s
            ),
        );
    }
    if !equal(k[0][1], k[1][0]) {
        return fail(
            "impedance.stiffness_n_m[0][1]",
            format!(
                "(4.55) k_xy = k_yx required, got {} vs {}",
                k[0][1], k[1][0]
            ),
        );
    }
    if k[0][0] < 0.0 {
        return fail(
            "impedance.stiffness_n_m[0][0]",
            format!("(4.56) k_xx >= 0, got {}", k[0][0]),
        );
    }
    if k[1][1] < 0.0 {
        return fail(
            "impedance.stiffness_n_m[1][1]",
            format!("k_yy >= 0, got {}", k[1][1]),
        );
    }
    if k[0][0] * k[1][1] < k[0][1] * k[1][0] {
        return fail(
            "impedance.stiffness_n_m[0][1]",
            "(4.57) k_xx k_yy >= k_xy k_yx violated".to_string(),
        );
    }
    Ok(())
}

/// 2-DOF prescription: Theorem 1, M_d invertible (det > 0), diagonal entries within `bounds`
/// (m > 0), |off-diagonal| within the same bounds, ζ ≥ ζ_min per axis.
pub fn validate_impedance2(z: &Impedance2, bounds: &ImpedanceBounds) -> Result<()> {
    passivity_theorem1(z)?;
    let maxes = [
        ("impedance.mass_kg", &z.mass_kg, bounds.mass_max_kg),
        (
            "impedance.damping_n_s_m",
            &z.damping_n_s_m,
            bounds.damping_max_n_s_m,
        ),
        (
            "impedance.stiffness_n_m",
            &z.stiffness_n_m,
            bounds.stiffness_max_n_m,
        ),
    ];
    for (n, a, max) in maxes {
        for i in 0..2 {
            for j in 0..2 {
                let f = format!("{n}[{i}][{j}]");
                if i == j {
                    check_entry(&f, a[i][i], max, n == "impedance.mass_kg")?;
                } else if a[i][j].abs() > max {
                    return Err(LarError::invalid(
                        f,
                        format!("|·| must be <= {max}, got {}", a[i][j]),
                    ));
                }
            }
        }
    }
    let det = z.mass().determinant();
    if det <= 0.0 {
        return Err(LarError::invalid(
            "impedance.mass_kg",
            format!("must be positive definite (det = {det})"),
        ));
    }
    for i in 0..2 {
        check_min(
            &format!("impedance.mass_kg[{i}][{i}]"),
            z.mass_kg[i][i],
            bounds.mass_min_kg,
            "kg",
        )?;
        check_min(
            &format!("impedance.stiffness_n_m[{i}][{i}]"),
            z.stiffness_n_m[i][i],
            bounds.stiffness_min_n_m,
            "N/m",
        )?;
        check_natural_frequency(
            &format!("impedance.stiffness_n_m[{i}][{i}]"),
            z.mass_kg[i][i],
            z.stiffness_n_m[i][i],
            bounds.natural_frequency_max_rad_s,
        )?;
        check_zeta(
            &format!("impedance.damping_n_s_m[{i}][{i}]"),
            z.mass_kg[i][i],
            z.damping_n_s_m[i][i],
            z.stiffness_n_m[i][i],
            bounds.zeta_min,
        )?;
    }
    Ok(())
}

/// TDE configuration checks (M̄_s > 0, link > 0, finite set-point, filter design). Errors name
/// `tde.<field>`. The controller constructor runs the same checks; this lets the agent reject
/// a configuration before building anything.
pub fn validate_tde_config1(cfg: &TdeConfig1) -> Result<()> {
    crate::control::TdeImpedance1::new(*cfg, Impedance1::THESIS).map(|_| ())
}

/// 2-DOF counterpart of [`validate_tde_config1`].
pub fn validate_tde_config2(cfg: &TdeConfig2) -> Result<()> {
    crate::control::TdeImpedance2::new(*cfg, Impedance2::notes_reduced()).map(|_| ())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_minima_refuse_what_the_robot_cannot_display() {
        let b = ImpedanceBounds::THESIS;
        let one = |m, d, k| {
            validate_impedance1(
                &Impedance1 {
                    mass_kg: m,
                    damping_n_s_m: d,
                    stiffness_n_m: k,
                },
                &b,
            )
        };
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
        assert!(validate_impedance2(&Impedance2::notes_reduced(), &b).is_ok());
        let mut z = Impedance2::notes_reduced();
        z.mass_kg[1][1] = 0.1;
        assert!(field(validate_impedance2(&z, &b)).starts_with("impedance.mass_kg[1][1]"));
    }

    const B: ImpedanceBounds = ImpedanceBounds::THESIS;

    #[test]
    fn thesis_prescriptions_pass() {
        validate_impedance1(&Impedance1::THESIS, &B).expect("3.29 is valid");
        validate_impedance2(&Impedance2::notes_reduced(), &B).expect("notes valid");
        validate_tde_config1(&TdeConfig1::THESIS).expect("ok");
        validate_tde_config2(&TdeConfig2::THESIS).expect("ok");
    }

    #[test]
    fn low_damping_ratio_is_rejected_naming_the_field() {
        let z = Impedance1 {
            damping_n_s_m: 50.0,
            ..Impedance1::THESIS
        }; // ζ ≈ 0.21
        let e = validate_impedance1(&z, &B).expect_err("ζ < 0.6");
        assert_eq!(e.field(), Some("impedance.damping_n_s_m"));
        assert!(e.to_string().contains("ζ_min = 0.6"), "{e}");
        let mut z2 = Impedance2::notes_reduced();
        z2.damping_n_s_m[1][1] = 10.0; // ζ_y = 10/(2√(390·3)) = 0.146
        let e = validate_impedance2(&z2, &B).expect_err("ζ_y < 0.6");
        assert_eq!(e.field(), Some("impedance.damping_n_s_m[1][1]"));
    }

    #[test]
    fn non_passive_prescriptions_are_rejected_naming_the_field() {
        let neg = Impedance1 {
            stiffness_n_m: -10.0,
            ..Impedance1::THESIS
        };
        assert_eq!(
            validate_impedance1(&neg, &B).expect_err("active").field(),
            Some("impedance.stiffness_n_m")
        );
        let mut z = Impedance2::notes_reduced();
        z.mass_kg[0][1] = 1.0; // asymmetric M (4.50)
        let e = validate_impedance2(&z, &B).expect_err("4.50");
        assert_eq!(e.field(), Some("impedance.mass_kg[0][1]"));
        assert!(e.to_string().contains("4.50"));
        let mut z = Impedance2::notes_reduced();
        z.damping_n_s_m[0][1] = 150.0;
        z.damping_n_s_m[1][0] = 150.0; // (b_xy+b_yx)² = 90000 > 4·226·49 = 44296
        let e = validate_impedance2(&z, &B).expect_err("4.54");
        assert_eq!(e.field(), Some("impedance.damping_n_s_m[0][1]"));
        // Skew damping is passive (it does no work): (4.54) corrected accepts it.
        let mut z = Impedance2::notes_reduced();
        z.damping_n_s_m[0][1] = 150.0;
        z.damping_n_s_m[1][0] = -150.0;
        passivity_theorem1(&z).expect("skew part is lossless");
        let mut z = Impedance2::notes_reduced();
        z.stiffness_n_m[0][1] = 2000.0;
        z.stiffness_n_m[1][0] = 2000.0; // 3400·390 < 4e6 (4.57)
        assert_eq!(
            validate_impedance2(&z, &B).expect_err("4.57").field(),
            Some("impedance.stiffness_n_m[0][1]")
        );
        let mut z = Impedance2::notes_reduced();
        z.damping_n_s_m[1][1] = -1.0;
        assert_eq!(
            passivity_theorem1(&z).expect_err("b_yy").field(),
            Some("impedance.damping_n_s_m[1][1]")
        );
    }

    #[test]
    fn out_of_bounds_and_non_finite_are_rejected() {
        let z = Impedance1 {
            mass_kg: 60.0,
            damping_n_s_m: 5000.0,
            ..Impedance1::THESIS
        };
        let e = validate_impedance1(&z, &B).expect_err("bounds");
        assert_eq!(e.field(), Some("impedance.mass_kg"));
        assert!(e.to_string().contains("<= 50"));
        let z = Impedance1 {
            stiffness_n_m: f64::NAN,
            ..Impedance1::THESIS
        };
        assert_eq!(
            validate_impedance1(&z, &B).expect_err("nan").field(),
            Some("impedance.stiffness_n_m")
        );
        let mut z2 = Impedance2::notes_reduced();
        z2.stiffness_n_m[0][0] = f64::INFINITY;
        assert_eq!(
            validate_impedance2(&z2, &B).expect_err("inf").field(),
            Some("impedance.stiffness_n_m[0][0]")
        );
        let cfg = TdeConfig1 {
            nominal_inertia_kg_m2: 0.0,
            ..TdeConfig1::THESIS
        };
        assert_eq!(
            validate_tde_config1(&cfg).expect_err("M̄").field(),
            Some("tde.nominal_inertia_kg_m2")
        );
    }
}
