//! Rigid-body dynamics of the robots and their linearisation about an operating point:
//! - [`one_dof`]: chapter 3's 1-DOF master `Z_m = M_m s` and slave `Z_s = M_s s + B_s` (3.4),
//!   (3.5), Table 3.2.
//! - [`master`]: the Quanser 2-DOF master (4.13)–(4.16) with α1..α5 of section 4.5.1.2, and its
//!   linearisation (4.61)–(4.64).
//! - [`slave`]: the effective 2-DOF Motoman SIA5F slave (4.17), (4.65) and its linearisation
//!   (4.66) (diag[15.3, 9.5] read as damping, as (4.66) does).
//! - [`linear`]: the joint-space impedance `Z(s) = M s + B + K/s` both linearisations produce.
//!
//! Owns: equations of motion (inverse and forward dynamics for the simulator) and linear
//! impedances. Must not touch: kinematics (see [`crate::kinematics`]), control laws, hybrid
//! matrices (`teleop`), I/O.

pub mod linear;
pub mod master;
pub mod one_dof;
pub mod slave;

pub use linear::LinearImpedance;
pub use master::{MasterDynamics, THESIS_ALPHA, thesis_z_m_4_64};
pub use one_dof::OneDofJoint;
pub use slave::{SlaveDynamics, thesis_z_s_4_66};

/// Forward dynamics of a 2-joint rigid arm, `θ̈ = M⁻¹ (τ − C θ̇ − f)`, shared by the master
/// (4.13) and the slave (4.65) models. `arm` names the robot in the error when `M` is not
/// positive definite (parameters not validated).
pub(crate) fn joint_acceleration(
    arm: &str,
    mass: nalgebra::Matrix2<f64>,
    coriolis: nalgebra::Matrix2<f64>,
    friction_n_m: nalgebra::Vector2<f64>,
    theta_dot_rad_s: [f64; 2],
    torque_n_m: nalgebra::Vector2<f64>,
) -> crate::Result<nalgebra::Vector2<f64>> {
    let rhs = torque_n_m - coriolis * nalgebra::Vector2::from(theta_dot_rad_s) - friction_n_m;
    let Some(chol) = mass.cholesky() else {
        return Err(crate::error::LarError::Solver(format!(
            "{arm} mass matrix is not positive definite (parameters not validated?)"
        )));
    };
    Ok(chol.solve(&rhs))
}

/// Kinetic energy `½ θ̇ᵀ M θ̇` (J) of a 2-joint arm with mass matrix `mass`.
pub(crate) fn kinetic_energy_j(mass: nalgebra::Matrix2<f64>, theta_dot_rad_s: [f64; 2]) -> f64 {
    let w = nalgebra::Vector2::from(theta_dot_rad_s);
    0.5 * w.dot(&(mass * w))
}
