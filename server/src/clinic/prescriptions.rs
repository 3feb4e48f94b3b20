//! Prescriptions as the clinic sees them: the status machine [`PrescriptionStatus`]
//! (proposed → approved → superseded by the next approval), the prescribing rules
//! ([`validate_axes`]: **the home agent's own rule set**, core's `Prescription::validate` with
//! `ImpedanceBounds::THESIS`, on filing and again on approval) and the approval itself, which
//! tells the subscribers ([`ClinicEvent::PrescriptionApproved`]: the agent dispatcher sends it
//! to the patient's home agents).

use crate::db::Db;
use lar_core::Msd;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use lar_core::LarError;
use lar_core::control::Prescription;
use lar_core::safety::ImpedanceBounds;

use super::ClinicError;
use super::events::{ClinicEvent, EventBus};
use crate::db;

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> ClinicError {
    ClinicError::Invalid {
        field: field.into(),
        reason: reason.into(),
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum PrescriptionStatus {
    Proposed,
    Approved,
    Superseded,
}

impl PrescriptionStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Proposed => "proposed",
            Self::Approved => "approved",
            Self::Superseded => "superseded",
        }
    }

    pub fn parse(text: &str) -> Result<Self, ClinicError> {
        match text {
            "proposed" => Ok(Self::Proposed),
            "approved" => Ok(Self::Approved),
            "superseded" => Ok(Self::Superseded),
            other => Err(ClinicError::Corrupt {
                what: "prescription status",
                detail: format!("{other:?}"),
            }),
        }
    }

    /// proposed → approved.
    pub fn approve(self) -> Result<Self, ClinicError> {
        match self {
            Self::Proposed => Ok(Self::Approved),
            other => Err(ClinicError::Conflict(format!(
                "prescription is {}, not proposed",
                other.as_str()
            ))),
        }
    }
}

/// Smallest damping ratio a prescription may have: core's [`ImpedanceBounds::THESIS`], the
/// bound the home agent applies.
pub const ZETA_MIN: f64 = ImpedanceBounds::THESIS.zeta_min;

/// Desired impedance of one Cartesian axis: M ẍ + B ẋ + K x = F — core's [`Msd`] with the
/// task's axis name, as the REST API and the `prescriptions.impedance` column carry it. The
/// server's one form of a prescription axis (REST, storage, dispatch, validation).
#[derive(Debug, Clone, Deserialize, Serialize, ToSchema)]
pub struct AxisImpedance {
    /// Axis name from the task ("y" for screwdriving, "x" and "y" for peg-in-hole).
    pub axis: String,
    /// Mass, kg.
    pub m: f64,
    /// Damping, N·s/m.
    pub b: f64,
    /// Stiffness, N/m.
    pub k: f64,
}

impl AxisImpedance {
    pub fn new(axis: &str, z: Msd) -> Self {
        Self {
            axis: axis.to_owned(),
            m: z.m_kg,
            b: z.b_n_s_m,
            k: z.k_n_m,
        }
    }

    pub fn msd(&self) -> Msd {
        Msd::new(self.m, self.b, self.k)
    }

    /// The axes stored in a prescription's `impedance` column.
    pub fn parse_stored(json: &str) -> Result<Vec<Self>, serde_json::Error> {
        serde_json::from_str(json)
    }
}

/// Check the axes against the task, then with **the agent's own rule set**
/// ([`lar_core::control::Prescription::validate`] with [`ImpedanceBounds::THESIS`]: finite,
/// the (4.59) bounds, passive by Theorem 1, ζ ≥ ζ_min): what the server stores or approves,
/// the home agent accepts. Returns (passive, smallest ζ). A rejection names the REST field
/// (`axes[i].m|b|k`, [`rest_field`]) with the agent's reason and limit, word for word.
pub fn validate_axes(
    task_axes: &[String],
    axes: &[AxisImpedance],
) -> Result<(bool, f64), ClinicError> {
    if axes.len() != task_axes.len() {
        return Err(invalid(
            "axes",
            format!(
                "the task has {} axes ({}), got {}",
                task_axes.len(),
                task_axes.join(", "),
                axes.len()
            ),
        ));
    }
    for (i, (ax, want)) in axes.iter().zip(task_axes).enumerate() {
        if &ax.axis != want {
            return Err(invalid(
                format!("axes[{i}].axis"),
                format!("expected {want:?}"),
            ));
        }
    }
    let msd: Vec<Msd> = axes.iter().map(AxisImpedance::msd).collect();
    let to_api = |e: LarError| match e {
        LarError::Invalid { field, reason } | LarError::Infeasible { field, reason } => {
            invalid(rest_field(&field), reason)
        }
        LarError::Solver(reason) => invalid("axes", reason),
    };
    let p = Prescription::new(&msd).map_err(to_api)?;
    p.validate(&ImpedanceBounds::THESIS).map_err(to_api)?;
    Ok((true, p.zeta_min()))
}

/// The REST field of a core validation field: `impedance.stiffness_n_m` (1-DOF) and
/// `impedance.stiffness_n_m[i][i]` (2-DOF) are `axes[i].k`, likewise `mass_kg` → `m`,
/// `damping_n_s_m` → `b`; anything else (a whole-matrix condition) is `axes`.
pub fn rest_field(core_field: &str) -> String {
    let Some(rest) = core_field.strip_prefix("impedance.") else {
        return "axes".to_owned();
    };
    let (name, index) = match rest.split_once('[') {
        Some((n, idx)) => (n, Some(idx)),
        None => (rest, None),
    };
    let short = match name {
        "mass_kg" => "m",
        "damping_n_s_m" => "b",
        "stiffness_n_m" => "k",
        _ => return "axes".to_owned(),
    };
    let axis = match index {
        None => Some(0),
        // `i][j]` of a diagonal entry.
        Some(idx) => {
            let mut it = idx.trim_end_matches(']').split("][");
            match (it.next(), it.next()) {
                (Some(i), Some(j)) if i == j => i.parse::<usize>().ok(),
                _ => None,
            }
        }
    };
    match (axis, index) {
        (Some(i), _) => format!("axes[{i}].{short}"),
        // A 2-DOF matrix-wide condition on one coefficient (e.g. M_d not positive definite).
        (None, None) | (None, Some(_)) => "axes".to_owned(),
    }
}

/// Approve proposed prescription `p` as `therapist_id` (ownership is the caller's check):
/// its status allows it, the rule set still holds (a prescription filed before a rule
/// tightened is not approved), the previously approved one for its task is superseded, and
/// the subscribers hear of it. Returns the stored row after the approval.
pub async fn approve(
    db: &Db,
    bus: &EventBus,
    p: &db::prescriptions::Prescription,
    therapist_id: i64,
) -> Result<db::prescriptions::Prescription, ClinicError> {
    PrescriptionStatus::parse(&p.status)?.approve()?;
    let axes: Vec<AxisImpedance> =
        serde_json::from_str(&p.impedance).map_err(|e| ClinicError::Corrupt {
            what: "stored impedance",
            detail: format!("prescription {}: {e}", p.id),
        })?;
    let task_axes: Vec<String> = axes.iter().map(|a| a.axis.clone()).collect();
    validate_axes(&task_axes, &axes)?;
    match db::prescriptions::approve(db, p.id, therapist_id, db::now_ms()).await {
        Ok(true) => {}
        Ok(false) => {
            return Err(ClinicError::Conflict(
                "prescription is no longer proposed".to_owned(),
            ));
        }
        Err(e) if db::is_unique_violation(&e) => {
            return Err(ClinicError::Conflict("concurrent approval".to_owned()));
        }
        Err(e) => return Err(e.into()),
    }
    let approved = db::prescriptions::get(db, p.id)
        .await?
        .ok_or(ClinicError::NotFound("prescription"))?;
    bus.publish(ClinicEvent::PrescriptionApproved {
        prescription_id: approved.id,
        patient_id: approved.patient_id,
    })
    .await;
    Ok(approved)
}
