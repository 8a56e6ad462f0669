//! The CiA 402 drive profile as a servo drive speaks it over CoE (IEC 61800-7-201): the
//! objects a MainDevice maps, the statusword's states and the controlword's commands. Both
//! the emulated drives and the driver use these, so the two agree by construction only on
//! names; the values are the profile's.

/// Object indices of the communication area and the drive profile.
pub mod index {
    /// Device type (u32): profile 402 in the low word, drive kind in the high word.
    pub const DEVICE_TYPE: u16 = 0x1000;
    /// Error register (u8).
    pub const ERROR_REGISTER: u16 = 0x1001;
    /// Manufacturer device name (visible string).
    pub const DEVICE_NAME: u16 = 0x1008;
    /// Identity: 1 vendor id, 2 product code, 3 revision, 4 serial number (u32 each).
    pub const IDENTITY: u16 = 0x1018;
    /// The receive PDO's mapping (outputs of the MainDevice).
    pub const RXPDO_MAPPING: u16 = 0x1600;
    /// The transmit PDO's mapping (inputs of the MainDevice).
    pub const TXPDO_MAPPING: u16 = 0x1A00;
    /// Sync manager communication types (u8 per sync manager).
    pub const SM_TYPES: u16 = 0x1C00;
    /// The PDOs assigned to sync manager 2 (outputs).
    pub const SM2_ASSIGN: u16 = 0x1C12;
    /// The PDOs assigned to sync manager 3 (inputs).
    pub const SM3_ASSIGN: u16 = 0x1C13;
    /// Sync manager 2 parameters: 1 synchronisation type (u16), 2 cycle time (u32, ns).
    pub const SM2_PARAMETERS: u16 = 0x1C32;
    /// Sync manager 3 parameters.
    pub const SM3_PARAMETERS: u16 = 0x1C33;
    /// Error code (u16) of the drive's last fault.
    pub const ERROR_CODE: u16 = 0x603F;
    /// Controlword (u16).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (u16).
    pub const STATUSWORD: u16 = 0x6041;
    /// Quick stop option code (i16).
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Modes of operation (i8).
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display (i8).
    pub const MODES_DISPLAY: u16 = 0x6061;
    /// Position actual value (i32, encoder counts).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Velocity actual value (i32, counts per second).
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Target torque (i16, per mille of the rated torque).
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Max torque (u16, per mille of the rated torque).
    pub const MAX_TORQUE: u16 = 0x6072;
    /// Motor rated torque (u32, mN·m).
    pub const RATED_TORQUE: u16 = 0x6076;
    /// Torque actual value (i16, per mille of the rated torque).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Supported drive modes (u32, one bit per mode).
    pub const SUPPORTED_MODES: u16 = 0x6502;
}

/// Device type of a servo drive of the CiA 402 profile.
pub const DEVICE_TYPE_SERVO: u32 = 0x0002_0192;

/// Modes of operation (0x6060) the cell uses: cyclic synchronous torque.
pub const MODE_CST: i8 = 10;

/// Supported drive modes (0x6502) bit of cyclic synchronous torque.
pub const SUPPORTS_CST: u32 = 1 << 9;

/// Error codes (0x603F) the drives report (CiA 301 / 402 error code classes).
pub mod error_code {
    /// Continuous over-current (the device side of the motor).
    pub const OVER_CURRENT: u16 = 0x2310;
    /// Life guard or heartbeat error: the MainDevice's process data stopped (sync manager
    /// watchdog).
    pub const COMMUNICATION_LOST: u16 = 0x8130;
    /// Device specific (the emulated drives'): the safe torque off input is open, the power
    /// stage cannot be on. A real drive reports this with its maker's own code.
    pub const SAFE_TORQUE_OFF: u16 = 0xFF10;

    /// An error code in words: the codes above and a few common ones of CiA 402, else its
    /// class (the upper bits, as CiA 301's emergency codes are grouped).
    pub fn describe(code: u16) -> &'static str {
        match code {
            0 => "no error",
            OVER_CURRENT => "continuous over-current",
            COMMUNICATION_LOST => "communication lost: the process data stopped",
            SAFE_TORQUE_OFF => "safe torque off",
            0x3210 => "DC link over-voltage",
            0x3220 => "DC link under-voltage",
            0x4310 => "drive over-temperature",
            0x7305 => "position encoder fault",
            0x8611 => "following error",
            _ => match code >> 12 {
                0x1 => "generic error",
                0x2 => "current",
                0x3 => "voltage",
                0x4 => "temperature",
                0x5 => "device hardware",
                0x6 => "device software",
                0x7 => "additional module",
                0x8 => "monitoring",
                0x9 => "external error",
                0xF => "device specific",
                _ => "unknown error class",
            },
        }
    }
}

/// Quick stop option code 2: stop on the quick stop ramp, then switch on disabled.
pub const QUICK_STOP_THEN_DISABLED: i16 = 2;

/// Statusword bits.
pub mod status {
    /// Ready to switch on.
    pub const READY_TO_SWITCH_ON: u16 = 1 << 0;
    /// Switched on.
    pub const SWITCHED_ON: u16 = 1 << 1;
    /// Operation enabled.
    pub const OPERATION_ENABLED: u16 = 1 << 2;
    /// Fault.
    pub const FAULT: u16 = 1 << 3;
    /// Voltage enabled.
    pub const VOLTAGE_ENABLED: u16 = 1 << 4;
    /// Quick stop: 0 while a quick stop is active.
    pub const QUICK_STOP: u16 = 1 << 5;
    /// Switch on disabled.
    pub const SWITCH_ON_DISABLED: u16 = 1 << 6;
    /// Warning.
    pub const WARNING: u16 = 1 << 7;
    /// Remote: the drive follows the controlword.
    pub const REMOTE: u16 = 1 << 9;
    /// Internal limit active (the torque is limited).
    pub const INTERNAL_LIMIT: u16 = 1 << 11;
    /// In cyclic synchronous modes: the drive follows the target value.
    pub const FOLLOWS_TARGET: u16 = 1 << 12;
}

/// Controlword bits.
pub mod control {
    /// Switch on.
    pub const SWITCH_ON: u16 = 1 << 0;
    /// Enable voltage.
    pub const ENABLE_VOLTAGE: u16 = 1 << 1;
    /// Quick stop: 0 asks for a quick stop.
    pub const QUICK_STOP: u16 = 1 << 2;
    /// Enable operation.
    pub const ENABLE_OPERATION: u16 = 1 << 3;
    /// Fault reset, on its rising edge.
    pub const FAULT_RESET: u16 = 1 << 7;
}

/// The states of the drive's power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DriveState {
    /// Not ready to switch on (the drive's own start-up).
    NotReadyToSwitchOn,
    /// Switch on disabled: no power to the motor, the brake closed.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on: power stage on, no torque.
    SwitchedOn,
    /// Operation enabled: the drive follows its target.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl DriveState {
    /// The state a statusword shows; `None` for a pattern no state has.
    pub fn from_statusword(word: u16) -> Option<Self> {
        match (word & 0x4F, word & 0x6F) {
            (0x00, _) => Some(Self::NotReadyToSwitchOn),
            (0x40, _) => Some(Self::SwitchOnDisabled),
            (0x0F, _) => Some(Self::FaultReactionActive),
            (0x08, _) => Some(Self::Fault),
            (_, 0x21) => Some(Self::ReadyToSwitchOn),
            (_, 0x23) => Some(Self::SwitchedOn),
            (_, 0x27) => Some(Self::OperationEnabled),
            (_, 0x07) => Some(Self::QuickStopActive),
            _ => None,
        }
    }

    /// The state bits of the statusword in this state (the profile's patterns, with
    /// voltage enabled wherever the power stage is on).
    pub fn statusword_bits(self) -> u16 {
        use status::*;
        match self {
            Self::NotReadyToSwitchOn => 0,
            Self::SwitchOnDisabled => SWITCH_ON_DISABLED,
            Self::ReadyToSwitchOn => QUICK_STOP | READY_TO_SWITCH_ON,
            Self::SwitchedOn => QUICK_STOP | VOLTAGE_ENABLED | READY_TO_SWITCH_ON | SWITCHED_ON,
            Self::OperationEnabled => {
                QUICK_STOP | VOLTAGE_ENABLED | READY_TO_SWITCH_ON | SWITCHED_ON | OPERATION_ENABLED
            }
            Self::QuickStopActive => {
                VOLTAGE_ENABLED | READY_TO_SWITCH_ON | SWITCHED_ON | OPERATION_ENABLED
            }
            Self::FaultReactionActive => {
                VOLTAGE_ENABLED | READY_TO_SWITCH_ON | SWITCHED_ON | OPERATION_ENABLED | FAULT
            }
            Self::Fault => FAULT,
        }
    }

    /// The state's name as the profile writes it.
    pub fn name(self) -> &'static str {
        match self {
            Self::NotReadyToSwitchOn => "not ready to switch on",
            Self::SwitchOnDisabled => "switch on disabled",
            Self::ReadyToSwitchOn => "ready to switch on",
            Self::SwitchedOn => "switched on",
            Self::OperationEnabled => "operation enabled",
            Self::QuickStopActive => "quick stop active",
            Self::FaultReactionActive => "fault reaction active",
            Self::Fault => "fault",
        }
    }
}

/// A controlword command of the power state machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// Shutdown: to ready to switch on.
    Shutdown,
    /// Switch on: to switched on (also: disable operation).
    SwitchOn,
    /// Switch on and enable operation.
    EnableOperation,
    /// Disable voltage: to switch on disabled.
    DisableVoltage,
    /// Quick stop.
    QuickStop,
    /// Fault reset (its rising edge resets a fault).
    FaultReset,
}

impl Command {
    /// The controlword of the command.
    pub fn controlword(self) -> u16 {
        use control::*;
        match self {
            Self::Shutdown => ENABLE_VOLTAGE | QUICK_STOP,
            Self::SwitchOn => ENABLE_VOLTAGE | QUICK_STOP | SWITCH_ON,
            Self::EnableOperation => ENABLE_VOLTAGE | QUICK_STOP | SWITCH_ON | ENABLE_OPERATION,
            Self::DisableVoltage => 0,
            Self::QuickStop => ENABLE_VOLTAGE,
            Self::FaultReset => FAULT_RESET,
        }
    }

    /// The command a controlword gives, fault reset aside (an edge, not a level); `None`
    /// for a pattern no command has.
    pub fn from_controlword(word: u16) -> Option<Self> {
        if word & 0x82 == 0x00 {
            Some(Self::DisableVoltage)
        } else if word & 0x86 == 0x02 {
            Some(Self::QuickStop)
        } else if word & 0x87 == 0x06 {
            Some(Self::Shutdown)
        } else if word & 0x8F == 0x07 {
            Some(Self::SwitchOn)
        } else if word & 0x8F == 0x0F {
            Some(Self::EnableOperation)
        } else {
            None
        }
    }
}

/// The next state of the power state machine under `command` (no fault pending).
pub fn transition(state: DriveState, command: Command) -> DriveState {
    use Command as C;
    use DriveState as S;
    match (state, command) {
        (S::Fault, C::FaultReset) => S::SwitchOnDisabled,
        (S::Fault | S::FaultReactionActive | S::NotReadyToSwitchOn, _) => state,
        (_, C::DisableVoltage) => S::SwitchOnDisabled,
        (S::SwitchOnDisabled, C::Shutdown) => S::ReadyToSwitchOn,
        (S::ReadyToSwitchOn | S::SwitchedOn | S::OperationEnabled, C::Shutdown) => {
            S::ReadyToSwitchOn
        }
        (S::ReadyToSwitchOn | S::OperationEnabled, C::SwitchOn) => S::SwitchedOn,
        // Switch on and enable operation from ready to switch on: transitions 3 and 4 at once.
        (S::ReadyToSwitchOn | S::SwitchedOn, C::EnableOperation) => S::OperationEnabled,
        (S::OperationEnabled, C::QuickStop) => S::QuickStopActive,
        (S::ReadyToSwitchOn | S::SwitchedOn, C::QuickStop) => S::SwitchOnDisabled,
        (S::QuickStopActive, C::QuickStop) => S::QuickStopActive,
        (_, _) => state,
    }
}

/// How one axis's drive units relate to the joint's: encoder counts per metre or radian,
/// the motor's rated torque and the transmission to the joint.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct AxisScale {
    /// Encoder counts per metre (linear axis) or per radian (rotary axis) of the joint.
    pub counts_per_unit: f64,
    /// The motor's rated torque, N·m (0x6076 holds it in mN·m).
    pub rated_torque_nm: f64,
    /// Joint effort per motor torque: N per N·m through a ball screw (2π / lead × gear),
    /// N·m per N·m through a gear (its ratio).
    pub effort_per_motor_torque: f64,
}

impl AxisScale {
    /// The joint effort (N or N·m) of a torque in per mille of the rated torque.
    pub fn effort(&self, per_mille: i16) -> f64 {
        f64::from(per_mille) / 1000.0 * self.rated_torque_nm * self.effort_per_motor_torque
    }

    /// The per-mille torque (rounded, saturated to i16) of a joint effort.
    pub fn per_mille(&self, effort: f64) -> i16 {
        let per_mille = effort / (self.rated_torque_nm * self.effort_per_motor_torque) * 1000.0;
        per_mille.round().clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }

    /// Encoder counts (rounded, wrapping as a drive's 32-bit position does) of a position.
    pub fn counts(&self, position: f64) -> i32 {
        ((position * self.counts_per_unit).round() as i64) as i32
    }

    /// The position of encoder counts.
    pub fn position(&self, counts: i32) -> f64 {
        f64::from(counts) / self.counts_per_unit
    }

    /// The joint velocity of counts per second.
    pub fn velocity(&self, counts_per_s: i32) -> f64 {
        f64::from(counts_per_s) / self.counts_per_unit
    }

    /// Counts per second (rounded, saturated) of a joint velocity.
    pub fn counts_per_s(&self, velocity: f64) -> i32 {
        (velocity * self.counts_per_unit).round().clamp(f64::from(i32::MIN), f64::from(i32::MAX))
            as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_state_reads_back_from_its_statusword() {
        use DriveState::*;
        for state in [
            NotReadyToSwitchOn,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReactionActive,
            Fault,
        ] {
            let word = state.statusword_bits() | status::REMOTE | status::WARNING;
            assert_eq!(DriveState::from_statusword(word), Some(state), "{word:#06x}");
        }
    }

    #[test]
    fn every_command_reads_back_from_its_controlword() {
        use Command::*;
        for command in [Shutdown, SwitchOn, EnableOperation, DisableVoltage, QuickStop] {
            assert_eq!(Command::from_controlword(command.controlword()), Some(command));
        }
    }

    #[test]
    fn the_start_up_walk_reaches_operation_enabled_and_a_fault_needs_a_reset() {
        use Command::*;
        use DriveState::*;
        let mut state = SwitchOnDisabled;
        for command in [Shutdown, SwitchOn, EnableOperation] {
            state = transition(state, command);
        }
        assert_eq!(state, OperationEnabled);
        assert_eq!(transition(state, QuickStop), QuickStopActive);
        assert_eq!(transition(Fault, EnableOperation), Fault);
        assert_eq!(transition(Fault, FaultReset), SwitchOnDisabled);
    }

    #[test]
    fn axis_units_round_trip_within_one_count_and_one_per_mille() {
        let axis = AxisScale {
            counts_per_unit: 1e6,
            rated_torque_nm: 1.27,
            effort_per_motor_torque: 314.16,
        };
        assert_eq!(axis.counts(0.123_456_4), 123_456);
        assert!((axis.position(axis.counts(-0.5)) + 0.5).abs() < 1e-6);
        let effort = 200.0;
        let back = axis.effort(axis.per_mille(effort));
        assert!((back - effort).abs() <= axis.effort(1) / 2.0 + 1e-9, "{back}");
        assert_eq!(axis.per_mille(1e9), i16::MAX);
    }
}
