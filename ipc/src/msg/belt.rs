//! The sanding belt's motor behind its frequency converter (CELL.md §8): run and stop, a
//! speed set-point in hertz, fault reset; the converter's feedback.
//!
//! The belt's surface speed is proportional to the motor frequency (CELL.md: 10 m/s at 50 Hz);
//! the ratio belongs to the cell's geometry, not to this contract.

use iceoryx2::prelude::ZeroCopySend;

use super::{Stamp, codes::wire_enum, impl_stamped};

/// Bit flags of [`BeltState::flags`].
pub mod belt_flags {
    /// The converter drives the motor (a run command is active and no fault stopped it).
    pub const RUNNING: u32 = 1 << 0;
    /// The output frequency has reached the set-point (within the converter's band).
    pub const AT_SPEED: u32 = 1 << 1;
    /// The converter has tripped; `fault_code` says why, and it runs again only after a fault
    /// reset.
    pub const FAULT: u32 = 1 << 2;
    /// The converter's driver has no reply from it: the other fields are the last ones read,
    /// and nothing is known of the motor now.
    pub const NO_REPLY: u32 = 1 << 3;
}

/// The converter's feedback, published by its driver (real or simulated) at least every 10 ms
/// and at once when a flag or the fault code changes. `stamp.cell_time_ns` is the cell time of
/// the state; a hardware converter's driver stamps its own clock (`CLOCK_MONOTONIC`) in either
/// clock mode, since a real converter does not step with the simulator.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/BeltState")]
pub struct BeltState {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// The frequency set-point, Hz.
    pub setpoint_hz: f64,
    /// The output frequency now (ramping up, coasting down), Hz.
    pub frequency_hz: f64,
    /// The converter's fault code (its own numbering; 0: none).
    pub fault_code: u32,
    /// [`belt_flags`] bits.
    pub flags: u32,
}

impl_stamped!(BeltState);

impl BeltState {
    /// True while the converter drives the motor.
    pub fn running(&self) -> bool {
        self.flags & belt_flags::RUNNING != 0
    }

    /// True once the output frequency has reached the set-point.
    pub fn at_speed(&self) -> bool {
        self.flags & belt_flags::AT_SPEED != 0
    }

    /// True while the driver has no reply from the converter (its state is the last read).
    pub fn no_reply(&self) -> bool {
        self.flags & belt_flags::NO_REPLY != 0
    }

    /// The fault code while the converter has tripped.
    pub fn fault(&self) -> Option<u32> {
        (self.flags & belt_flags::FAULT != 0).then_some(self.fault_code)
    }

    /// The state in words: `running at speed, 50.0 Hz (set 50.0 Hz)`, `stopped, 12.3 Hz
    /// (set 50.0 Hz)`, `fault 7, 0.0 Hz (set 50.0 Hz)`.
    pub fn describe(&self) -> String {
        format!("{} (set {:.1} Hz)", self.status(), self.setpoint_hz)
    }

    /// The state in words without the set-point: `running up, 12.3 Hz`.
    pub fn status(&self) -> String {
        let what = match (self.fault(), self.running(), self.at_speed()) {
            (Some(code), ..) => format!("fault {code}"),
            (None, true, true) => "running at speed".to_owned(),
            (None, true, false) => "running up".to_owned(),
            (None, false, _) => "stopped".to_owned(),
        };
        let link = if self.no_reply() { " (no reply: last state read)" } else { "" };
        format!("{what}, {:.1} Hz{link}", self.frequency_hz)
    }
}

wire_enum! {
    /// What the converter's driver is asked to do.
    pub enum BeltOp {
        /// Run the motor at the set-point (ramping up).
        Run = 0 => "run",
        /// Stop the motor (it coasts down).
        Stop = 1 => "stop",
        /// Change the set-point to `setpoint_hz` (while running, the converter ramps to it).
        SetSpeed = 2 => "set_speed",
        /// Clear a fault; the motor stays stopped until the next run command.
        ResetFault = 3 => "reset_fault",
    }
}

/// A request to the converter's driver; the reply is a [`super::DeviceReply`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/BeltRequest")]
pub struct BeltRequest {
    /// Chosen by the caller.
    pub request_id: u64,
    /// For `SetSpeed`: the set-point, Hz.
    pub setpoint_hz: f64,
    /// [`BeltOp`] code.
    pub op: u32,
    /// Always 0.
    pub reserved: u32,
}

impl BeltRequest {
    /// The operation of a valid request (a set-point finite and within `0..=max_hz`), or what
    /// is wrong with it in words. Every converter driver checks its requests with this.
    pub fn checked(&self, max_hz: f64) -> Result<BeltOp, String> {
        let op = BeltOp::from_code(self.op)
            .ok_or_else(|| format!("unknown belt operation code {}", self.op))?;
        if op == BeltOp::SetSpeed && !(self.setpoint_hz.is_finite() && self.setpoint_hz >= 0.0) {
            return Err(format!("belt set-point {} Hz: give 0 Hz or more", self.setpoint_hz));
        }
        if op == BeltOp::SetSpeed && self.setpoint_hz > max_hz {
            return Err(format!(
                "belt set-point {} Hz is above the converter's maximum of {max_hz} Hz",
                self.setpoint_hz
            ));
        }
        Ok(op)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_are_checked_and_states_described() {
        let run = BeltRequest { op: BeltOp::Run.code(), ..BeltRequest::default() };
        assert_eq!(run.checked(60.0), Ok(BeltOp::Run));
        let fast = BeltRequest {
            op: BeltOp::SetSpeed.code(),
            setpoint_hz: 80.0,
            ..BeltRequest::default()
        };
        assert!(fast.checked(60.0).unwrap_err().contains("maximum of 60 Hz"));
        let nan = BeltRequest { setpoint_hz: f64::NAN, ..fast };
        assert!(nan.checked(60.0).unwrap_err().contains("NaN"));
        assert!(BeltRequest { op: 42, ..run }.checked(60.0).unwrap_err().contains("42"));
        let state = BeltState {
            setpoint_hz: 50.0,
            frequency_hz: 50.0,
            flags: belt_flags::RUNNING | belt_flags::AT_SPEED,
            ..BeltState::default()
        };
        assert_eq!(state.describe(), "running at speed, 50.0 Hz (set 50.0 Hz)");
        let tripped = BeltState { flags: belt_flags::FAULT, fault_code: 7, ..state };
        assert_eq!(tripped.fault(), Some(7));
        assert!(tripped.describe().starts_with("fault 7"));
    }
}
