//! The robot drives: joint state out, joint command in, and the EtherCAT driver's status.
//!
//! Joint order everywhere: `q = [x, y, θ1, θ2]` (CELL.md §2). x and y are prismatic (m, N),
//! θ1 and θ2 revolute (rad, N·m). Positions are in the joint frames of the robot: x and y are the
//! carriage positions in the world frame W, θ1 the tilt about the tool y axis, θ2 the turn about
//! the object's vertical axis.

use iceoryx2::prelude::ZeroCopySend;

use super::{MessageText, Stamp, codes::wire_enum, impl_stamped};

/// Number of robot joints.
pub const JOINTS: usize = 4;

/// Bit flags of [`JointState::drive_flags`].
pub mod drive_flags {
    /// The drives are braked and hold position (watchdog, safe stop or commanded).
    pub const BRAKED: u32 = 1 << 0;
    /// The command watchdog tripped: no command for 5 ms of cell time (the EtherCAT driver:
    /// no command within its command timeout, or a process-data frame not answered within
    /// its frame timeout).
    pub const WATCHDOG_TRIPPED: u32 = 1 << 1;
    /// At least one joint is at a hard stop.
    pub const AT_LIMIT: u32 = 1 << 2;
    /// At least one commanded torque was saturated this tick.
    pub const SATURATED: u32 = 1 << 3;
    /// The safety circuit has cut the drives' torque (safe torque off: the emergency-stop
    /// chain is open); the brakes hold, whatever is commanded, until the chain is closed and
    /// the drives are released.
    pub const SAFE_TORQUE_OFF: u32 = 1 << 4;
}

/// One sample of the robot's measured joint state, published by the drive (real or simulated)
/// at 1 kHz. Every joint command answers one of these by its `tick`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/JointState")]
pub struct JointState {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// Drive tick counter: 1 kHz ticks since the drive started (1 tick = 1 ms of cell time).
    pub tick: u64,
    /// Joint positions q = [x (m), y (m), θ1 (rad), θ2 (rad)].
    pub q: [f64; JOINTS],
    /// Joint velocities q̇ = [ẋ (m/s), ẏ (m/s), θ̇1 (rad/s), θ̇2 (rad/s)].
    pub qd: [f64; JOINTS],
    /// Measured joint effort applied by the drives this tick = [N, N, N·m, N·m]
    /// (after saturation; zero while braked).
    pub tau: [f64; JOINTS],
    /// [`drive_flags`] bits.
    pub drive_flags: u32,
    /// Always 0 (keeps the layout free of implicit padding).
    pub reserved: u32,
}

wire_enum! {
    /// What a [`JointCommand`] asks of the drives.
    pub enum CommandMode {
        /// Apply `tau` for the next tick.
        Torque = 0 => "torque",
        /// Brake and hold the current position (`tau` is ignored).
        Brake = 1 => "brake",
    }
}

/// One joint command, published by the controller for every [`JointState`] it receives.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/JointCommand")]
pub struct JointCommand {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// The [`JointState::tick`] this command answers. In lockstep mode the simulator advances
    /// tick n+1 only after the command for tick n arrived.
    pub tick: u64,
    /// Commanded joint effort u = [N, N, N·m, N·m], before the drive's saturation.
    pub tau: [f64; JOINTS],
    /// [`CommandMode`] code.
    pub mode: u32,
    /// Always 0.
    pub reserved: u32,
}

impl JointCommand {
    /// The decoded [`CommandMode`]; `None` for an unknown code.
    pub fn mode(&self) -> Option<CommandMode> {
        CommandMode::from_code(self.mode)
    }
}

/// The EtherCAT driver's drives and bus, every 100 ms and at once when a stop begins or ends;
/// hardware drivers only (the simulator's robot has no bus and publishes none).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/DriveStatus")]
pub struct DriveStatus {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// Process-data exchanges since the driver started.
    pub cycles: u64,
    /// Cycles that began later than their period allows (realtime).
    pub late_cycles: u64,
    /// Frames that did not come back.
    pub lost_frames: u64,
    /// Exchanges without the segment's working counter: a wrong one, or none (a lost frame,
    /// counted in `lost_frames` too).
    pub wkc_errors: u64,
    /// Quick stops: faults that stopped the drives.
    pub quick_stops: u64,
    /// The longest exchange round trip since the previous status, ns.
    pub max_round_trip_ns: u64,
    /// Per axis, its drive's statusword (0x6041).
    pub statusword: [u16; JOINTS],
    /// Per axis, its drive's error code (0x603F).
    pub error_code: [u16; JOINTS],
    /// Bit per axis: its SubDevice is in OP.
    pub in_op: u32,
    /// 1 while the drives are stopped (held or quick-stopped) until released.
    pub stopped: u32,
    /// The fault that stopped the drives, naming the axis and the cause; empty otherwise.
    pub fault: MessageText,
    /// Always 0.
    pub reserved: u32,
}

impl_stamped!(JointState, JointCommand, DriveStatus);
