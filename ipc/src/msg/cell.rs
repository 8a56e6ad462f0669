//! The supervisor's published cell state.

use iceoryx2::prelude::ZeroCopySend;

use super::{MessageText, ShortText, Stamp, codes::wire_enum, impl_stamped};

/// The most services one cell state lists.
pub const MAX_SERVICES: usize = 16;

wire_enum! {
    /// The job state of the cell (the supervisor's state machine).
    pub enum JobState {
        /// Nothing to do.
        Idle = 0 => "idle",
        /// Moving the robot to its home pose.
        Homing = 1 => "homing",
        /// Capturing the views of a scan set.
        Scanning = 2 => "scanning",
        /// Building the object model.
        Modeling = 3 => "modeling",
        /// Planning the face order and the paths.
        Planning = 4 => "planning",
        /// Moving to the next face.
        Transition = 5 => "transition",
        /// Approaching the belt.
        Approach = 6 => "approach",
        /// Sanding a face in contact.
        Sanding = 7 => "sanding",
        /// Leaving the belt.
        Retract = 8 => "retract",
        /// Scanning and judging the sanded face.
        Inspecting = 9 => "inspecting",
        /// All faces of the current object passed (or were marked for rework).
        ObjectDone = 10 => "object_done",
        /// Every object of the batch is done.
        BatchDone = 11 => "batch_done",
        /// Paused on request; resumes where it stopped.
        Paused = 12 => "paused",
        /// Aborted on request.
        Aborted = 13 => "aborted",
        /// Safe stop: drives braked, waiting for recovery.
        SafeStop = 14 => "safe_stop",
        /// A fault the cell cannot recover from by itself; `fault` says why.
        Fault = 15 => "fault",
    }
}

wire_enum! {
    /// Health of one service as the supervisor sees it.
    pub enum Health {
        /// Not started yet.
        Stopped = 0 => "stopped",
        /// Started, not yet ready.
        Starting = 1 => "starting",
        /// Ready and heartbeating in time.
        Healthy = 2 => "healthy",
        /// Heartbeating, but reporting a degraded state (missed ticks, a device fault).
        Degraded = 3 => "degraded",
        /// Heartbeat overdue: hung.
        Hung = 4 => "hung",
        /// Exited or its node is dead; a restart may be pending.
        Dead = 5 => "dead",
        /// Restart budget used up.
        Failed = 6 => "failed",
    }
}

/// One service's line in the cell state.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ServiceHealth")]
pub struct ServiceHealth {
    /// Service name as in the cell config.
    pub name: ShortText,
    /// Age of its newest heartbeat, ms (u32::MAX: none yet).
    pub heartbeat_age_ms: u32,
    /// Process id of the running instance (0: none).
    pub pid: u32,
    /// [`Health`] code.
    pub health: u32,
    /// Restarts since the cell started.
    pub restarts: u32,
}

/// The supervisor's cell state, published on every change and at least once a second.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/CellState")]
pub struct CellState {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// [`JobState`] code.
    pub state: u32,
    /// Scanning: index of the view being captured, 0-based.
    pub view_index: u32,
    /// Scanning: number of views of the scan set.
    pub view_count: u32,
    /// Index of the current object within the batch, 0-based.
    pub object_index: u32,
    /// Number of objects in the batch.
    pub object_count: u32,
    /// The face being worked on; −1 for none.
    pub face_id: i32,
    /// Position of that face in the planned order, 0-based.
    pub face_position: u32,
    /// Number of faces of the current object.
    pub face_count: u32,
    /// Sanding attempt on the current face, 1-based (0: none).
    pub attempt: u32,
    /// Number of valid entries of `services`.
    pub service_count: u32,
    /// Per-service health; only the first `service_count` are valid.
    pub services: [ServiceHealth; MAX_SERVICES],
    /// Why the cell is in [`JobState::Fault`] or [`JobState::SafeStop`]; empty otherwise.
    pub fault: MessageText,
    /// Always 0.
    pub reserved: u32,
}

impl CellState {
    /// The decoded [`JobState`]; `None` for an unknown code.
    pub fn state(&self) -> Option<JobState> {
        JobState::from_code(self.state)
    }

    /// The valid service lines.
    pub fn services(&self) -> &[ServiceHealth] {
        &self.services[..(self.service_count as usize).min(MAX_SERVICES)]
    }
}

impl_stamped!(CellState);
