//! n-port impedance networks (n = 2, 3) with rational entries, their builders (PEB bilateral
//! (5.15), PEB trilateral (5.19), chapter 3's 1-DOF DFR teleoperator (3.6), entry-by-entry), and
//! the series-shunt augmentation of section 5.3.2 *by construction*.
//!
//! Sign convention (5.3): `V = Z(s)·I`, efforts (forces/torques) `V`, flows (velocities) `I`
//! counted *into* the network, so that `V_i·I_i` is the power delivered to the network at port
//! `i`; a termination `Z_t` at port `i` imposes `V_i = −Z_t·I_i`.

use super::termination::Termination;
use crate::error::{LarError, Result, finite, non_negative, positive};
use crate::poly::{Poly, Rational};
use crate::teleop::OneDofTeleoperator;
use nalgebra::{DMatrix, Matrix2};
use num_complex::Complex64;
use serde::{Deserialize, Serialize};

/// An n-port impedance matrix `Z(s)` (5.3)/(5.4) whose entries are rational functions of `s`.
/// Only constructed through validating builders (hence `Serialize` but no `Deserialize`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Network {
    z: Vec<Vec<Rational>>,
}

/// A robot modelled as mass-damper `Z = m·s + b` (joint or Cartesian space, consistently).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MassDamper {
    pub m: f64,
    pub b: f64,
}

/// Gains of the bilateral PEB teleoperator (5.15): `C_m = K_vm + K_pm/s`, `C_s = K_vs + K_ps/s`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BilateralPebGains {
    pub kvm: f64,
    pub kpm: f64,
    pub kvs: f64,
    pub kps: f64,
}

/// Gains of the dual-user trilateral PEB teleoperator (5.19).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrilateralPebGains {
    pub kvm1: f64,
    pub kpm1: f64,
    pub kvm2: f64,
    pub kpm2: f64,
    pub kvs: f64,
    pub kps: f64,
}

/// `K_v + K_p/s = (K_v·s + K_p)/s`.
fn pd(kv: f64, kp: f64) -> Rational {
    Rational::new(Poly::new(vec![kp, kv]), Poly::s())
}

/// `m·s + b`.
fn mass_damper(m: f64, b: f64) -> Rational {
    Rational::from_poly(Poly::new(vec![b, m]))
}

impl Network {
    /// From an n×n matrix of rational entries (n = 2 or 3), each with a non-zero denominator
    /// and finite coefficients. `z[i][j]` is `Z_{i+1,j+1}`.
    pub fn new(z: Vec<Vec<Rational>>) -> Result<Self> {
        let n = z.len();
        if !(2..=3).contains(&n) {
            return Err(LarError::invalid(
                "z",
                format!("must have 2 or 3 rows (ports), got {n}"),
            ));
        }
        for (i, row) in z.iter().enumerate() {
            if row.len() != n {
                return Err(LarError::invalid(
                    format!("z[{i}]"),
                    format!("must have {n} entries (square matrix), got {}", row.len()),
                ));
            }
            for (j, e) in row.iter().enumerate() {
                if !e.is_finite() {
                    return Err(LarError::invalid(
                        format!("z[{i}][{j}]"),
                        "coefficients must be finite",
                    ));
                }
                if e.den.is_zero() {
                    return Err(LarError::invalid(
                        format!("z[{i}][{j}].den"),
                        "denominator must not be the zero polynomial",
                    ));
                }
            }
        }
        Ok(Self { z })
    }

    /// A general network given entry by entry as **descending** numerator/denominator
    /// coefficients (`entries[i][j] = (num, den)`).
    pub fn from_coefficients(entries: &[Vec<(Vec<f64>, Vec<f64>)>]) -> Result<Self> {
        let z = entries
            .iter()
            .map(|row| {
                row.iter()
                    .map(|(n, d)| Rational::from_descending(n, d))
                    .collect()
            })
            .collect();
        Self::new(z)
    }

    /// The bilateral PEB teleoperator (5.15): `[[Z_m + C_m, C_m], [C_s, Z_s + C_s]]` with
    /// `Z_m = M_m·s + B_m`, `Z_s = M_s·s + B_s`. (The usual PEB signs are `−C_m`, `−C_s`
    /// off-diagonal; only the product `Z12·Z21` enters Lemma 5.4, so both give the same verdict,
    /// and we keep the thesis's printed form.)
    pub fn bilateral_peb(
        master: MassDamper,
        slave: MassDamper,
        gains: BilateralPebGains,
    ) -> Result<Self> {
        positive("master.m", master.m)?;
        non_negative("master.b", master.b)?;
        positive("slave.m", slave.m)?;
        non_negative("slave.b", slave.b)?;
        for (f, v) in [
            ("gains.kvm", gains.kvm),
            ("gains.kpm", gains.kpm),
            ("gains.kvs", gains.kvs),
            ("gains.kps", gains.kps),
        ] {
            non_negative(f, v)?;
        }
        let cm = pd(gains.kvm, gains.kpm);
        let cs = pd(gains.kvs, gains.kps);
        let z11 = &mass_damper(master.m, master.b) + &cm;
        let z22 = &mass_damper(slave.m, slave.b) + &cs;
        Self::new(vec![vec![z11, cm], vec![cs, z22]])
    }

    /// The dual-user trilateral PEB teleoperator with complementary-linear-combination
    /// authority `α` (5.19), robots `Z_i = M_i·s + B_i` (the thesis takes `B_i = 0`):
    /// row 1 `[C_m1 + Z_m1, −(1−α)C_m1, −αC_m1]`, row 2 `[−αC_m2, C_m2 + Z_m2, −(1−α)C_m2]`,
    /// row 3 `[−αC_s, −(1−α)C_s, C_s + Z_s]`.
    pub fn trilateral_peb(
        masses: [f64; 3],
        dampings: [f64; 3],
        alpha: f64,
        gains: TrilateralPebGains,
    ) -> Result<Self> {
        for (i, m) in masses.iter().enumerate() {
            positive(&format!("masses[{i}]"), *m)?;
        }
        for (i, b) in dampings.iter().enumerate() {
            non_negative(&format!("dampings[{i}]"), *b)?;
        }
        finite("alpha", alpha)?;
        if !(0.0..=1.0).contains(&alpha) {
            return Err(LarError::invalid(
                "alpha",
                format!("authority must be in [0, 1], got {alpha}"),
            ));
        }
        for (f, v) in [
            ("gains.kvm1", gains.kvm1),
            ("gains.kpm1", gains.kpm1),
            ("gains.kvm2", gains.kvm2),
            ("gains.kpm2", gains.kpm2),
            ("gains.kvs", gains.kvs),
            ("gains.kps", gains.kps),
        ] {
            non_negative(f, v)?;
        }
        let c = [
            pd(gains.kvm1, gains.kpm1),
            pd(gains.kvm2, gains.kpm2),
            pd(gains.kvs, gains.kps),
        ];
        // Weights of the other two robots' positions in each robot's desired position.
        let w = [
            [1.0, -(1.0 - alpha), -alpha],
            [-alpha, 1.0, -(1.0 - alpha)],
            [-alpha, -(1.0 - alpha), 1.0],
        ];
        let z = (0..3)
            .map(|i| {
                (0..3)
                    .map(|j| {
                        let cij = Rational::new(c[i].num.scale(w[i][j]), c[i].den.clone());
                        if i == j {
                            &cij + &mass_damper(masses[i], dampings[i])
                        } else {
                            cij
                        }
                    })
                    .collect()
            })
            .collect();
        Self::new(z)
    }

    /// From a two-port hybrid matrix in the standard convention `[V1; I2] = H·[I1; V2]`:
    /// `Z11 = h11 − h12·h21/h22`, `Z12 = h12/h22`, `Z21 = −h21/h22`, `Z22 = 1/h22`.
    /// The impedance form exists only if `h22 ≢ 0`.
    pub fn from_hybrid(h: &[[Rational; 2]; 2]) -> Result<Self> {
        let [[h11, h12], [h21, h22]] = h;
        if h22.num.is_zero() {
            return Err(LarError::infeasible(
                "h22",
                "h22 ≡ 0: the network has no impedance matrix",
            ));
        }
        let z11 = (h11 - &(&(h12 * h21) / h22)).cancel_s();
        let z12 = (h12 / h22).cancel_s();
        let z21 = (&(-h21) / h22).cancel_s();
        let z22 = h22.recip().cancel_s();
        Self::new(vec![vec![z11, z12], vec![z21, z22]])
    }

    /// The 1-DOF DFR teleoperator of chapter 3 from its hybrid matrix (3.6):
    /// `h11 = Z_m/L_m²`, `h12 = −K_f`, `h21 = −C_s/(C_s+Z_s)`, `h22 = −L_s²/(C_s+Z_s)`.
    /// (3.6) writes `−Ẏ_s` on its left-hand side; for the power `F_p·Ẏ_s` to flow *into* port 2
    /// (the convention of (5.3)) we take the slave velocity `Ẏ_s` as the port-2 flow, i.e. we
    /// negate the second row of (3.6) before converting. Then `Z22 = (C_s+Z_s)/L_s²`.
    pub fn dfr_1dof(tele: &OneDofTeleoperator) -> Result<Self> {
        tele.validate()?;
        let [[h11, h12], [h21, h22]] = tele.hybrid();
        Self::from_hybrid(&[[h11, h12], [-&h21, -&h22]])
    }

    /// Number of ports.
    pub fn ports(&self) -> usize {
        self.z.len()
    }

    /// `Z_{i+1, j+1}`.
    pub fn entry(&self, i: usize, j: usize) -> &Rational {
        &self.z[i][j]
    }

    /// All entries, row-major.
    pub fn entries(&self) -> &[Vec<Rational>] {
        &self.z
    }

    /// `Z(s)` at a complex point.
    pub fn eval(&self, s: Complex64) -> DMatrix<Complex64> {
        let n = self.ports();
        DMatrix::from_fn(n, n, |i, j| self.z[i][j].eval(s))
    }

    /// `Z(jω)`.
    pub fn eval_jw(&self, omega_rad_s: f64) -> DMatrix<Complex64> {
        self.eval(Complex64::new(0.0, omega_rad_s))
    }

    /// Absorb a real series element `Z_2` at `port` (0-based): `Z_ii += Z_2`.
    pub fn with_series(&self, port: usize, z2: f64) -> Self {
        let mut z = self.z.clone();
        if z2 != 0.0 {
            z[port][port] = &z[port][port] + &Rational::constant(z2);
        }
        Self { z }
    }

    /// Absorb a real shunt conductance `g = 1/Z_1` at `port` (0-based): `Y_kk += g`, computed
    /// without inverting `Z` by the Sherman–Morrison identity
    /// `(Y + g·e_k·e_kᵀ)⁻¹ = Z − g·Z e_k e_kᵀ Z / (1 + g·Z_kk)`, which also covers a singular `Z`.
    pub fn with_shunt(&self, port: usize, g: f64) -> Self {
        if g == 0.0 {
            return self.clone();
        }
        let k = port;
        let n = self.ports();
        let zkk = &self.z[k][k];
        // q = 1/(1 + g·Z_kk) = den_kk / (den_kk + g·num_kk)
        let q_den = &zkk.den + &zkk.num.scale(g);
        let times_q = |r: &Rational| -> Rational {
            if r.den == zkk.den {
                Rational::new(r.num.clone(), q_den.clone())
            } else {
                Rational::new(&r.num * &zkk.den, &r.den * &q_den)
            }
        };
        let row_k: Vec<Rational> = (0..n).map(|j| times_q(&self.z[k][j])).collect();
        let z = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| {
                        if i == k {
                            row_k[j].clone()
                        } else if j == k {
                            times_q(&self.z[i][k])
                        } else {
                            let corr = &self.z[i][k] * &row_k[j];
                            let corr = Rational::new(corr.num.scale(g), corr.den);
                            &self.z[i][j] - &corr
                        }
                    })
                    .collect()
            })
            .collect();
        Self { z }
    }

    /// The augmented network of section 5.3.2: for each port, the termination's series element
    /// `Z_2` is added to `Z_ii`, then its shunt `1/Z_1` to the port's admittance (Fig. 5.2, 5.4).
    /// Terminating the result with arbitrary *passive* `Z_p`'s is the same coupled system as
    /// terminating `self` with the given classes.
    pub fn augmented(&self, terminations: &[Termination]) -> Result<Self> {
        if terminations.len() != self.ports() {
            return Err(LarError::invalid(
                "terminations",
                format!(
                    "need one per port ({}), got {}",
                    self.ports(),
                    terminations.len()
                ),
            ));
        }
        let mut net = self.clone();
        for (port, t) in terminations.iter().enumerate() {
            let d = t.series_shunt();
            net = net
                .with_series(port, d.series)
                .with_shunt(port, d.shunt_conductance);
        }
        Ok(net)
    }
}

/// Chain (ABCD) matrix of a two-port impedance matrix: `[V1; I1] = T·[V2; −I2]`;
/// `None` if `Z21 = 0` (no chain form).
pub fn chain_from_impedance(z: &Matrix2<Complex64>) -> Option<Matrix2<Complex64>> {
    let z21 = z[(1, 0)];
    if z21.norm() == 0.0 {
        return None;
    }
    let det = z[(0, 0)] * z[(1, 1)] - z[(0, 1)] * z21;
    Some(Matrix2::new(z[(0, 0)], det, Complex64::new(1.0, 0.0), z[(1, 1)]) / z21)
}

/// Impedance matrix of a chain matrix; `None` if `C = 0`.
pub fn impedance_from_chain(t: &Matrix2<Complex64>) -> Option<Matrix2<Complex64>> {
    let c = t[(1, 0)];
    if c.norm() == 0.0 {
        return None;
    }
    let det = t[(0, 0)] * t[(1, 1)] - t[(0, 1)] * c;
    Some(Matrix2::new(t[(0, 0)], det, Complex64::new(1.0, 0.0), t[(1, 1)]) / c)
}

/// The augmentation of a two-port evaluated at one frequency by the route the thesis describes
/// (5.3.2.1, Fig. 5.4): cascade the chain matrices of the port-1 decomposition (shunt then
/// series, seen from `Z_p1`), the network, and the port-2 decomposition (series then shunt).
/// An independent check of [`Network::augmented`].
pub fn augment_by_chain(
    z: &Matrix2<Complex64>,
    terminations: [Termination; 2],
) -> Option<Matrix2<Complex64>> {
    let one = Complex64::new(1.0, 0.0);
    let zero = Complex64::new(0.0, 0.0);
    let series = |z2: f64| Matrix2::new(one, Complex64::new(z2, 0.0), zero, one);
    let shunt = |g: f64| Matrix2::new(one, zero, Complex64::new(g, 0.0), one);
    let d1 = terminations[0].series_shunt();
    let d2 = terminations[1].series_shunt();
    let t = shunt(d1.shunt_conductance)
        * series(d1.series)
        * chain_from_impedance(z)?
        * series(d2.series)
        * shunt(d2.shunt_conductance);
    impedance_from_chain(&t)
}
