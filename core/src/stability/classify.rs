//! Classifying a termination from data: from its transfer function's Nyquist locus
//! (Lemmas 5.1–5.3, Definition 3), or from recorded force and velocity through the energy
//! inequalities of Definition 1 ((5.1)–(5.2)), so an identified or recorded therapist arm can be
//! fed straight into the series-shunt check.

use super::criteria::{FrequencyGrid, sweep_minima};
use super::poles::reduced_poles;
use super::termination::Termination;
use crate::error::{LarError, Result, non_negative, positive};
use crate::poly::Rational;
use serde::Serialize;

/// Passivity indices of a transfer function `G(jω)` over a frequency grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct NyquistIndices {
    /// `min_ω Re G(jω)`: the ISP EOP δ if positive, minus the INP SOP η if negative.
    pub input_index: f64,
    pub input_worst_omega_rad_s: f64,
    /// `min_ω Re G/|G|² = min_ω Re(1/G)`: the OSP EOP ε if positive, minus the ONP SOP μ if
    /// negative.
    pub output_index: f64,
    pub output_worst_omega_rad_s: f64,
    /// `1/(2 max_ω |G|)`: the DNP SOP ρ of Definition 3.
    pub dnp_sop: f64,
    pub peak_omega_rad_s: f64,
    /// Whether every (uncancelled) pole has a negative real part, as Lemmas 5.1–5.3 require;
    /// simple poles on the axis (e.g. the `k/s` of a spring) are reported as `false`.
    pub poles_in_open_lhp: bool,
}

impl NyquistIndices {
    /// The input-side class: ISP(δ), INP(η) or passive.
    pub fn input_class(&self) -> Termination {
        signed_class(self.input_index, Termination::Isp, Termination::Inp)
    }

    /// The output-side class: OSP(ε), ONP(μ) or passive.
    pub fn output_class(&self) -> Termination {
        signed_class(self.output_index, Termination::Osp, Termination::Onp)
    }

    /// DNP(ρ), if `|G|` is bounded on the grid.
    pub fn disc_class(&self) -> Option<Termination> {
        (self.dnp_sop.is_finite() && self.dnp_sop > 0.0).then_some(Termination::Dnp(self.dnp_sop))
    }
}

fn signed_class(
    x: f64,
    excess: fn(f64) -> Termination,
    shortage: fn(f64) -> Termination,
) -> Termination {
    if x > 0.0 {
        excess(x)
    } else if x < 0.0 {
        shortage(-x)
    } else {
        Termination::Passive
    }
}

/// Passivity indices of `g` from its Nyquist locus on `grid` (refined near each extremum).
/// The extremes are over the grid: a locus that is unbounded beyond it (e.g. `Re(1/G) → −∞`)
/// reports its value at the grid's edge.
pub fn nyquist_indices(g: &Rational, grid: &FrequencyGrid) -> Result<NyquistIndices> {
    if g.num.is_zero() || g.den.is_zero() || !g.is_finite() {
        return Err(LarError::invalid(
            "transfer_function",
            "numerator and denominator must be non-zero with finite coefficients",
        ));
    }
    let [(input_index, wi), (out, wo), (neg_mag, wp)] = sweep_minima(grid, |w| {
        let z = g.eval_jw(w);
        [z.re, (1.0 / z).re, -z.norm()]
    });
    if !(input_index.is_finite() && out.is_finite() && neg_mag.is_finite()) {
        return Err(LarError::infeasible(
            "transfer_function",
            "the locus is not finite on the grid (a pole or zero on the jω axis)",
        ));
    }
    let poles_in_open_lhp = reduced_poles(g).iter().all(|p| p.re < 0.0);
    Ok(NyquistIndices {
        input_index,
        input_worst_omega_rad_s: wi,
        output_index: out,
        output_worst_omega_rad_s: wo,
        dnp_sop: 1.0 / (2.0 * -neg_mag),
        peak_omega_rad_s: wp,
        poles_in_open_lhp,
    })
}

/// Passivity indices of a termination from recorded effort and flow (Definition 1).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct EnergyIndices {
    /// `min_t (E(t) + E₀) / ∫₀ᵗ v²`: δ of (5.2) with `ε = 0` (ISP if > 0, INP SOP if < 0).
    pub input_index: f64,
    /// `min_t (E(t) + E₀) / ∫₀ᵗ f²`: ε of (5.2) with `δ = 0` (OSP if > 0, ONP SOP if < 0).
    pub output_index: f64,
    /// `max_t √(∫f² / ∫v²)`, a lower bound on the termination's gain, and the DNP SOP
    /// `ρ = 1/(2·gain)` it implies.
    pub gain_lower_bound: f64,
    pub dnp_sop: f64,
    /// `min_t E(t) + E₀`: negative means (5.1) is violated, i.e. the record shows activity.
    pub min_energy_j: f64,
    /// `E(T)`, the energy absorbed over the record.
    pub final_energy_j: f64,
}

impl EnergyIndices {
    pub fn input_class(&self) -> Termination {
        signed_class(self.input_index, Termination::Isp, Termination::Inp)
    }

    pub fn output_class(&self) -> Termination {
        signed_class(self.output_index, Termination::Osp, Termination::Onp)
    }
}

/// Energy-based classification of a termination from samples of the force it *receives*
/// `force_n[k]` (so that `f·v` is the power it absorbs; for the therapist of (3.7) pass
/// `−f_th`) and its velocity `velocity_m_s[k]`, sampled every `dt_s`.
/// `initial_energy_j` is the stored energy E₀ ≥ 0 at the first sample (the `−β` of (5.1));
/// ratios are taken only for `t ≥ settle_s`, where the denominators are no longer negligible.
/// Trapezoidal integration.
///
/// Being computed from one record, these are *optimistic* estimates: the inequalities of
/// Definition 1 must hold for every input, and a record only shows those it contains.
pub fn energy_indices(
    force_n: &[f64],
    velocity_m_s: &[f64],
    dt_s: f64,
    initial_energy_j: f64,
    settle_s: f64,
) -> Result<EnergyIndices> {
    positive("dt_s", dt_s)?;
    non_negative("initial_energy_j", initial_energy_j)?;
    non_negative("settle_s", settle_s)?;
    if force_n.len() != velocity_m_s.len() {
        return Err(LarError::invalid(
            "velocity_m_s",
            format!(
                "must have as many samples as force_n ({}), got {}",
                force_n.len(),
                velocity_m_s.len()
            ),
        ));
    }
    if force_n.len() < 2 {
        return Err(LarError::invalid("force_n", "need at least 2 samples"));
    }
    if let Some(i) = force_n.iter().position(|x| !x.is_finite()) {
        return Err(LarError::invalid(format!("force_n[{i}]"), "must be finite"));
    }
    if let Some(i) = velocity_m_s.iter().position(|x| !x.is_finite()) {
        return Err(LarError::invalid(
            format!("velocity_m_s[{i}]"),
            "must be finite",
        ));
    }
    let (mut e, mut uu, mut yy) = (0.0, 0.0, 0.0);
    let mut min_energy = initial_energy_j;
    let (mut d_min, mut e_min, mut g_max) = (f64::INFINITY, f64::INFINITY, 0.0_f64);
    for k in 1..force_n.len() {
        let (f0, f1) = (force_n[k - 1], force_n[k]);
        let (v0, v1) = (velocity_m_s[k - 1], velocity_m_s[k]);
        e += 0.5 * dt_s * (f0 * v0 + f1 * v1);
        uu += 0.5 * dt_s * (v0 * v0 + v1 * v1);
        yy += 0.5 * dt_s * (f0 * f0 + f1 * f1);
        min_energy = min_energy.min(e + initial_energy_j);
        if k as f64 * dt_s >= settle_s {
            if uu > 0.0 {
                d_min = d_min.min((e + initial_energy_j) / uu);
                g_max = g_max.max((yy / uu).sqrt());
            }
            if yy > 0.0 {
                e_min = e_min.min((e + initial_energy_j) / yy);
            }
        }
    }
    if !d_min.is_finite() || !e_min.is_finite() {
        return Err(LarError::infeasible(
            "force_n",
            "force or velocity is identically zero after settle_s: nothing to classify",
        ));
    }
    Ok(EnergyIndices {
        input_index: d_min,
        output_index: e_min,
        gain_lower_bound: g_max,
        dnp_sop: if g_max > 0.0 {
            0.5 / g_max
        } else {
            f64::INFINITY
        },
        min_energy_j: min_energy,
        final_energy_j: e,
    })
}

/// Which side of Definition 1 a classification reads: the input index (ISP/INP, a series
/// element), the output index (OSP/ONP, a shunt element) or the disc (DNP).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Side {
    Input,
    Output,
    Disc,
}

impl Side {
    /// From `"input"`, `"output"`, `"disc"`; `field` names it in errors.
    pub fn parse(s: &str, field: &str) -> Result<Self> {
        match s {
            "input" => Ok(Self::Input),
            "output" => Ok(Self::Output),
            "disc" => Ok(Self::Disc),
            other => Err(LarError::invalid(
                field,
                format!("must be input, output or disc, got `{other}`"),
            )),
        }
    }
}

/// The termination class of a transfer function, read from its Nyquist locus on `grid`.
/// Refuses (naming `field`) a locus whose poles are not all in the open left half-plane for
/// the output and disc readings, where Lemmas 5.1–5.3 require it; the input reading tolerates
/// simple poles on the axis (a spring's `k/s`), whose real part is zero there.
pub fn classify_transfer_function(
    g: &Rational,
    grid: &FrequencyGrid,
    side: Side,
    field: &str,
) -> Result<Termination> {
    let idx = nyquist_indices(g, grid).map_err(|e| match e {
        LarError::Invalid { reason, .. } => LarError::invalid(field, reason),
        LarError::Infeasible { reason, .. } => LarError::infeasible(field, reason),
        other => other,
    })?;
    let rhp = reduced_poles(g).iter().any(|p| p.re > 0.0);
    if rhp || (side != Side::Input && !idx.poles_in_open_lhp) {
        return Err(LarError::infeasible(
            field,
            "the transfer function has poles outside the open left half-plane; Lemmas 5.1-5.3 do not apply",
        ));
    }
    match side {
        Side::Input => Ok(idx.input_class()),
        Side::Output => Ok(idx.output_class()),
        Side::Disc => idx.disc_class().ok_or_else(|| {
            LarError::infeasible(field, "|G(jω)| is unbounded on the grid: not DNP")
        }),
    }
}
