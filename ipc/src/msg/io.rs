//! The cell's digital I/O module (CELL.md §8): the valves and sensors of the gripper and the
//! back plate, the safety circuit's inputs and the operator panel.
//!
//! Inputs and outputs travel as bit sets, one bit per signal, the bit number being the
//! signal's wire code ([`IoInput::bit`], [`IoOutput::bit`]); a bit this build does not know is
//! ignored by readers. Which channel of a real module carries which signal is the driver's
//! configuration, not the contract's.

use iceoryx2::prelude::ZeroCopySend;

use super::{Stamp, codes::wire_enum, impl_stamped};

wire_enum! {
    /// A digital output of the I/O module.
    pub enum IoOutput {
        /// The gripper cylinder's close valve (one coil of a 5/2 double-solenoid valve).
        GripperClose = 0 => "gripper_close",
        /// The gripper cylinder's open valve (the valve's other coil).
        GripperOpen = 1 => "gripper_open",
        /// The back plate's valve: set extends the plate behind the belt, clear retracts it.
        BackPlateExtend = 2 => "back_plate_extend",
        /// The operator panel's cycle-running lamp.
        CycleLamp = 3 => "cycle_lamp",
    }
}

wire_enum! {
    /// A digital input of the I/O module.
    pub enum IoInput {
        /// The gripper cylinder's closed end position (with a part held, the fingers stop on
        /// the part and the sensor still reports closed: the cylinder's stroke is set so).
        GripperClosed = 0 => "gripper_closed",
        /// The gripper cylinder's open end position.
        GripperOpen = 1 => "gripper_open",
        /// A part sits at the docking position (a sensor at the dock, in or out of the gripper).
        PartPresent = 2 => "part_present",
        /// The back plate's extended end position.
        BackPlateExtended = 3 => "back_plate_extended",
        /// The air pressure switch: the supply is above its minimum.
        AirOk = 4 => "air_ok",
        /// The emergency-stop chain is closed (every emergency-stop button released). Open, the
        /// safety circuit has cut the drives' torque (safe torque off).
        EstopClosed = 5 => "estop_closed",
        /// The guard door is closed.
        DoorClosed = 6 => "door_closed",
        /// The operator panel's cycle start button is pressed.
        CycleStart = 7 => "cycle_start",
        /// The operator panel's reset button is pressed.
        Reset = 8 => "reset",
    }
}

impl IoInput {
    /// The input's bit in [`IoState::inputs`].
    pub const fn bit(self) -> u32 {
        1 << self.code()
    }
}

impl IoOutput {
    /// The output's bit in [`IoState::outputs`] and in a request's `mask` and `values`.
    pub const fn bit(self) -> u32 {
        1 << self.code()
    }
}

wire_enum! {
    /// The I/O driver's link to its module.
    pub enum IoLink {
        /// The inputs are fresh: the module answered within its cycle.
        Ok = 0 => "ok",
        /// The module did not answer: the inputs are the last ones read, the outputs unknown.
        NoReply = 1 => "no_reply",
    }
}

/// The I/O module's inputs and outputs, published by its driver (real or simulated) at least
/// every 10 ms and at once when an input or output changes. `stamp.cell_time_ns` is the cell
/// time of the state; a hardware module's driver stamps its own clock (`CLOCK_MONOTONIC`) in
/// either clock mode, since a real module does not step with the simulator.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("sandcell/IoState")]
pub struct IoState {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// [`IoInput`] bits.
    pub inputs: u32,
    /// [`IoOutput`] bits, as the module drives them.
    pub outputs: u32,
    /// [`IoLink`] code.
    pub link: u32,
    /// Always 0.
    pub reserved: u32,
}

impl_stamped!(IoState);

impl IoState {
    /// True while `input` is set.
    pub fn input(&self, input: IoInput) -> bool {
        self.inputs & input.bit() != 0
    }

    /// True while `output` is set.
    pub fn output(&self, output: IoOutput) -> bool {
        self.outputs & output.bit() != 0
    }

    /// The decoded [`IoLink`]; `None` for an unknown code.
    pub fn link(&self) -> Option<IoLink> {
        IoLink::from_code(self.link)
    }

    /// The set inputs and outputs in words: `in: gripper_open part_present …; out: cycle_lamp`.
    pub fn describe(&self) -> String {
        let names = |set: Vec<&str>| if set.is_empty() { "-".to_owned() } else { set.join(" ") };
        let inputs = IoInput::ALL.iter().filter(|i| self.input(**i)).map(|i| i.name()).collect();
        let outputs = IoOutput::ALL.iter().filter(|o| self.output(**o)).map(|o| o.name()).collect();
        let link = match self.link() {
            Some(IoLink::Ok) => String::new(),
            Some(link) => format!(" (link: {link})"),
            None => format!(" (link code {})", self.link),
        };
        format!("in: {}; out: {}{link}", names(inputs), names(outputs))
    }
}

wire_enum! {
    /// What the I/O driver is asked to do.
    pub enum IoOp {
        /// Set the outputs of `mask` to their bits in `values`; the others keep theirs. Both
        /// gripper valves set at once is refused (the cylinder would be driven both ways).
        SetOutputs = 0 => "set_outputs",
    }
}

/// A request to the I/O driver; the reply is a [`super::DeviceReply`], sent once the module
/// drives the outputs (the state published before it shows them).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("sandcell/IoRequest")]
pub struct IoRequest {
    /// Chosen by the caller.
    pub request_id: u64,
    /// [`IoOp`] code.
    pub op: u32,
    /// [`IoOutput`] bits to change.
    pub mask: u32,
    /// The new value of each bit of `mask`.
    pub values: u32,
    /// Always 0.
    pub reserved: u32,
}

impl IoRequest {
    /// A request setting each output of `outputs` to its value.
    pub fn set(request_id: u64, outputs: &[(IoOutput, bool)]) -> Self {
        let mut request = Self { request_id, op: IoOp::SetOutputs.code(), ..Self::default() };
        for (output, on) in outputs {
            request.mask |= output.bit();
            if *on {
                request.values |= output.bit();
            }
        }
        request
    }

    /// The outputs `current` becomes, or what is wrong with the request in words. Every I/O
    /// driver (simulated, real) checks its requests with this.
    pub fn apply_to(&self, current: u32) -> Result<u32, String> {
        if IoOp::from_code(self.op) != Some(IoOp::SetOutputs) {
            return Err(format!("unknown I/O operation code {}", self.op));
        }
        let known = IoOutput::ALL.iter().fold(0, |bits, o| bits | o.bit());
        if self.mask & !known != 0 {
            return Err(format!(
                "output bits {:#x} are not outputs of the I/O module (known: {:#x})",
                self.mask & !known,
                known
            ));
        }
        let next = (current & !self.mask) | (self.values & self.mask);
        let both = IoOutput::GripperClose.bit() | IoOutput::GripperOpen.bit();
        if next & both == both {
            return Err("gripper_close and gripper_open both set: the cylinder would be driven \
                        both ways; clear one in the same request"
                .to_owned());
        }
        Ok(next)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_request_changes_only_its_mask_and_refuses_both_gripper_valves() {
        let lamp = IoOutput::CycleLamp.bit();
        let request = IoRequest::set(1, &[(IoOutput::GripperClose, true)]);
        assert_eq!(request.apply_to(lamp), Ok(lamp | IoOutput::GripperClose.bit()));
        let both = IoRequest::set(2, &[(IoOutput::GripperOpen, true)]);
        let error = both.apply_to(IoOutput::GripperClose.bit()).unwrap_err();
        assert!(error.contains("both"), "{error}");
        let swap =
            IoRequest::set(3, &[(IoOutput::GripperOpen, true), (IoOutput::GripperClose, false)]);
        assert_eq!(swap.apply_to(IoOutput::GripperClose.bit()), Ok(IoOutput::GripperOpen.bit()));
        let unknown = IoRequest { mask: 1 << 20, ..IoRequest::set(4, &[]) };
        assert!(unknown.apply_to(0).unwrap_err().contains("not outputs"));
        let op = IoRequest { op: 9, ..IoRequest::set(5, &[]) };
        assert!(op.apply_to(0).unwrap_err().contains("operation code 9"));
    }

    #[test]
    fn a_state_names_its_set_signals() {
        let state = IoState {
            inputs: IoInput::AirOk.bit() | IoInput::EstopClosed.bit(),
            outputs: IoOutput::CycleLamp.bit(),
            ..IoState::default()
        };
        assert!(state.input(IoInput::AirOk) && !state.input(IoInput::DoorClosed));
        assert_eq!(state.describe(), "in: air_ok estop_closed; out: cycle_lamp");
        let stale = IoState { link: IoLink::NoReply.code(), ..IoState::default() };
        assert_eq!(stale.describe(), "in: -; out: - (link: no_reply)");
    }
}
