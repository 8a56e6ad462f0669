//! The heartbeat every process sends from its main loop.

use core::time::Duration;

use crate::clock::mono_now_ns;
use crate::msg::{Heartbeat, MessageText, ServiceState, ShortText};
use crate::port::{CellNode, OpenError, SendError, Sender};
use crate::services::HEARTBEAT;

/// How often a heartbeat is sent.
pub const HEARTBEAT_PERIOD: Duration = Duration::from_millis(100);

/// Collects a process's loop statistics and sends them as heartbeats.
///
/// Call [`beat_if_due`](HeartbeatSender::beat_if_due) from the main loop, never from a helper
/// thread: a heartbeat must prove that the loop itself still runs.
#[derive(Debug)]
pub struct HeartbeatSender {
    sender: Sender<Heartbeat>,
    service: ShortText,
    pid: u32,
    state: ServiceState,
    fault: MessageText,
    ticks: u64,
    deadline_misses: u64,
    max_tick_ns: u64,
    /// Sum and count of the tick times since the last heartbeat.
    sum_tick_ns: u64,
    ticks_since_beat: u64,
    last_sent_mono_ns: Option<u64>,
    max_late_ns: u64,
    slips: u64,
    slipped_ns: u64,
}

impl HeartbeatSender {
    /// Opens the heartbeat service for `service`.
    pub fn new(node: &CellNode, service: &str) -> Result<Self, OpenError> {
        Ok(Self {
            sender: HEARTBEAT.sender(node)?,
            service: ShortText::new(service),
            pid: std::process::id(),
            state: ServiceState::Starting,
            fault: MessageText::empty(),
            ticks: 0,
            deadline_misses: 0,
            max_tick_ns: 0,
            sum_tick_ns: 0,
            ticks_since_beat: 0,
            last_sent_mono_ns: None,
            max_late_ns: 0,
            slips: 0,
            slipped_ns: 0,
        })
    }

    /// Sets the state the next heartbeat reports.
    pub fn set_state(&mut self, state: ServiceState) {
        self.state = state;
    }

    /// The state reported.
    pub fn state(&self) -> ServiceState {
        self.state
    }

    /// Reports a fault (state becomes `Degraded`) or clears it (`None`: back to `Ready`).
    pub fn set_fault(&mut self, fault: Option<&str>) {
        match fault {
            Some(text) => {
                self.fault = MessageText::new(text);
                self.state = ServiceState::Degraded;
            }
            None => {
                self.fault = MessageText::empty();
                if self.state == ServiceState::Degraded {
                    self.state = ServiceState::Ready;
                }
            }
        }
    }

    /// Counts one loop iteration or control tick that took `compute_ns`, and `missed` ticks
    /// that missed their deadline.
    pub fn record_tick(&mut self, compute_ns: u64, missed: u64) {
        self.ticks += 1;
        self.deadline_misses += missed;
        self.max_tick_ns = self.max_tick_ns.max(compute_ns);
        self.sum_tick_ns = self.sum_tick_ns.saturating_add(compute_ns);
        self.ticks_since_beat += 1;
    }

    /// Counts `missed` deadlines that no tick stands for (a device driver's missed polls).
    pub fn record_missed(&mut self, missed: u64) {
        self.deadline_misses += missed;
    }

    /// Takes note of a wake-up `late_ns` after its deadline (the worst is reported).
    pub fn record_lateness(&mut self, late_ns: u64) {
        self.max_late_ns = self.max_late_ns.max(late_ns);
    }

    /// Counts one slip of cell time by `slipped_ns` (the simulator's own stall).
    pub fn record_slip(&mut self, slipped_ns: u64) {
        self.slips += 1;
        self.slipped_ns += slipped_ns;
    }

    /// Ticks counted so far.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Missed ticks counted so far.
    pub fn deadline_misses(&self) -> u64 {
        self.deadline_misses
    }

    /// Sends a heartbeat if the last one is [`HEARTBEAT_PERIOD`] old; true if one was sent.
    pub fn beat_if_due(&mut self, cell_time_ns: u64) -> Result<bool, SendError> {
        let now = mono_now_ns();
        let due = self
            .last_sent_mono_ns
            .is_none_or(|last| now.saturating_sub(last) >= HEARTBEAT_PERIOD.as_nanos() as u64);
        if due {
            self.beat(cell_time_ns)?;
        }
        Ok(due)
    }

    /// Sends a heartbeat now (on every state change, and when stopping).
    pub fn beat(&mut self, cell_time_ns: u64) -> Result<(), SendError> {
        let mut heartbeat = Heartbeat {
            ticks: self.ticks,
            deadline_misses: self.deadline_misses,
            max_tick_ns: self.max_tick_ns,
            mean_tick_ns: self.sum_tick_ns.checked_div(self.ticks_since_beat).unwrap_or(0),
            service: self.service,
            pid: self.pid,
            state: self.state.code(),
            fault: self.fault,
            max_late_ns: self.max_late_ns,
            slips: self.slips,
            slipped_ns: self.slipped_ns,
            ..Heartbeat::default()
        };
        heartbeat.stamp.cell_time_ns = cell_time_ns;
        self.sender.send(heartbeat)?;
        self.last_sent_mono_ns = Some(mono_now_ns());
        self.max_tick_ns = 0;
        self.sum_tick_ns = 0;
        self.ticks_since_beat = 0;
        Ok(())
    }
}
