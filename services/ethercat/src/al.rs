//! The EtherCAT state machine of a SubDevice (the AL state) and the status codes of a
//! refused change (ETG.1000.6 §6.4).

/// The states of the EtherCAT state machine (AL state).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum AlState {
    /// INIT.
    Init = 1,
    /// PRE-OP: mailbox communication.
    PreOp = 2,
    /// BOOT (not offered).
    Boot = 3,
    /// SAFE-OP: inputs valid, outputs in their safe state.
    SafeOp = 4,
    /// OP: inputs and outputs valid.
    Op = 8,
}

impl AlState {
    /// The state of an AL control or status code (its low 4 bits).
    pub fn from_code(code: u8) -> Option<Self> {
        match code & 0x0F {
            1 => Some(Self::Init),
            2 => Some(Self::PreOp),
            3 => Some(Self::Boot),
            4 => Some(Self::SafeOp),
            8 => Some(Self::Op),
            _ => None,
        }
    }

    /// The state's name as EtherCAT tools print it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Init => "INIT",
            Self::PreOp => "PRE-OP",
            Self::Boot => "BOOT",
            Self::SafeOp => "SAFE-OP",
            Self::Op => "OP",
        }
    }

    /// The state's place in the order INIT < PRE-OP (and BOOT) < SAFE-OP < OP.
    pub fn rank(self) -> u8 {
        match self {
            Self::Init => 1,
            Self::PreOp | Self::Boot => 2,
            Self::SafeOp => 3,
            Self::Op => 4,
        }
    }
}

/// An AL status code (ETG.1000.6 Table 11).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AlStatusCode(pub u16);

impl AlStatusCode {
    pub const NO_ERROR: Self = Self(0x0000);
    pub const INVALID_STATE_CHANGE: Self = Self(0x0011);
    pub const UNKNOWN_STATE: Self = Self(0x0012);
    pub const BOOTSTRAP_NOT_SUPPORTED: Self = Self(0x0013);
    pub const INVALID_MAILBOX_CONFIGURATION: Self = Self(0x0016);
    pub const SYNC_MANAGER_WATCHDOG: Self = Self(0x001B);
    pub const INVALID_OUTPUT_CONFIGURATION: Self = Self(0x001D);
    pub const INVALID_INPUT_CONFIGURATION: Self = Self(0x001E);

    /// What the code means.
    pub fn describe(self) -> &'static str {
        match self.0 {
            0x0000 => "no error",
            0x0011 => "invalid requested state change",
            0x0012 => "unknown requested state",
            0x0013 => "bootstrap not supported",
            0x0016 => "invalid mailbox configuration",
            0x001B => "sync manager watchdog",
            0x001D => "invalid output configuration",
            0x001E => "invalid input configuration",
            _ => "unknown AL status code",
        }
    }
}
