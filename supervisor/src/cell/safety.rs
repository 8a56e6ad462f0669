//! What a safety stop is: its cause (the safety circuit's input that opened) and how far its
//! end has come (the cause gone, reset, resumed). Plain data; `devices` acts on it.

use sandcell_ipc::msg::IoInput;

/// What stops the cell through the safety circuit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SafetyCause {
    /// The emergency-stop chain opened.
    EmergencyStop,
    /// The guard door opened while the robot moved or touched the belt.
    DoorOpened,
    /// The air pressure switch opened.
    AirLost,
}

impl SafetyCause {
    /// The input that says the cause is gone.
    pub(super) fn input(self) -> IoInput {
        match self {
            Self::EmergencyStop => IoInput::EstopClosed,
            Self::DoorOpened => IoInput::DoorClosed,
            Self::AirLost => IoInput::AirOk,
        }
    }

    /// What happened, in words.
    pub(super) fn describe(self) -> &'static str {
        match self {
            Self::EmergencyStop => "emergency stop: the emergency-stop chain opened",
            Self::DoorOpened => "the guard door opened while the robot worked",
            Self::AirLost => "the air pressure was lost: the gripper may not hold the part",
        }
    }

    /// What the operator does about it.
    pub(super) fn remedy(self) -> &'static str {
        match self {
            Self::EmergencyStop => "release every emergency-stop button to close the chain",
            Self::DoorOpened => "close the guard door",
            Self::AirLost => "restore the air supply",
        }
    }
}

/// A safety stop under way, and how far its end has come.
#[derive(Debug, Clone)]
pub(super) struct SafetyLatch {
    pub(super) cause: SafetyCause,
    /// Reset once the cause was gone.
    pub(super) reset: bool,
    /// Resumed after the reset.
    pub(super) resumed: bool,
    /// What the stop waits for, in words (the cell state's fault line).
    pub(super) waiting: String,
}

impl SafetyLatch {
    /// A stop of `cause` just latched: not reset, not resumed.
    pub(super) fn new(cause: SafetyCause) -> Self {
        Self { cause, reset: false, resumed: false, waiting: String::new() }
    }
}
