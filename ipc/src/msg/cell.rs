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
    /// Why the cell is in [`JobState::Fault`] or [`JobState::SafeStop`], or what a pause waits
    /// for; empty otherwise.
    pub fault: MessageText,
    /// The I/O module's inputs as the supervisor last saw them ([`super::IoInput`] bits).
    pub io_inputs: u32,
    /// The I/O module's outputs ([`super::IoOutput`] bits).
    pub io_outputs: u32,
    /// The belt converter's [`super::belt_flags`].
    pub belt_flags: u32,
    /// The belt converter's fault code (0: none).
    pub belt_fault_code: u32,
    /// [`machine_known`] bits: which of the I/O and belt fields hold a device's state.
    pub machine_known: u32,
    /// The belt motor's frequency, Hz.
    pub belt_frequency_hz: f64,
    /// Cell time the simulator left out over its own stalls in this batch, ns (see
    /// [`super::Heartbeat::slips`]).
    pub slipped_ns: u64,
    /// Times it did.
    pub slips: u32,
    /// Safe stops of the current object whose only cause was the host (a late or missing
    /// joint command or state), recovered against their own budget.
    pub host_stalls: u32,
}

/// Bits of [`CellState::machine_known`].
pub mod machine_known {
    /// `io_inputs` and `io_outputs` are the I/O module's.
    pub const IO: u32 = 1 << 0;
    /// The belt fields are the converter's.
    pub const BELT: u32 = 1 << 1;
    /// The I/O module's driver has no reply from it: the I/O fields are the last ones read.
    pub const IO_NO_REPLY: u32 = 1 << 2;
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

    /// The job in one line: state, object, face (and its position in the order), attempt, view.
    /// Positions are 1-based; no face (−1), or a position among none, shows as `-`; an unknown
    /// state code as `unknown (code)`.
    pub fn job_line(&self) -> String {
        let face = if self.face_id < 0 { "-".to_owned() } else { self.face_id.to_string() };
        let position = |index: u32, count: u32| {
            if count == 0 { "-".to_owned() } else { (index + 1).to_string() }
        };
        format!(
            "{}: object {}/{}, face {face} ({}/{}), attempt {}, view {}/{}",
            named(self.state().map(JobState::name), self.state),
            position(self.object_index, self.object_count),
            self.object_count,
            position(self.face_position, self.face_count),
            self.face_count,
            self.attempt,
            position(self.view_index, self.view_count),
            self.view_count,
        )
    }

    /// The cell state for a person, as `sandcell cell state` and `cellscope state` print it: the
    /// [job line](Self::job_line); the fault, if there is one, on a line of its own; the I/O
    /// module's signals and the belt, once known; then one indented line per service with its name, health, pid (`-`: none), the age of its newest
    /// heartbeat (`-`: none yet) and its restarts. No newline at the end.
    ///
    /// ```text
    /// safe_stop: object 1/3, face 4 (2/13), attempt 1, view 9/9
    /// fault: contact force 61.2 N above the limit of 60 N
    ///   sim            healthy   pid 4242     heartbeat   12 ms  restarts 0
    ///   controller     dead      pid -        heartbeat      -  restarts 1
    /// ```
    pub fn describe(&self) -> String {
        let mut lines = vec![self.job_line()];
        if !self.fault.as_str().is_empty() {
            lines.push(format!("fault: {}", self.fault.as_str()));
        }
        lines.extend(self.machine_lines());
        if let Some(host) = self.host_line() {
            lines.push(host);
        }
        for s in self.services() {
            let pid = if s.pid == 0 { "-".to_owned() } else { s.pid.to_string() };
            let age = if s.heartbeat_age_ms == u32::MAX {
                "-".to_owned()
            } else {
                format!("{} ms", s.heartbeat_age_ms)
            };
            lines.push(format!(
                "  {:<14} {:<9} pid {pid:<8} heartbeat {age:>7}  restarts {}",
                s.name.as_str(),
                named(s.health().map(Health::name), s.health),
                s.restarts,
            ));
        }
        lines.join("\n")
    }
}

impl CellState {
    /// What the host cost the batch, once it cost anything: `host: cell time slipped 41
    /// times, 212 ms in all; 2 host stalls on this object`.
    pub fn host_line(&self) -> Option<String> {
        let mut parts = Vec::new();
        if self.slips > 0 {
            parts.push(format!(
                "cell time slipped {} times, {:.0} ms in all",
                self.slips,
                self.slipped_ns as f64 * 1e-6
            ));
        }
        if self.host_stalls > 0 {
            parts.push(format!("{} host stall(s) on this object", self.host_stalls));
        }
        (!parts.is_empty()).then(|| format!("host: {}", parts.join("; ")))
    }

    /// The I/O module's signals and the belt in words, once the supervisor has seen them:
    /// `io: in: gripper_closed …; out: …` and `belt: running at speed, 50.0 Hz`.
    pub fn machine_lines(&self) -> Vec<String> {
        let mut lines = Vec::new();
        if self.machine_known & machine_known::IO != 0 {
            let link = if self.machine_known & machine_known::IO_NO_REPLY != 0 {
                super::IoLink::NoReply
            } else {
                super::IoLink::Ok
            };
            let io = super::IoState {
                inputs: self.io_inputs,
                outputs: self.io_outputs,
                link: link.code(),
                ..super::IoState::default()
            };
            lines.push(format!("io: {}", io.describe()));
        }
        if self.machine_known & machine_known::BELT != 0 {
            let belt = super::BeltState {
                frequency_hz: self.belt_frequency_hz,
                fault_code: self.belt_fault_code,
                flags: self.belt_flags,
                ..super::BeltState::default()
            };
            lines.push(format!("belt: {}", belt.status()));
        }
        lines
    }
}

impl ServiceHealth {
    /// The decoded [`Health`]; `None` for an unknown code.
    pub fn health(&self) -> Option<Health> {
        Health::from_code(self.health)
    }
}

/// A code's name, or `unknown (code)`.
fn named(name: Option<&'static str>, code: u32) -> String {
    name.map_or_else(|| format!("unknown ({code})"), str::to_owned)
}

impl_stamped!(CellState);

#[cfg(test)]
mod tests {
    use super::*;

    fn service(name: &str, health: Health, pid: u32, age_ms: u32, restarts: u32) -> ServiceHealth {
        ServiceHealth {
            name: ShortText::new(name),
            heartbeat_age_ms: age_ms,
            pid,
            health: health.code(),
            restarts,
        }
    }

    #[test]
    fn describe_gives_the_job_the_fault_and_every_service_in_words() {
        let mut state = CellState {
            state: JobState::SafeStop.code(),
            view_index: 8,
            view_count: 9,
            object_index: 0,
            object_count: 3,
            face_id: 4,
            face_position: 1,
            face_count: 13,
            attempt: 1,
            service_count: 2,
            fault: MessageText::new("contact force 61.2 N above the limit of 60 N"),
            ..CellState::default()
        };
        state.services[0] = service("sim", Health::Healthy, 4242, 12, 0);
        state.services[1] = service("controller", Health::Dead, 0, u32::MAX, 1);
        // A line past `service_count` is not shown.
        state.services[2] = service("stale", Health::Healthy, 1, 1, 0);
        assert_eq!(
            state.describe(),
            "safe_stop: object 1/3, face 4 (2/13), attempt 1, view 9/9\n\
             fault: contact force 61.2 N above the limit of 60 N\n  \
             sim            healthy   pid 4242     heartbeat   12 ms  restarts 0\n  \
             controller     dead      pid -        heartbeat       -  restarts 1"
        );
        // Once the supervisor has seen the I/O module and the belt, their lines follow the
        // fault.
        state.machine_known = machine_known::IO | machine_known::BELT;
        state.io_inputs = super::super::IoInput::AirOk.bit();
        state.io_outputs = super::super::IoOutput::CycleLamp.bit();
        state.belt_flags = super::super::belt_flags::RUNNING;
        state.belt_frequency_hz = 12.5;
        let lines: Vec<String> = state.describe().lines().map(str::to_owned).collect();
        assert_eq!(lines[2], "io: in: air_ok; out: cycle_lamp");
        assert_eq!(lines[3], "belt: running up, 12.5 Hz");
    }

    #[test]
    fn describe_without_a_fault_or_a_face_and_with_unknown_codes() {
        let mut state = CellState {
            state: 99,
            object_count: 1,
            face_id: -1,
            face_count: 13,
            view_count: 9,
            service_count: 1,
            ..CellState::default()
        };
        state.services[0] =
            ServiceHealth { health: 42, ..service("planner", Health::Healthy, 7, 0, 2) };
        assert_eq!(
            state.describe(),
            "unknown (99): object 1/1, face - (1/13), attempt 0, view 1/9\n  \
             planner        unknown (42) pid 7        heartbeat    0 ms  restarts 2"
        );
        assert_eq!(state.describe().lines().next().unwrap(), state.job_line());
        let planning = CellState {
            state: JobState::Planning.code(),
            object_count: 1,
            face_id: -1,
            ..CellState::default()
        };
        assert_eq!(planning.job_line(), "planning: object 1/1, face - (-/0), attempt 0, view -/0");
    }
}
