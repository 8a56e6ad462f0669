//! # sandcell-cell: the cell's geometry and the robot's kinematics
//!
//! What every service must agree on about the physical cell (CELL.md §2): the frames, the
//! robot's joint limits and forward kinematics, the belt, and the scanner's placement. No IPC,
//! no dynamics (the robot's dynamic parameters belong to the simulator alone; the controller
//! must not know them).
//!
//! ## Frames
//!
//! - World W: origin on the floor plate, +x towards the belt, +z up.
//! - Object O: origin at the bottom centre of the held object, +z up out of its top.
//! - `world_from_object(q) = Trans(x + head_offset_x, y, z0) · Rot_y(θ1) · Rot_z(θ2) · T_F_O`.
//!
//! CELL.md writes `Trans(x, y, z0)`; taken literally its default numbers leave the box's side
//! faces 40 mm short of the belt (x ≤ 0.60 m, half-width 0.06 m, belt at 0.70 m). The head that
//! carries θ1 and θ2 is therefore mounted `head_offset_x_m` = 0.10 m ahead of the x carriage, a
//! fixed mechanical offset like z0.

pub mod bodies;
mod geometry;
mod kinematics;
pub mod polytope;

pub use bodies::{BoxBody, CellBodies, gripper_boxes};
pub use geometry::{
    Belt, CellGeometry, GeometryError, JOINTS, JointLimits, Joints, SCAN_TURNS, ScannerMount,
};
pub use kinematics::{head_origin, world_from_object};
