//! One axis as the driver sees it: its process data (the PDO mapping the driver configures),
//! and the controlword that moves its drive, one transition per cycle, towards what the
//! driver wants of it.

use crate::cia402::{Command, DriveState, MODE_CST, control, index as obj};
use crate::emulator::od::Mapped;

/// The receive PDO the driver maps (outputs): controlword, target torque, modes of
/// operation, 8 bits of padding.
pub const RX_MAPPING: [Mapped; 4] = [
    Mapped { index: obj::CONTROLWORD, sub: 0, bits: 16 },
    Mapped { index: obj::TARGET_TORQUE, sub: 0, bits: 16 },
    Mapped { index: obj::MODES_OF_OPERATION, sub: 0, bits: 8 },
    Mapped { index: 0, sub: 0, bits: 8 },
];

/// The transmit PDO the driver maps (inputs): statusword, position, velocity, torque, error
/// code.
pub const TX_MAPPING: [Mapped; 5] = [
    Mapped { index: obj::STATUSWORD, sub: 0, bits: 16 },
    Mapped { index: obj::POSITION_ACTUAL, sub: 0, bits: 32 },
    Mapped { index: obj::VELOCITY_ACTUAL, sub: 0, bits: 32 },
    Mapped { index: obj::TORQUE_ACTUAL, sub: 0, bits: 16 },
    Mapped { index: obj::ERROR_CODE, sub: 0, bits: 16 },
];

/// Bytes of one axis's outputs and inputs.
pub const OUTPUT_BYTES: usize = 6;
pub const INPUT_BYTES: usize = 14;

/// One cycle's outputs of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Outputs {
    /// Controlword.
    pub controlword: u16,
    /// Target torque, per mille of the rated torque.
    pub target_torque: i16,
}

impl Outputs {
    /// The outputs' bytes in the driver's mapping.
    pub fn pack(&self, buffer: &mut [u8]) {
        if buffer.len() < OUTPUT_BYTES {
            return;
        }
        buffer[0..2].copy_from_slice(&self.controlword.to_le_bytes());
        buffer[2..4].copy_from_slice(&self.target_torque.to_le_bytes());
        buffer[4] = MODE_CST as u8;
        buffer[5] = 0;
    }
}

/// One cycle's inputs of an axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inputs {
    /// Statusword.
    pub statusword: u16,
    /// Position actual value, counts.
    pub position: i32,
    /// Velocity actual value, counts per second.
    pub velocity: i32,
    /// Torque actual value, per mille.
    pub torque: i16,
    /// Error code (0x603F).
    pub error_code: u16,
}

impl Inputs {
    /// The inputs of the driver's mapping; `None` for a buffer too short.
    pub fn unpack(buffer: &[u8]) -> Option<Self> {
        let b = buffer.get(..INPUT_BYTES)?;
        Some(Self {
            statusword: u16::from_le_bytes([b[0], b[1]]),
            position: i32::from_le_bytes([b[2], b[3], b[4], b[5]]),
            velocity: i32::from_le_bytes([b[6], b[7], b[8], b[9]]),
            torque: i16::from_le_bytes([b[10], b[11]]),
            error_code: u16::from_le_bytes([b[12], b[13]]),
        })
    }

    /// The drive's state.
    pub fn state(&self) -> Option<DriveState> {
        DriveState::from_statusword(self.statusword)
    }
}

/// What the driver wants of a drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Intent {
    /// Drive the joint: operation enabled.
    Drive,
    /// Hold it on the brake, the power stage on: switched on.
    Hold,
    /// Stop it at once: quick stop (then switch on disabled).
    QuickStop,
}

/// The controlword that takes a drive in `state` one transition towards `intent`. A fault is
/// reset only when `reset` is set, by a rising edge of the fault reset bit (`last` is the
/// controlword sent the cycle before).
pub fn controlword(state: Option<DriveState>, intent: Intent, reset: bool, last: u16) -> u16 {
    use DriveState as S;
    let Some(state) = state else { return Command::DisableVoltage.controlword() };
    match (state, intent) {
        (S::Fault, _) if reset && last & control::FAULT_RESET == 0 => {
            Command::FaultReset.controlword()
        }
        (S::Fault | S::FaultReactionActive | S::NotReadyToSwitchOn, _) => 0,
        (S::OperationEnabled, Intent::QuickStop) => Command::QuickStop.controlword(),
        (_, Intent::QuickStop) => Command::DisableVoltage.controlword(),
        (S::QuickStopActive, _) => Command::DisableVoltage.controlword(),
        (S::SwitchOnDisabled, _) => Command::Shutdown.controlword(),
        (S::ReadyToSwitchOn, _) => Command::SwitchOn.controlword(),
        (S::SwitchedOn, Intent::Drive) | (S::OperationEnabled, Intent::Drive) => {
            Command::EnableOperation.controlword()
        }
        (S::SwitchedOn | S::OperationEnabled, Intent::Hold) => Command::SwitchOn.controlword(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::transition;

    /// A drive's state machine answering the controlwords (as the emulated drive's does).
    fn walk(from: DriveState, intent: Intent, reset: bool, cycles: usize) -> Vec<DriveState> {
        let (mut state, mut last, mut seen) = (from, 0u16, vec![from]);
        for _ in 0..cycles {
            let word = controlword(Some(state), intent, reset, last);
            let reset_edge = word & control::FAULT_RESET != 0 && last & control::FAULT_RESET == 0;
            state = match state {
                DriveState::Fault if reset_edge => transition(state, Command::FaultReset),
                // Quick stop option code 2: stopped, then switch on disabled.
                DriveState::QuickStopActive => DriveState::SwitchOnDisabled,
                _ => Command::from_controlword(word).map_or(state, |c| transition(state, c)),
            };
            last = word;
            seen.push(state);
        }
        seen
    }

    #[test]
    fn a_faulted_drive_is_reset_and_enabled_one_transition_per_cycle() {
        use DriveState::*;
        let seen = walk(Fault, Intent::Drive, true, 5);
        assert_eq!(
            seen,
            [
                Fault,
                SwitchOnDisabled,
                ReadyToSwitchOn,
                SwitchedOn,
                OperationEnabled,
                OperationEnabled
            ]
        );
        assert_eq!(walk(Fault, Intent::Drive, false, 3), [Fault; 4], "no reset unless asked");
        assert_eq!(
            walk(OperationEnabled, Intent::Hold, false, 2),
            [OperationEnabled, SwitchedOn, SwitchedOn]
        );
        assert_eq!(
            walk(OperationEnabled, Intent::QuickStop, false, 3),
            [OperationEnabled, QuickStopActive, SwitchOnDisabled, SwitchOnDisabled]
        );
    }

    #[test]
    fn the_process_data_round_trips() {
        let mut out = [0u8; OUTPUT_BYTES];
        Outputs { controlword: 0x0F, target_torque: -250 }.pack(&mut out);
        assert_eq!(out, [0x0F, 0, 0x06, 0xFF, 10, 0]);
        let mut input = [0u8; INPUT_BYTES];
        input[0..2].copy_from_slice(&0x0237u16.to_le_bytes());
        input[2..6].copy_from_slice(&(-5i32).to_le_bytes());
        input[12..14].copy_from_slice(&0x2310u16.to_le_bytes());
        let inputs = Inputs::unpack(&input).unwrap();
        assert_eq!((inputs.position, inputs.error_code), (-5, 0x2310));
        assert_eq!(inputs.state(), Some(DriveState::OperationEnabled));
        assert_eq!(Inputs::unpack(&input[..13]), None);
    }
}
