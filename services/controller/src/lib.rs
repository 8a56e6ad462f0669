//! # sandcell-controller: the 1 kHz adaptive impedance controller
//!
//! The paper's adaptive impedance control (section IV-C, CELL.md §5) for every phase: free
//! motion along the planner's trajectories with the force terms off, and the contact phase of a
//! sanding segment with the force on the contact normal. The controller does not know the
//! robot's dynamic parameters: an RBF network learns them on line.
//!
//! - [`kinematics`]: the task space `h(q)`, its Jacobian and damped pseudo-inverse, and the
//!   joint forces of a measured wrench;
//! - [`rbf`]: the network θ(q, q̇, q̇_r, q̈_r) and its update law;
//! - [`law`]: one tick of the control law;
//! - [`executor`]: segments, phases and safe stops around the law, one tick at a time;
//! - [`service`]: the 1 kHz process (`sandcell service controller`).

pub mod executor;
pub mod kinematics;
pub mod law;
pub mod rbf;
pub mod service;
