//! Closed-form stability conditions on PEB controller gains: (5.16) for the bilateral
//! teleoperator (5.15) with INP/ISP terminations, (5.20) for the trilateral teleoperator (5.19)
//! with passive users and an INP environment.

use super::network::{BilateralPebGains, MassDamper, TrilateralPebGains};
use serde::Serialize;

/// One closed-form inequality `lhs ≥ rhs`, reported as `value = lhs − rhs`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Inequality {
    pub name: String,
    pub value: f64,
    pub holds: bool,
}

/// A set of closed-form inequalities from one equation of the thesis.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClosedFormVerdict {
    /// `"5.16"` or `"5.20"`.
    pub equation: String,
    /// Whether every inequality holds.
    pub stable: bool,
    /// `true` for a necessary-and-sufficient condition, `false` for a sufficient one.
    pub exact: bool,
    pub inequalities: Vec<Inequality>,
}

fn ineq(name: &str, value: f64) -> Inequality {
    Inequality {
        name: name.to_owned(),
        value,
        holds: value >= 0.0,
    }
}

/// (5.16): the series-shunt condition (5.14) on (5.15) in closed form. `a`, `b` are the SOPs
/// of the master- and slave-side terminations (INP); an ISP termination with EOP δ enters as
/// `−δ`, a passive one as 0.
///
/// Derivation (first principles, agreeing with the printed form): `Re Z11 − a = K_vm + B_m − a`,
/// `Re Z22 − b = K_vs + B_s − b`, and the third condition of (5.5) is decreasing in `1/ω²`, so
/// its infimum is the `ω → 0` limit
/// `(K_vm + B_m − a)(K_vs + B_s − b) ≥ (K_vm K_ps + K_vs K_pm)² / (4 K_pm K_ps)`,
/// which rearranges to the printed third line. With `K_pm·K_ps = 0` the right-hand side is
/// `0` if `K_pm K_vs − K_vm K_ps = 0` and `+∞` otherwise.
pub fn bilateral_peb_5_16(
    master: MassDamper,
    slave: MassDamper,
    g: BilateralPebGains,
    a: f64,
    b: f64,
) -> ClosedFormVerdict {
    let num = g.kpm * g.kvs - g.kvm * g.kps;
    let den = 4.0 * g.kpm * g.kps;
    let rhs = if den > 0.0 {
        num * num / den
    } else if num == 0.0 {
        0.0
    } else {
        f64::INFINITY
    };
    let lhs = (g.kvm + master.b - a) * (slave.b - b) + g.kvs * (master.b - a);
    let inequalities = vec![
        ineq("K_vm + B_m >= a", g.kvm + master.b - a),
        ineq("K_vs + B_s >= b", g.kvs + slave.b - b),
        ineq(
            "(K_vm + B_m - a)(B_s - b) + K_vs(B_m - a) >= (K_pm K_vs - K_vm K_ps)^2 / (4 K_pm K_ps)",
            lhs - rhs,
        ),
    ];
    ClosedFormVerdict {
        equation: "5.16".to_owned(),
        stable: inequalities.iter().all(|i| i.holds),
        exact: true,
        inequalities,
    }
}

/// (5.20): sufficient, frequency-independent conditions for the trilateral PEB teleoperator
/// (5.19) with `α = ½`, massless-damping robots, passive users and an INP environment of SOP
/// `c`: `K_vs ≥ 3c/2`, `K_vm1/K_pm1 = K_vm2/K_pm2`, and
/// `(5K_vs − 6c − 2√(6K_vs² − 15K_vs c + 9c²))/K_vs ≤ K_vs K_pm2/(K_ps K_vm2) ≤ (… + …)/K_vs`.
///
/// With equal ratios these are exactly Lemma 5.5 with the principal branch of (5.11)
/// ([`super::criteria::Branch::Principal`]); see the module tests.
pub fn trilateral_peb_5_20(g: TrilateralPebGains, c: f64) -> ClosedFormVerdict {
    let k = g.kvs;
    let r1 = g.kvm1 / g.kpm1;
    let r2 = g.kvm2 / g.kpm2;
    let ratio_gap = if r1.is_finite() && r2.is_finite() {
        -(r1 - r2).abs() / (r1.abs() + r2.abs()).max(f64::MIN_POSITIVE)
    } else {
        f64::NEG_INFINITY
    };
    let disc = 6.0 * k * k - 15.0 * k * c + 9.0 * c * c;
    let root = 2.0 * disc.max(0.0).sqrt();
    let lo = (5.0 * k - 6.0 * c - root) / k;
    let hi = (5.0 * k - 6.0 * c + root) / k;
    let x = g.kvs * g.kpm2 / (g.kps * g.kvm2);
    let mut inequalities = vec![
        ineq("K_vs >= 3c/2", k - 1.5 * c),
        // Equality within a relative 1e-9.
        ineq("K_vm1/K_pm1 = K_vm2/K_pm2", ratio_gap + 1e-9),
    ];
    let (lo_v, hi_v) = if x.is_finite() && k > 0.0 && disc >= 0.0 {
        (x - lo, hi - x)
    } else {
        (f64::NEG_INFINITY, f64::NEG_INFINITY)
    };
    inequalities.push(ineq("K_vs K_pm2/(K_ps K_vm2) >= lower bound (5.20)", lo_v));
    inequalities.push(ineq("K_vs K_pm2/(K_ps K_vm2) <= upper bound (5.20)", hi_v));
    ClosedFormVerdict {
        equation: "5.20".to_owned(),
        stable: inequalities.iter().all(|i| i.holds),
        exact: false,
        inequalities,
    }
}
