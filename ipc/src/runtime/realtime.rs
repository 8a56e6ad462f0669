//! Real-time scheduling for the 1 kHz processes.

/// Settings for real-time scheduling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Ask for real-time scheduling at all.
    pub enabled: bool,
    /// SCHED_FIFO priority, 1..=99 (50 leaves room above for the kernel's own threads).
    pub priority: i32,
    /// Lock the process's memory (pages already mapped and those faulted later) so a page fault
    /// never stalls a tick.
    pub lock_memory: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self { enabled: true, priority: 50, lock_memory: true }
    }
}

/// What [`enable_realtime`] achieved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeStatus {
    /// The SCHED_FIFO priority in effect, or `None` under normal scheduling.
    pub fifo_priority: Option<i32>,
    /// True when memory is locked.
    pub memory_locked: bool,
    /// Why something asked for could not be had (empty when all was granted).
    pub problems: Vec<String>,
}

/// Switches the calling process to SCHED_FIFO and locks its memory, as far as the OS allows,
/// and logs one line saying what it got. Failing to get real-time scheduling is not an error:
/// the process runs on under normal scheduling and its heartbeat counts the missed ticks.
pub fn enable_realtime(config: &RealtimeConfig) -> RealtimeStatus {
    let mut status = RealtimeStatus { fifo_priority: None, memory_locked: false, problems: vec![] };
    if !config.enabled {
        tracing::info!("real-time scheduling off by config; running under normal scheduling");
        return status;
    }
    if !(1..=99).contains(&config.priority) {
        status.problems.push(format!(
            "SCHED_FIFO priority {} is outside 1..=99; set realtime.priority in the cell config",
            config.priority
        ));
    } else {
        let param = libc::sched_param { sched_priority: config.priority };
        // SAFETY: `param` is a valid sched_param; pid 0 is the calling process.
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            status.fifo_priority = Some(config.priority);
        } else {
            status.problems.push(format!(
                "SCHED_FIFO {} refused ({}): grant CAP_SYS_NICE or an rtprio limit \
                 (/etc/security/limits.conf) to the cell's user",
                config.priority,
                std::io::Error::last_os_error()
            ));
        }
    }
    if config.lock_memory {
        // MCL_ONFAULT locks pages as they are touched instead of populating every mapping at
        // once: the cloud services map hundreds of MiB of shared memory that a 1 kHz process
        // never touches.
        // SAFETY: plain syscall with constant flags.
        let rc =
            unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE | libc::MCL_ONFAULT) };
        if rc == 0 {
            status.memory_locked = true;
        } else {
            status.problems.push(format!(
                "mlockall refused ({}): raise the cell user's memlock limit",
                std::io::Error::last_os_error()
            ));
        }
    }
    match (&status.fifo_priority, status.problems.is_empty()) {
        (Some(priority), true) => {
            tracing::info!(
                priority,
                memory_locked = status.memory_locked,
                "real-time scheduling on"
            )
        }
        _ => tracing::warn!(
            fifo_priority = ?status.fifo_priority,
            memory_locked = status.memory_locked,
            "real-time scheduling not fully available, ticks may be missed under load: {}",
            status.problems.join("; ")
        ),
    }
    status
}

/// Puts the calling thread back under normal scheduling (SCHED_OTHER). A thread inherits its
/// creator's policy: a worker of a real-time process that does bulk work (the simulator's
/// scanner ray-casting on every core) calls this first, or at SCHED_FIFO it would keep the
/// process's own 1 kHz loop off the CPU for as long as the work lasts.
pub fn normal_scheduling() -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}
