//! Forward/inverse kinematics and Jacobians: 1-DOF (3.1–3.3) in [`one_dof`], 2-DOF master and
//! effective 2-DOF slave (4.5–4.12) and the joint mapping Q (4.18) in [`planar`] (re-exported
//! here), Motoman SIA5F DH table, forward kinematics, inverse kinematics (Appendix A) and joint
//! limits (Appendix E) in [`sia5f`]; the trait the control laws are generic over, [`TaskArm`], in
//! [`task`].
//!
//! Owns: pure functions of joint angles and link lengths. Must not touch: dynamics (masses,
//! friction — see [`crate::dynamics`]), control laws, I/O.

pub mod one_dof;
pub mod planar;
pub mod sia5f;
pub mod task;

pub use task::{Dof, TaskArm};

pub use planar::{
    MIN_JACOBIAN_DET_M2, TASK_ZERO_MASTER_CART_M, TASK_ZERO_MASTER_NOMINAL_RAD, THESIS_LINKS_M,
    cart_force_from_joint_torque, cart_velocity_from_joint_velocity, joint_torque_from_cart_force,
    joint_velocity_from_cart_velocity, master_angles_from_slave_angles, master_jacobian,
    master_jacobian_dot, master_joint_from_cart, master_position_m,
    slave_angles_from_master_angles, slave_jacobian, slave_jacobian_dot, slave_joint_from_cart,
    slave_joint_from_master_joint, slave_position_m, validate_angles, validate_links,
};
