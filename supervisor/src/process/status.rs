//! What the process manager is given and what it tells: the spec of each process, the status
//! of each service, and the events of their lives.

use std::path::PathBuf;
use std::sync::{Mutex, MutexGuard};
use std::time::Duration;

use sandcell_ipc::msg::{Health, ServiceState};

use crate::config::ServiceConfig;

/// What to start for one service.
#[derive(Debug, Clone)]
pub struct ProcessSpec {
    /// The service's name in the cell config.
    pub name: String,
    /// The program.
    pub program: PathBuf,
    /// Its arguments.
    pub args: Vec<String>,
    /// Environment added to the supervisor's.
    pub env: Vec<(String, String)>,
    /// The log file its stdout and stderr are appended to.
    pub log: PathBuf,
    /// Not started with the others: a hardware driver waiting for a device swap
    /// ([`ProcessManager::enable`]).
    pub standby: bool,
    /// Restart policy, budget and deadlines.
    pub settings: ServiceConfig,
}

/// What happened to a process, in the order it happened.
#[derive(Debug, Clone, PartialEq)]
pub enum ProcessEvent {
    /// Started with this pid.
    Started {
        /// The service.
        service: String,
        /// Its pid.
        pid: u32,
    },
    /// Its first heartbeat past `starting` arrived.
    Ready {
        /// The service.
        service: String,
    },
    /// It is being stopped (SIGTERM sent) for `reason`.
    Stopping {
        /// The service.
        service: String,
        /// Why.
        reason: String,
    },
    /// It did not end within its grace period: SIGKILL sent.
    Killed {
        /// The service.
        service: String,
    },
    /// It ended.
    Exited {
        /// The service.
        service: String,
        /// How, in words (`exit status 0`, `signal 9 (SIGKILL)`).
        status: String,
        /// Whether it counts as a failure.
        failure: bool,
    },
    /// Resources of dead nodes were removed.
    Cleaned {
        /// The service whose end led to the cleanup.
        service: String,
        /// The dead nodes removed (name and pid).
        nodes: Vec<(String, i32)>,
    },
    /// It starts again after `after`.
    RestartScheduled {
        /// The service.
        service: String,
        /// The backoff.
        after: Duration,
        /// Restarts within the window, this one included.
        in_window: u32,
    },
    /// Its restart budget is used up (or its policy is `never`).
    GaveUp {
        /// The service.
        service: String,
        /// Why.
        reason: String,
    },
}

/// One service as the manager sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct ServiceStatus {
    /// The service's name.
    pub name: String,
    /// Its health.
    pub health: Health,
    /// Pid of the running instance (0: none).
    pub pid: u32,
    /// Restarts since the cell started.
    pub restarts: u32,
    /// Incremented on every start: a request sent to generation g is lost if it changes.
    pub generation: u64,
    /// Age of its newest heartbeat.
    pub heartbeat_age: Option<Duration>,
    /// What its newest heartbeat said.
    pub state: Option<ServiceState>,
    /// Why it is degraded (from its heartbeat), failed or dead; empty otherwise.
    pub reason: String,
    /// False while it is meant to be stopped (a standby driver, or disabled by a swap).
    pub enabled: bool,
    /// What its loop's deadlines met, summed over every instance since the cell started.
    pub timing: LoopTiming,
}

/// A service's loop against its deadlines, from its heartbeats.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoopTiming {
    /// Loop iterations or control ticks.
    pub ticks: u64,
    /// Ticks that missed their deadline.
    pub deadline_misses: u64,
    /// The latest a wake-up came against its deadline, ns.
    pub max_late_ns: u64,
    /// Slips of cell time over the simulator's own stalls, and the time they left out, ns.
    pub slips: u64,
    pub slipped_ns: u64,
}

impl LoopTiming {
    /// What one heartbeat says of its instance so far.
    pub fn of(beat: &sandcell_ipc::msg::Heartbeat) -> Self {
        Self {
            ticks: beat.ticks,
            deadline_misses: beat.deadline_misses,
            max_late_ns: beat.max_late_ns,
            slips: beat.slips,
            slipped_ns: beat.slipped_ns,
        }
    }

    /// Every service's together.
    pub fn total(statuses: &[ServiceStatus]) -> Self {
        statuses.iter().fold(Self::default(), |sum, s| sum.plus(s.timing))
    }

    /// Both together (an instance that ended and the one after it).
    pub fn plus(self, other: Self) -> Self {
        Self {
            ticks: self.ticks + other.ticks,
            deadline_misses: self.deadline_misses + other.deadline_misses,
            max_late_ns: self.max_late_ns.max(other.max_late_ns),
            slips: self.slips + other.slips,
            slipped_ns: self.slipped_ns + other.slipped_ns,
        }
    }
}

/// The status table, also when a thread panicked while holding it.
pub(super) fn lock<T>(mutex: &Mutex<T>) -> MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
