//! Heartbeats: every process of the cell proves from its main loop that it is alive.

use iceoryx2::prelude::ZeroCopySend;

use super::{MessageText, ShortText, Stamp, codes::wire_enum, impl_stamped};

wire_enum! {
    /// What a service says of itself.
    pub enum ServiceState {
        /// Setting up ports and devices.
        Starting = 0 => "starting",
        /// Ready for commands.
        Ready = 1 => "ready",
        /// Working on a command.
        Busy = 2 => "busy",
        /// Working, but something is wrong (see `fault`): missed ticks, a silent sensor.
        Degraded = 3 => "degraded",
        /// Shutting down cleanly.
        Stopping = 4 => "stopping",
    }
}

/// One heartbeat, sent from the service's main loop at least every 100 ms, so that a hung loop
/// stops the heartbeats (the supervisor's hang detection).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/Heartbeat")]
pub struct Heartbeat {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// Loop iterations or control ticks since start.
    pub ticks: u64,
    /// Ticks that missed their deadline since start.
    pub deadline_misses: u64,
    /// Longest tick compute time since the previous heartbeat, ns (a device driver: its
    /// longest exchange with the device).
    pub max_tick_ns: u64,
    /// Mean tick compute time since the previous heartbeat, ns (0: no tick since).
    pub mean_tick_ns: u64,
    /// The service's name as in the cell config.
    pub service: ShortText,
    /// Operating-system process id.
    pub pid: u32,
    /// [`ServiceState`] code.
    pub state: u32,
    /// Why the service is degraded; empty otherwise.
    pub fault: MessageText,
    /// The latest any wake-up of its loop came against its deadline since start, ns (0 for a
    /// loop without deadlines): how long the host kept it off the CPU at worst.
    pub max_late_ns: u64,
    /// Times the simulator slipped cell time over a stall of its own since start (each a
    /// wake-up late by a tick or more, which the simulated hardware could not have run in
    /// either); 0 for every other service.
    pub slips: u64,
    /// Cell time those slips left out, ns.
    pub slipped_ns: u64,
}

impl Heartbeat {
    /// The decoded [`ServiceState`]; `None` for an unknown code.
    pub fn state(&self) -> Option<ServiceState> {
        ServiceState::from_code(self.state)
    }
}

impl_stamped!(Heartbeat);
