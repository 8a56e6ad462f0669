//! Cell time and the absolute-deadline tick loop.
//!
//! Below the ports, which stamp every sample with [`mono_now_ns`]; the process runtime hands
//! the same clock out ([`crate::runtime`] re-exports it).

use core::cell::Cell;

/// `CLOCK_MONOTONIC` in ns: the same clock in every process of the host, so stamps taken in one
/// process can be compared in another.
pub fn mono_now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// The cell's real-time limits (CELL.md's defaults): what a host that stalls the cell's
/// processes runs into, in the order it does.
pub mod limits {
    /// The 1 kHz tick: a wake-up later than this is a missed tick.
    pub const TICK_NS: u64 = 1_000_000;
    /// The controller's limit for the age of a joint state: a safe stop past it.
    pub const STATE_STALE_NS: u64 = 3_000_000;
    /// The drives' command watchdog: they brake without a command for this long.
    pub const DRIVE_WATCHDOG_NS: u64 = 5_000_000;
}

/// How the cell's time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClockMode {
    /// Wall-clock: the simulator ticks at 1 kHz of real time; cell time is `CLOCK_MONOTONIC`.
    Realtime,
    /// Each simulator tick waits for the command answering the previous state: deterministic
    /// and as fast as the CPUs allow; cell time is the simulator's clock.
    Lockstep,
}

impl ClockMode {
    /// The name used in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Realtime => "realtime",
            Self::Lockstep => "lockstep",
        }
    }
}

/// The mode of a name (a command line's `--clock`); the refusal names the choices.
impl std::str::FromStr for ClockMode {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        [Self::Realtime, Self::Lockstep]
            .into_iter()
            .find(|mode| mode.name() == text)
            .ok_or_else(|| format!("unknown clock {text:?}: use realtime or lockstep"))
    }
}

/// The cell clock of one process.
///
/// In realtime mode it reads `CLOCK_MONOTONIC`. In lockstep mode the simulator owns time: every
/// sample it publishes carries its cell time, a process [`observe`](CellClock::observe)s the
/// stamps it receives, and `now_ns` is the newest time observed. Time never runs backwards.
#[derive(Debug)]
pub struct CellClock {
    mode: ClockMode,
    observed_ns: Cell<u64>,
}

impl CellClock {
    /// A clock in `mode`.
    pub fn new(mode: ClockMode) -> Self {
        Self { mode, observed_ns: Cell::new(0) }
    }

    /// The mode.
    pub fn mode(&self) -> ClockMode {
        self.mode
    }

    /// Cell time now, ns.
    pub fn now_ns(&self) -> u64 {
        match self.mode {
            ClockMode::Realtime => mono_now_ns(),
            ClockMode::Lockstep => self.observed_ns.get(),
        }
    }

    /// Takes note of a cell time seen on a received sample (lockstep mode), or set by the
    /// simulator that owns time. Earlier times than the newest seen are ignored.
    pub fn observe(&self, cell_time_ns: u64) {
        if cell_time_ns > self.observed_ns.get() {
            self.observed_ns.set(cell_time_ns);
        }
    }
}

/// What one wait of a [`Ticker`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Tick number, from 1.
    pub number: u64,
    /// How late the wake-up was against the tick's deadline, ns.
    pub late_ns: u64,
    /// Ticks skipped because the loop woke more than one period late (each is a missed tick).
    pub missed: u64,
    /// The deadline of the first of the `1 + missed` ticks this wake-up stands for
    /// (`CLOCK_MONOTONIC`, ns); the others follow one period apart.
    pub deadline_ns: u64,
}

/// A loop at a fixed period on absolute deadlines (`clock_nanosleep(TIMER_ABSTIME)` on
/// `CLOCK_MONOTONIC`), so lateness does not accumulate. A wake-up later than one period counts as
/// a missed tick, and the schedule skips ahead instead of bursting to catch up.
#[derive(Debug)]
pub struct Ticker {
    period_ns: u64,
    next_ns: u64,
    number: u64,
    missed_total: u64,
}

impl Ticker {
    /// A ticker whose first deadline is one period from now.
    pub fn new(period_ns: u64) -> Self {
        assert!(period_ns > 0, "a ticker needs a positive period");
        Self { period_ns, next_ns: mono_now_ns() + period_ns, number: 0, missed_total: 0 }
    }

    /// Sleeps until the next deadline.
    pub fn wait(&mut self) -> Tick {
        let deadline = self.next_ns;
        let ts = libc::timespec {
            tv_sec: (deadline / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline % 1_000_000_000) as libc::c_long,
        };
        loop {
            // SAFETY: `ts` is a valid timespec; the remaining-time pointer may be null with
            // TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    core::ptr::null_mut(),
                )
            };
            if rc != libc::EINTR {
                break;
            }
        }
        let now = mono_now_ns();
        let late_ns = now.saturating_sub(deadline);
        let missed = late_ns / self.period_ns;
        self.number += 1 + missed;
        self.missed_total += missed;
        self.next_ns = deadline + (1 + missed) * self.period_ns;
        Tick { number: self.number, late_ns, missed, deadline_ns: deadline }
    }

    /// Missed ticks since the ticker started.
    pub fn missed_total(&self) -> u64 {
        self.missed_total
    }

    /// The period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_clock_reads_back_from_its_name_and_another_name_is_refused() {
        for mode in [ClockMode::Realtime, ClockMode::Lockstep] {
            assert_eq!(mode.name().parse::<ClockMode>(), Ok(mode));
        }
        let error = "wall".parse::<ClockMode>().unwrap_err();
        assert!(error.contains("realtime or lockstep"), "{error}");
    }

    #[test]
    fn lockstep_clock_follows_observed_time_and_never_goes_back() {
        let clock = CellClock::new(ClockMode::Lockstep);
        assert_eq!(clock.now_ns(), 0);
        clock.observe(5_000);
        clock.observe(3_000);
        assert_eq!(clock.now_ns(), 5_000);
    }

    #[test]
    fn realtime_clock_is_monotonic() {
        let clock = CellClock::new(ClockMode::Realtime);
        let a = clock.now_ns();
        let b = clock.now_ns();
        assert!(b >= a && a > 0);
    }

    #[test]
    fn ticker_counts_a_late_wake_up_as_missed_ticks() {
        let mut ticker = Ticker::new(1_000_000);
        let first = ticker.wait();
        assert_eq!(first.number, 1 + first.missed);
        std::thread::sleep(std::time::Duration::from_millis(5));
        let late = ticker.wait();
        assert!(late.missed >= 3, "slept 5 periods, missed {}", late.missed);
        assert_eq!(ticker.missed_total(), first.missed + late.missed);
    }
}
