//! The whole stability check of one case, as `lar stability` reports it: Llewellyn / Lemma 5.5
//! with merely passive terminations, the series-shunt criterion with the given termination
//! classes, the closed form where one applies, and the symmetrisation condition (5.6).

use super::closed_form::{ClosedFormVerdict, bilateral_peb_5_16, trilateral_peb_5_20};
use super::criteria::{
    Branch, Criterion, FrequencyGrid, Symmetrization, Verdict, evaluate, symmetrization,
};
use super::network::{BilateralPebGains, MassDamper, Network, TrilateralPebGains};
use super::termination::Termination;
use crate::error::Result;
use serde::Serialize;

/// What network a case describes.
#[derive(Clone, Debug, PartialEq)]
pub enum NetworkSpec {
    /// (5.15).
    BilateralPeb {
        master: MassDamper,
        slave: MassDamper,
        gains: BilateralPebGains,
    },
    /// (5.19).
    TrilateralPeb {
        masses: [f64; 3],
        dampings: [f64; 3],
        alpha: f64,
        gains: TrilateralPebGains,
    },
    /// Chapter 3's DFR teleoperator (3.6).
    Dfr1Dof(crate::teleop::OneDofTeleoperator),
    /// Any 2- or 3-port impedance matrix.
    Matrix(Network),
}

impl NetworkSpec {
    pub fn build(&self) -> Result<Network> {
        match self {
            Self::BilateralPeb {
                master,
                slave,
                gains,
            } => Network::bilateral_peb(*master, *slave, *gains),
            Self::TrilateralPeb {
                masses,
                dampings,
                alpha,
                gains,
            } => Network::trilateral_peb(*masses, *dampings, *alpha, *gains),
            Self::Dfr1Dof(p) => Network::dfr_1dof(p),
            Self::Matrix(n) => Ok(n.clone()),
        }
    }

    /// The closed form that applies to this network with these terminations, if any:
    /// (5.16) for the bilateral PEB with passive/INP/ISP terminations; (5.20) for the
    /// trilateral PEB with `α = ½`, undamped robots, passive users and a passive/INP
    /// environment.
    pub fn closed_form(&self, terminations: &[Termination]) -> Option<ClosedFormVerdict> {
        let input_sop = |t: &Termination| match *t {
            Termination::Passive => Some(0.0),
            Termination::Inp(e) => Some(e),
            Termination::Isp(d) => Some(-d),
            _ => None,
        };
        match self {
            Self::BilateralPeb {
                master,
                slave,
                gains,
            } => {
                let a = input_sop(terminations.first()?)?;
                let b = input_sop(terminations.get(1)?)?;
                Some(bilateral_peb_5_16(*master, *slave, *gains, a, b))
            }
            Self::TrilateralPeb {
                dampings,
                alpha,
                gains,
                ..
            } => {
                let passive_users = terminations.len() == 3
                    && terminations[..2].iter().all(|t| *t == Termination::Passive);
                let c = match terminations.get(2)? {
                    Termination::Passive => 0.0,
                    Termination::Inp(c) => *c,
                    _ => return None,
                };
                (passive_users && *alpha == 0.5 && dampings.iter().all(|b| *b == 0.0))
                    .then(|| trilateral_peb_5_20(*gains, c))
            }
            _ => None,
        }
    }
}

/// Everything `lar stability` reports.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Analysis {
    /// Every termination taken as merely passive (Lemma 5.4 / 5.5 on the bare network).
    pub llewellyn: Verdict,
    /// The given termination classes absorbed into the network (section 5.3).
    pub series_shunt: Verdict,
    /// Three-port only: Lemma 5.5 with the branch-consistent roots (see [`Branch`]) on the
    /// augmented network. `llewellyn` and `series_shunt` follow the thesis (principal roots).
    pub series_shunt_consistent_branch: Option<Verdict>,
    pub closed_form: Option<ClosedFormVerdict>,
    /// (5.6) on the augmented network (three-port only).
    pub symmetrization: Option<Symmetrization>,
    /// Disagreements a user must know about.
    pub warnings: Vec<String>,
}

fn require_symmetrization(mut v: Verdict, s: Option<Symmetrization>) -> Verdict {
    if let Some(s) = s.filter(|s| !s.holds) {
        v.stable = false;
        v.failed_condition = Some(format!(
            "symmetrization condition (5.6) fails (relative residual {:.3e}): Lemma 5.5 does not apply",
            s.residual
        ));
    }
    v
}

/// Run the case.
pub fn analyze(
    spec: &NetworkSpec,
    terminations: &[Termination],
    grid: &FrequencyGrid,
) -> Result<Analysis> {
    let net = spec.build()?;
    let augmented = net.augmented(terminations)?;
    let passive = vec![Termination::Passive; net.ports()];
    let bare = net.augmented(&passive)?;
    let mut warnings = Vec::new();
    let (llewellyn, series_shunt, consistent, sym) = if net.ports() == 2 {
        (
            evaluate(&bare, Criterion::TwoPort, grid)?,
            evaluate(&augmented, Criterion::TwoPort, grid)?,
            None,
            None,
        )
    } else {
        let sym = symmetrization(&augmented, grid);
        let sym_bare = symmetrization(&bare, grid);
        let principal = Criterion::ThreePort(Branch::Principal);
        let l = require_symmetrization(evaluate(&bare, principal, grid)?, sym_bare);
        let s = require_symmetrization(evaluate(&augmented, principal, grid)?, sym);
        let c = require_symmetrization(
            evaluate(&augmented, Criterion::ThreePort(Branch::Consistent), grid)?,
            sym,
        );
        if s.stable && !c.stable {
            warnings.push(format!(
                "Lemma 5.5 with principal square roots in (5.11) (the thesis's reading) passes, \
                 but with the branch-consistent roots of the symmetrised matrix it fails ({}): \
                 the network is not absolutely stable for every termination of the given classes; \
                 check specific terminations with closed-loop poles",
                c.failed_condition.clone().unwrap_or_default()
            ));
        }
        (l, s, Some(c), sym)
    };
    let closed_form = spec.closed_form(terminations);
    if let Some(cf) = closed_form
        .as_ref()
        .filter(|cf| cf.exact && cf.stable != series_shunt.stable)
    {
        warnings.push(format!(
            "closed form ({}) says {} but the sweep says {}: widen omega_rad_s (the binding \
             frequency may lie outside the grid)",
            cf.equation,
            if cf.stable { "stable" } else { "unstable" },
            if series_shunt.stable {
                "stable"
            } else {
                "unstable"
            }
        ));
    }
    Ok(Analysis {
        llewellyn,
        series_shunt,
        series_shunt_consistent_branch: consistent,
        closed_form,
        symmetrization: sym,
        warnings,
    })
}
