//! What `/proc/<pid>/stat` tells of a process: its process group, and the time it started, which
//! with its pid names one process for its whole life (a pid alone may be reused).

/// Field `n` (1-based, as `proc(5)` numbers them; 3 or above) of `/proc/<pid>/stat`, if the
/// process exists.
fn stat_field(pid: u32, n: usize) -> Option<String> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // pid (comm) state ppid pgrp …; comm may hold spaces and parentheses: split after the last ')'.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(n.checked_sub(3)?).map(str::to_owned)
}

/// The process group of `pid`.
pub fn process_group(pid: u32) -> Option<u32> {
    stat_field(pid, 5)?.parse().ok()
}

/// When `pid` started, in clock ticks since boot; `None` if no such process runs (a zombie has
/// ended: it counts as gone).
pub fn start_ticks(pid: u32) -> Option<u64> {
    if stat_field(pid, 3)? == "Z" {
        return None;
    }
    stat_field(pid, 22)?.parse().ok()
}

/// One process: its pid and its start time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ProcessId {
    /// Its pid.
    pub pid: u32,
    /// When it started ([`start_ticks`]).
    pub start_ticks: u64,
}

impl ProcessId {
    /// This process.
    pub fn this() -> Self {
        let pid = std::process::id();
        Self { pid, start_ticks: start_ticks(pid).unwrap_or(0) }
    }

    /// True while this process runs (not another that got its pid since).
    pub fn alive(&self) -> bool {
        start_ticks(self.pid) == Some(self.start_ticks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_alive_and_an_ended_one_is_not() {
        let me = ProcessId::this();
        assert!(me.start_ticks > 0 && me.alive());
        // SAFETY: getpgrp has no preconditions.
        assert_eq!(process_group(me.pid), Some(unsafe { libc::getpgrp() } as u32));
        assert!(!ProcessId { start_ticks: me.start_ticks + 1, ..me }.alive(), "pid reused");
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        assert_eq!(start_ticks(pid), None);
    }
}
