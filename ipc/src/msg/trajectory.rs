//! Trajectory segments from the planner to the controller.

use iceoryx2::prelude::ZeroCopySend;

use super::{JOINTS, Stamp, codes::wire_enum, impl_stamped};

/// The most waypoints of one segment: 65 s at one waypoint per 1 kHz tick.
pub const MAX_WAYPOINTS: usize = 65_536;
/// The most breakpoints of a feed profile.
pub const MAX_FEED_POINTS: usize = 8;

/// One time-stamped waypoint of a joint trajectory. 104 bytes, no padding.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/Waypoint")]
pub struct Waypoint {
    /// Time from the start of the segment, s.
    pub t_s: f64,
    /// Joint positions [m, m, rad, rad].
    pub q: [f64; JOINTS],
    /// Joint velocities [m/s, m/s, rad/s, rad/s].
    pub qd: [f64; JOINTS],
    /// Joint accelerations [m/s², m/s², rad/s², rad/s²].
    pub qdd: [f64; JOINTS],
}

wire_enum! {
    /// What a segment does.
    pub enum SegmentKind {
        /// Free motion between two poses (scan station, belt, faces).
        Transition = 0 => "transition",
        /// Free motion towards the belt until first contact.
        Approach = 1 => "approach",
        /// The contact phase under impedance control, following the feed profile.
        Sand = 2 => "sand",
        /// Free motion away from the belt.
        Retract = 3 => "retract",
    }
}

/// One breakpoint of the piecewise-linear feed profile of a sanding segment.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/FeedPoint")]
pub struct FeedPoint {
    /// Time from first contact, s.
    pub t_s: f64,
    /// Advance of the desired position x_d into the belt at that time, m.
    pub feed_m: f64,
}

/// The contact set-points of a sanding segment (CELL.md §5).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ContactSetpoint")]
pub struct ContactSetpoint {
    /// Desired contact force f_d along the face normal, N (negative: pressing into the belt).
    pub force_n: f64,
    /// Desired position x_d along the sanding axis (world +x, the robot's x joint) at first
    /// contact: the x at which the face's centre meets the belt surface at rest, m.
    pub position_m: f64,
    /// Duration of the contact phase, s.
    pub duration_s: f64,
    /// Feed profile; only the first `feed_count` breakpoints are valid, in increasing time.
    pub feed: [FeedPoint; MAX_FEED_POINTS],
    /// Number of valid entries of `feed`.
    pub feed_count: u32,
    /// Always 0.
    pub reserved: u32,
}

/// The header of a trajectory segment; the waypoints follow as a slice of [`Waypoint`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/TrajectoryHeader")]
pub struct TrajectoryHeader {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// Unique id of the segment within its plan.
    pub segment_id: u64,
    /// The plan the segment belongs to.
    pub plan_id: u64,
    /// Contact set-points (meaningful for [`SegmentKind::Sand`]).
    pub contact: ContactSetpoint,
    /// Duration of the segment, s (the last waypoint's `t_s` for free motion).
    pub duration_s: f64,
    /// [`SegmentKind`] code.
    pub kind: u32,
    /// The face the segment leads to or sands; −1 for none (scan station, home).
    pub target_face: i32,
}

impl TrajectoryHeader {
    /// The decoded [`SegmentKind`]; `None` for an unknown code.
    pub fn kind(&self) -> Option<SegmentKind> {
        SegmentKind::from_code(self.kind)
    }
}

impl_stamped!(TrajectoryHeader);
