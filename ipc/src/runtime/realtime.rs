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
    /// The CPU the 1 kHz thread runs on: every 1 kHz process of a cell on the same one, by
    /// default the last CPU the process may use (where isolated cores usually are). A host that
    /// stalls that CPU then stalls the simulated machine as a whole, which slips its cell time,
    /// instead of stopping the controller while the drives run on. `None` with `pin = false`
    /// leaves the thread to the scheduler.
    pub cpu: Option<usize>,
    /// Pin the 1 kHz thread at all.
    pub pin: bool,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self { enabled: true, priority: 50, lock_memory: true, cpu: None, pin: true }
    }
}

/// What [`enable_realtime`] achieved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeStatus {
    /// The SCHED_FIFO priority in effect, or `None` under normal scheduling.
    pub fifo_priority: Option<i32>,
    /// True when memory is locked.
    pub memory_locked: bool,
    /// The CPU the thread is pinned to.
    pub cpu: Option<usize>,
    /// Why something asked for could not be had (empty when all was granted).
    pub problems: Vec<String>,
}

/// Switches the calling process to SCHED_FIFO and locks its memory, as far as the OS allows,
/// and logs one line saying what it got. Failing to get real-time scheduling is not an error:
/// the process runs on under normal scheduling and its heartbeat counts the missed ticks.
pub fn enable_realtime(config: &RealtimeConfig) -> RealtimeStatus {
    let mut status =
        RealtimeStatus { fifo_priority: None, memory_locked: false, cpu: None, problems: vec![] };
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
    if config.pin {
        match pin_to(config.cpu) {
            Ok(cpu) => status.cpu = Some(cpu),
            Err(problem) => status.problems.push(problem),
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
            keep_freed_memory();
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
                cpu = ?status.cpu,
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

/// Freed memory stays with the process for the next allocation instead of going back to the
/// kernel: allocations up to 32 MiB (a trajectory the controller takes in, a sample buffer)
/// come from the heap, which is not trimmed. Without it each large allocation was a fresh
/// `mmap` whose pages fault in one by one on the 1 kHz path (locked on fault), and each free
/// an `munmap` that flushes the other cores' TLBs; with it memory once touched is reused.
fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // glibc's largest allowed mmap threshold on 64-bit targets (DEFAULT_MMAP_THRESHOLD_MAX).
        const THRESHOLD: libc::c_int = 32 * 1024 * 1024;
        // SAFETY: mallopt takes plain integer parameters and changes only malloc's tuning.
        let set = unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, THRESHOLD) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, libc::c_int::MAX) == 1
        };
        if !set {
            tracing::warn!("malloc's thresholds not set: large allocations stay mmap'd");
        }
    }
}

/// The CPUs the process could use before its 1 kHz thread was pinned.
static ALLOWED: std::sync::OnceLock<libc::cpu_set_t> = std::sync::OnceLock::new();

/// Pins the calling thread to `cpu`, or to the last CPU it may use; the CPU.
fn pin_to(cpu: Option<usize>) -> Result<usize, String> {
    // SAFETY: an all-zero cpu_set_t is the empty set.
    let mut allowed: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `allowed` is a valid, writable cpu_set_t of the size passed.
    if unsafe { libc::sched_getaffinity(0, size_of::<libc::cpu_set_t>(), &mut allowed) } != 0 {
        return Err(format!("sched_getaffinity: {}", std::io::Error::last_os_error()));
    }
    let usable: Vec<usize> =
        // SAFETY: CPU_ISSET reads a bit of a valid set; the index is below CPU_SETSIZE.
        (0..libc::CPU_SETSIZE as usize).filter(|&c| unsafe { libc::CPU_ISSET(c, &allowed) }).collect();
    let chosen = match cpu {
        Some(cpu) if usable.contains(&cpu) => cpu,
        Some(cpu) => {
            return Err(format!(
                "realtime.cpu = {cpu} is not among the CPUs this process may use ({usable:?}): \
                 set one of them"
            ));
        }
        None => *usable.last().ok_or("no CPU is usable")?,
    };
    ALLOWED.get_or_init(|| allowed);
    // SAFETY: as above, an empty set, then one bit set below CPU_SETSIZE.
    let mut one: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    unsafe { libc::CPU_SET(chosen, &mut one) };
    // SAFETY: `one` is a valid cpu_set_t of the size passed; pid 0 is the calling thread.
    if unsafe { libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &one) } != 0 {
        return Err(format!("pinning to CPU {chosen}: {}", std::io::Error::last_os_error()));
    }
    Ok(chosen)
}

/// Puts the calling thread back under normal scheduling (SCHED_OTHER) on every CPU the process
/// may use. A thread inherits its creator's policy and CPU: a worker of a real-time process
/// that does bulk work (the simulator's scanner ray-casting on every core) calls this first,
/// or at SCHED_FIFO it would keep the process's own 1 kHz loop off the CPU for as long as the
/// work lasts.
pub fn normal_scheduling() -> std::io::Result<()> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: `param` is a valid sched_param; pid 0 is the calling thread.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    if let Some(allowed) = ALLOWED.get() {
        // SAFETY: `allowed` is a valid cpu_set_t of the size passed; pid 0 is this thread.
        if unsafe { libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), allowed) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}
