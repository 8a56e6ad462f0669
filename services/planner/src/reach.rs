//! Why a face cannot be sanded: the poses a face needs (contact, standoff, the approach between
//! them, inspection) and the reason one of them cannot be had.
//!
//! A face is unreachable when any of its poses would put a joint outside its limits or a body
//! closer to another than allowed, or when no collision-free path leads from the scan station
//! to its standoff pose and back. The plan leaves such a face out and says why; the other faces
//! are planned as usual.

use core::fmt;

use crate::collision::Collision;
use crate::transition::TransitionError;

/// A joint of the robot, q = [x, y, θ1, θ2].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Joint {
    /// The x carriage (towards the belt), m.
    X,
    /// The y carriage, m.
    Y,
    /// The tilt about the tool y axis, rad.
    Theta1,
    /// The turn about the object's vertical axis, rad.
    Theta2,
}

impl Joint {
    /// Every joint, in the order of q.
    pub const ALL: [Joint; 4] = [Joint::X, Joint::Y, Joint::Theta1, Joint::Theta2];

    /// Its index in q.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// Its name: `x`, `y`, `θ1`, `θ2`.
    pub const fn name(self) -> &'static str {
        match self {
            Joint::X => "x",
            Joint::Y => "y",
            Joint::Theta1 => "θ1",
            Joint::Theta2 => "θ2",
        }
    }

    /// The unit of its position: `m` for a carriage, `rad` for a revolute joint.
    pub const fn unit(self) -> &'static str {
        if self.is_carriage() { "m" } else { "rad" }
    }

    /// True for the prismatic x and y carriages.
    pub const fn is_carriage(self) -> bool {
        matches!(self, Joint::X | Joint::Y)
    }
}

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A pose (or path) a face needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FacePose {
    /// The face's centre touches the belt.
    Contact,
    /// The same, the standoff short of the belt.
    Standoff,
    /// The straight approach from the standoff pose to the contact pose.
    Approach,
    /// At the scan station, the face turned to the scanner.
    Inspection,
}

impl FacePose {
    /// Its name in messages.
    pub const fn name(self) -> &'static str {
        match self {
            FacePose::Contact => "contact pose",
            FacePose::Standoff => "standoff pose",
            FacePose::Approach => "approach to the belt",
            FacePose::Inspection => "inspection pose",
        }
    }
}

impl fmt::Display for FacePose {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A free motion a face needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Leg {
    /// From the face's inspection pose to its standoff pose.
    ToBelt,
    /// From its standoff pose back to its inspection pose.
    FromBelt,
}

impl fmt::Display for Leg {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Leg::ToBelt => "from the inspection pose to the standoff pose",
            Leg::FromBelt => "from the standoff pose back to the inspection pose",
        })
    }
}

/// Why a face cannot be sanded.
#[derive(Debug, Clone, PartialEq)]
pub enum Unreachable {
    /// A revolute joint (θ1, θ2) would have to leave its limits.
    JointLimit {
        /// Where.
        pose: FacePose,
        /// The joint.
        joint: Joint,
        /// The position it would need.
        value: f64,
        /// The limit it would pass.
        limit: f64,
    },
    /// A carriage (x, y) would have to travel past its end to bring the face to the belt.
    BeyondReach {
        /// Where.
        pose: FacePose,
        /// The carriage.
        joint: Joint,
        /// The position it would need, m.
        value: f64,
        /// The end of its travel it would pass, m.
        limit: f64,
    },
    /// A pose the face needs brings two bodies closer than allowed.
    Collision {
        /// Where.
        pose: FacePose,
        /// Which bodies, and how close.
        collision: Collision,
    },
    /// No collision-free path for a free motion the face needs.
    NoPath {
        /// Which motion.
        leg: Leg,
        /// What the transition planner found.
        error: Box<TransitionError>,
    },
}

impl Unreachable {
    /// The limit error of joint `joint` needing `value` at `pose` past `limit`: a carriage is
    /// beyond reach, a revolute joint at its limit.
    pub fn limit(pose: FacePose, joint: Joint, value: f64, limit: f64) -> Self {
        if joint.is_carriage() {
            Self::BeyondReach { pose, joint, value, limit }
        } else {
            Self::JointLimit { pose, joint, value, limit }
        }
    }
}

impl fmt::Display for Unreachable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::JointLimit { pose, joint, value, limit } => {
                let unit = joint.unit();
                write!(
                    f,
                    "{joint} would need {value:.3} {unit} at the {pose}, limit {limit:.3} {unit}"
                )
            }
            Self::BeyondReach { pose, joint, value, limit } => write!(
                f,
                "{joint} would need {value:.3} m at the {pose}, beyond the carriage's travel \
                 (limit {limit:.3} m)"
            ),
            Self::Collision { pose, collision } if collision.distance_m <= 0.0 => write!(
                f,
                "at the {pose} the {} overlaps the {} (it must keep {:.1} mm from it)",
                collision.moving,
                collision.fixed,
                collision.allowed_m * 1e3
            ),
            Self::Collision { pose, collision } => write!(
                f,
                "at the {pose} the {} comes within {:.1} mm of the {} (allowed {:.1} mm)",
                collision.moving,
                collision.distance_m * 1e3,
                collision.fixed,
                collision.allowed_m * 1e3
            ),
            Self::NoPath { leg, error } => match error.as_ref() {
                TransitionError::NoPath { line, iterations, .. } => write!(
                    f,
                    "no collision-free path {leg}: the straight line fails ({line}), and neither \
                     the retract-move-approach repair nor {iterations} iterations of RRT-Connect \
                     found another"
                ),
                other => write!(f, "no collision-free path {leg}: {other}"),
            },
        }
    }
}

impl std::error::Error for Unreachable {}

/// The first joint of `q` outside `limits` at `pose`, as the reason. The revolute joints are
/// checked first: a face that cannot be turned to the belt is named for that, not for where the
/// carriages would then have to go.
pub fn check_limits(
    limits: &sandcell_cell::JointLimits,
    q: &sandcell_cell::Joints,
    pose: FacePose,
) -> Result<(), Unreachable> {
    for joint in [Joint::Theta1, Joint::Theta2, Joint::X, Joint::Y] {
        let (value, j) = (q[joint.index()], joint.index());
        if value < limits.min[j] {
            return Err(Unreachable::limit(pose, joint, value, limits.min[j]));
        }
        if value > limits.max[j] {
            return Err(Unreachable::limit(pose, joint, value, limits.max[j]));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_reasons_read_as_a_person_would_say_them() {
        let limit = Unreachable::limit(FacePose::Contact, Joint::Theta1, -0.2618, -0.17);
        assert_eq!(
            limit.to_string(),
            "θ1 would need -0.262 rad at the contact pose, limit -0.170 rad"
        );
        let reach = Unreachable::limit(FacePose::Standoff, Joint::X, -0.0125, 0.0);
        assert!(matches!(reach, Unreachable::BeyondReach { .. }));
        assert_eq!(
            reach.to_string(),
            "x would need -0.013 m at the standoff pose, beyond the carriage's travel (limit 0.000 m)"
        );
        let collision = Unreachable::Collision {
            pose: FacePose::Inspection,
            collision: Collision {
                moving: "jaw +x".into(),
                fixed: "scanner housing".into(),
                distance_m: 0.0012,
                allowed_m: 0.005,
            },
        };
        assert_eq!(
            collision.to_string(),
            "at the inspection pose the jaw +x comes within 1.2 mm of the scanner housing \
             (allowed 5.0 mm)"
        );
        let overlap = Unreachable::Collision {
            pose: FacePose::Standoff,
            collision: Collision {
                moving: "object".into(),
                fixed: "guard".into(),
                distance_m: 0.0,
                allowed_m: 0.005,
            },
        };
        assert_eq!(
            overlap.to_string(),
            "at the standoff pose the object overlaps the guard (it must keep 5.0 mm from it)"
        );
    }

    #[test]
    fn a_pose_within_the_limits_passes_and_the_first_joint_outside_is_named() {
        let limits = sandcell_cell::CellGeometry::default().limits;
        assert!(check_limits(&limits, &[0.3, 0.0, 0.0, 0.0], FacePose::Contact).is_ok());
        let error = check_limits(&limits, &[0.7, 0.0, 1.8, 4.0], FacePose::Contact).unwrap_err();
        assert_eq!(
            error,
            Unreachable::JointLimit {
                pose: FacePose::Contact,
                joint: Joint::Theta1,
                value: 1.8,
                limit: limits.max[2]
            }
        );
    }
}
