//! The cell's fixed geometry, with CELL.md's defaults.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::bodies::CellBodies;

/// Number of joints.
pub const JOINTS: usize = 4;
/// A joint vector `[x (m), y (m), θ1 (rad), θ2 (rad)]`.
pub type Joints = [f64; JOINTS];

/// Limits of the four joints `[x, y, θ1, θ2]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct JointLimits {
    /// Lower position limits [m, m, rad, rad].
    pub min: Joints,
    /// Upper position limits [m, m, rad, rad].
    pub max: Joints,
    /// Velocity limits [m/s, m/s, rad/s, rad/s].
    pub velocity: Joints,
    /// Acceleration limits [m/s², m/s², rad/s², rad/s²].
    pub acceleration: Joints,
    /// Force/torque limits of the drives [N, N, N·m, N·m].
    pub effort: Joints,
}

impl Default for JointLimits {
    fn default() -> Self {
        Self {
            min: [0.0, -0.30, -0.17, -3.5],
            max: [0.60, 0.30, 1.75, 3.5],
            velocity: [0.25, 0.25, 1.5, 3.0],
            acceleration: [1.0, 1.0, 6.0, 12.0],
            effort: [400.0, 400.0, 40.0, 10.0],
        }
    }
}

impl JointLimits {
    /// True when every joint of `q` is within its position limits.
    pub fn contains(&self, q: &Joints) -> bool {
        (0..JOINTS).all(|j| q[j] >= self.min[j] && q[j] <= self.max[j])
    }
}

/// The sanding belt: a vertical plane facing −x.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Belt {
    /// World x of the belt surface at rest, m.
    pub x_m: f64,
    /// Belt surface speed at the converter's rated frequency, m/s (moving −z); the speed is
    /// proportional to the motor frequency.
    pub speed_m_s: f64,
    /// Back-plate stiffness k_e, N/m.
    pub stiffness_n_m: f64,
    /// Back-plate damping c_e, N·s/m.
    pub damping_n_s_m: f64,
    /// Belt friction coefficient μ.
    pub friction: f64,
}

impl Default for Belt {
    fn default() -> Self {
        Self {
            x_m: 0.70,
            speed_m_s: 10.0,
            stiffness_n_m: 2.0e4,
            damping_n_s_m: 50.0,
            friction: 0.5,
        }
    }
}

/// Where the structured-light scanner sits and what it sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ScannerMount {
    /// Optical centre in W, m.
    pub position: [f64; 3],
    /// A point in W the optical axis passes through, m.
    pub look_at: [f64; 3],
    /// Horizontal field of view, rad.
    pub horizontal_fov_rad: f64,
    /// Joint pose of the robot for the scan views, θ2 replaced per view [m, m, rad, rad].
    pub scan_pose: Joints,
}

impl Default for ScannerMount {
    fn default() -> Self {
        Self {
            position: [-0.30, 0.0, 0.45],
            look_at: [0.10, 0.0, 0.28],
            horizontal_fov_rad: 0.60,
            scan_pose: [0.0, 0.0, 0.0, 0.0],
        }
    }
}

/// The cell's fixed geometry (CELL.md §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct CellGeometry {
    /// Height of the θ1 axis above the floor, m.
    pub z0_m: f64,
    /// How far ahead of the x carriage (along +x) the θ1/θ2 head is mounted, m.
    pub head_offset_x_m: f64,
    /// Height of the object's bottom above the flange along the tool z axis (T_F_O), m.
    pub grasp_offset_m: f64,
    /// Joint limits.
    pub limits: JointLimits,
    /// The belt.
    pub belt: Belt,
    /// The scanner.
    pub scanner: ScannerMount,
    /// The fixed bodies the object must not run into, in W.
    pub bodies: CellBodies,
    /// The docking pose, where the gripper takes a part from the dock and leaves it there
    /// sanded [m, m, rad, rad]; by default the scan station's x and y, upright, unturned.
    pub dock_pose: Joints,
}

/// The bodies of the default belt and scanner.
impl Default for CellBodies {
    fn default() -> Self {
        Self::standard(Belt::default().x_m, ScannerMount::default().position)
    }
}

impl Default for CellGeometry {
    fn default() -> Self {
        Self {
            z0_m: 0.25,
            head_offset_x_m: 0.10,
            grasp_offset_m: 0.0,
            limits: JointLimits::default(),
            belt: Belt::default(),
            scanner: ScannerMount::default(),
            bodies: CellBodies::default(),
            dock_pose: [0.0, 0.0, 0.0, 0.0],
        }
    }
}

/// A geometry value is out of range.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("cell geometry: {key} = {value} is out of range: {expected}")]
pub struct GeometryError {
    /// The offending key.
    pub key: String,
    /// Its value.
    pub value: String,
    /// What is allowed.
    pub expected: &'static str,
}

/// Turns of θ2 in a scan set (CELL.md §1); the set has one tilted view more.
pub const SCAN_TURNS: usize = 8;

impl CellGeometry {
    /// The joint poses of a scan set (CELL.md §1): `turns` views about θ2, evenly spaced from
    /// −3.0 rad, then one view tilted by θ1 to its lower limit to see the top; x and y from the
    /// scanner mount's scan pose.
    pub fn scan_views(&self, turns: usize) -> Vec<Joints> {
        let base = self.scanner.scan_pose;
        let step = core::f64::consts::TAU / turns.max(1) as f64;
        let mut poses: Vec<Joints> =
            (0..turns).map(|k| [base[0], base[1], base[2], -3.0 + k as f64 * step]).collect();
        poses.push([base[0], base[1], self.limits.min[2], base[3]]);
        poses
    }

    /// Checks every value for range and consistency.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let err = |key: &str, value: String, expected| {
            Err(GeometryError { key: key.to_owned(), value, expected })
        };
        for j in 0..JOINTS {
            let ordered = self.limits.min[j].is_finite()
                && self.limits.max[j].is_finite()
                && self.limits.min[j] < self.limits.max[j];
            if !ordered {
                return err(
                    &format!("limits.min[{j}]"),
                    format!("{} (max {})", self.limits.min[j], self.limits.max[j]),
                    "min must be below max",
                );
            }
            for (key, value) in [
                ("limits.velocity", self.limits.velocity[j]),
                ("limits.acceleration", self.limits.acceleration[j]),
                ("limits.effort", self.limits.effort[j]),
            ] {
                if !(value.is_finite() && value > 0.0) {
                    return err(&format!("{key}[{j}]"), value.to_string(), "a positive number");
                }
            }
        }
        if !self.limits.contains(&self.dock_pose) {
            return err(
                "dock-pose",
                format!("{:?}", self.dock_pose),
                "a pose within the joint limits",
            );
        }
        let belt = &self.belt;
        for (key, value) in [
            ("belt.stiffness-n-m", belt.stiffness_n_m),
            ("belt.speed-m-s", belt.speed_m_s),
            ("scanner.horizontal-fov-rad", self.scanner.horizontal_fov_rad),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return err(key, value.to_string(), "a positive number");
            }
        }
        if !(belt.damping_n_s_m >= 0.0 && belt.friction >= 0.0) {
            return err(
                "belt.damping-n-s-m / belt.friction",
                format!("{} / {}", belt.damping_n_s_m, belt.friction),
                "non-negative numbers",
            );
        }
        if self.scanner.horizontal_fov_rad >= core::f64::consts::PI {
            return err(
                "scanner.horizontal-fov-rad",
                self.scanner.horizontal_fov_rad.to_string(),
                "below π",
            );
        }
        for body in self.bodies.all() {
            if !body.half_extents.iter().chain(&body.center).all(|v| v.is_finite())
                || body.half_extents.iter().any(|h| *h <= 0.0)
            {
                return err(
                    &format!("bodies: {}", body.name),
                    format!("center {:?}, half-extents {:?}", body.center, body.half_extents),
                    "finite numbers and positive half-extents",
                );
            }
        }
        let belt_face = self.bodies.belt_housing.corners().0[0];
        if (belt_face - belt.x_m).abs() > 1e-9 {
            return err(
                "bodies.belt-housing",
                format!("front face at x = {belt_face}"),
                "the housing's -x face is the belt surface: it must lie at belt.x-m",
            );
        }
        let axis = Vector3::from(self.scanner.look_at) - Vector3::from(self.scanner.position);
        if axis.norm() < 1e-6 {
            return err(
                "scanner.look-at",
                format!("{:?}", self.scanner.look_at),
                "a point away from scanner.position",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_belt_housing_starts_at_the_belt_surface() {
        let bodies = CellBodies::default();
        let (lo, _) = bodies.belt_housing.corners();
        assert_eq!(lo[0], CellGeometry::default().belt.x_m);
        assert_eq!(bodies.all().count(), 3);
    }
}
