//! The controller's per-tick status record.

use iceoryx2::prelude::ZeroCopySend;

use super::{JOINTS, Stamp, codes::wire_enum, impl_stamped};

wire_enum! {
    /// The controller's phase.
    pub enum ControlPhase {
        /// No segment: holding the current position.
        Hold = 0 => "hold",
        /// Free motion along a trajectory (transition, approach, retract).
        FreeMotion = 1 => "free_motion",
        /// In contact under adaptive impedance control.
        Contact = 2 => "contact",
        /// Safe stop: braking and retracting.
        SafeStop = 3 => "safe_stop",
    }
}

/// Bit flags of [`ControllerStatus::safety_flags`]: why a safe stop was taken.
pub mod safety_flags {
    /// Contact force above the configured limit.
    pub const FORCE_LIMIT: u32 = 1 << 0;
    /// The newest joint state was older than 3 ms.
    pub const STALE_JOINT_STATE: u32 = 1 << 1;
    /// The newest wrench sample was older than 3 ms.
    pub const STALE_WRENCH: u32 = 1 << 2;
    /// A joint left its limits.
    pub const JOINT_LIMIT: u32 = 1 << 3;
    /// A non-finite value in an input or in the computed command.
    pub const NON_FINITE: u32 = 1 << 4;
    /// The drives braked by themselves (watchdog, a brake request) while a segment ran.
    pub const DRIVES_BRAKED: u32 = 1 << 5;
    /// The force sensor reported a fault or saturation while a segment ran.
    pub const SENSOR_FAULT: u32 = 1 << 6;
    /// The safety circuit cut the drives' torque (the emergency-stop chain opened), running
    /// or not.
    pub const SAFE_TORQUE_OFF: u32 = 1 << 7;
    /// The drives braked because their command watchdog ran out (set with
    /// [`DRIVES_BRAKED`]): no command came in time.
    pub const DRIVE_WATCHDOG: u32 = 1 << 8;
    /// The causes a stalled host alone can make: a command or a state that came late or not
    /// at all. A stop with no other flag is a host stall to the supervisor.
    pub const HOST_CAUSES: u32 = STALE_JOINT_STATE | STALE_WRENCH | DRIVES_BRAKED | DRIVE_WATCHDOG;

    /// True for a stop whose only causes are lateness ([`HOST_CAUSES`]; drives braked only
    /// by their watchdog).
    pub fn host_stall_only(bits: u32) -> bool {
        bits != 0
            && bits & !HOST_CAUSES == 0
            && (bits & DRIVES_BRAKED == 0 || bits & DRIVE_WATCHDOG != 0)
    }

    /// How [`describe`] names [`SAFE_TORQUE_OFF`].
    pub const SAFE_TORQUE_OFF_TEXT: &str = "safe torque off (emergency stop)";

    /// The flags in words, comma-separated ("none" for 0).
    pub fn describe(bits: u32) -> String {
        let names = [
            (FORCE_LIMIT, "force limit"),
            (STALE_JOINT_STATE, "stale joint state"),
            (STALE_WRENCH, "stale wrench"),
            (JOINT_LIMIT, "joint limit"),
            (NON_FINITE, "non-finite value"),
            (DRIVES_BRAKED, "drives braked"),
            (SENSOR_FAULT, "sensor fault"),
            (SAFE_TORQUE_OFF, SAFE_TORQUE_OFF_TEXT),
            (DRIVE_WATCHDOG, "drive watchdog"),
        ];
        let words: Vec<&str> =
            names.iter().filter(|(bit, _)| bits & bit != 0).map(|(_, name)| *name).collect();
        if words.is_empty() { "none".to_owned() } else { words.join(", ") }
    }
}

/// One record per controller tick (1 kHz).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ControllerStatus")]
pub struct ControllerStatus {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// The joint-state tick this record belongs to.
    pub tick: u64,
    /// The segment being executed (0 for none).
    pub segment_id: u64,
    /// Joint-space impedance vector z_q = q̇ − q̇_r, [m/s, m/s, rad/s, rad/s].
    pub z_q: [f64; JOINTS],
    /// Control input u sent this tick, [N, N, N·m, N·m].
    pub u: [f64; JOINTS],
    /// Measured contact force f_e along the sanding normal, N (negative when pressing).
    pub contact_force_n: f64,
    /// Desired contact force f_d, N.
    pub force_setpoint_n: f64,
    /// Task position x along the sanding axis, m.
    pub task_position_m: f64,
    /// Desired task position x_d (including the feed), m.
    pub task_setpoint_m: f64,
    /// Compute time of this tick, ns (from reading the inputs to publishing the command).
    pub compute_ns: u64,
    /// [`ControlPhase`] code.
    pub phase: u32,
    /// [`safety_flags`] bits (non-zero only in [`ControlPhase::SafeStop`]).
    pub safety_flags: u32,
}

impl ControllerStatus {
    /// The decoded [`ControlPhase`]; `None` for an unknown code.
    pub fn phase(&self) -> Option<ControlPhase> {
        ControlPhase::from_code(self.phase)
    }
}

impl_stamped!(ControllerStatus);

#[cfg(test)]
mod tests {
    use super::safety_flags::*;

    #[test]
    fn only_lateness_is_a_host_stall() {
        assert!(host_stall_only(STALE_JOINT_STATE));
        assert!(host_stall_only(STALE_WRENCH | STALE_JOINT_STATE));
        assert!(host_stall_only(DRIVES_BRAKED | DRIVE_WATCHDOG));
        // Drives braked for another reason (a brake request, a hand on the drive) are not.
        assert!(!host_stall_only(DRIVES_BRAKED));
        assert!(!host_stall_only(0));
        for other in [FORCE_LIMIT, JOINT_LIMIT, NON_FINITE, SENSOR_FAULT, SAFE_TORQUE_OFF] {
            assert!(!host_stall_only(other | STALE_JOINT_STATE), "{}", describe(other));
        }
        assert_eq!(describe(DRIVES_BRAKED | DRIVE_WATCHDOG), "drives braked, drive watchdog");
    }
}
