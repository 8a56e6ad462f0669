//! `sandcell probe rt`: the host measured as the cell uses it, and a verdict against the cell's
//! limits.
//!
//! A thread wakes at 1 kHz on absolute deadlines, at the cell's real-time priority with its
//! memory locked, as the simulator's and the controller's loops do, and notes how late each
//! wake-up came: first alone (with whatever else the machine runs), then while a simulator and a controller of a private
//! domain run in real time beside it. For each stall (a wake-up more than a tick late) it notes
//! whether the thread was waiting behind another task of this machine (its run-queue delay in
//! `/proc/thread-self/schedstat` grew) or was not run by anything the kernel sees (a virtual
//! machine's host, which `/proc/stat`'s steal time counts). The verdict ([`verdict`], a pure
//! function of what was measured) puts the worst stall against the tick, the controller's
//! limit for a joint state and the drives' watchdog, and names the host settings that would
//! help.

use std::io::Read;
use std::os::unix::fs::FileExt;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use sandcell_ipc::clock::limits;
use sandcell_ipc::msg::Heartbeat;
use sandcell_ipc::runtime::{RealtimeConfig, Ticker, create_node, enable_realtime};
use sandcell_ipc::services::{HEARTBEAT, JOINT_STATE, ROBOT_COMMAND, SENSOR_COMMAND};
use serde::Serialize;

/// Arguments of `probe rt`.
#[derive(Debug, Args)]
pub struct RtArgs {
    /// Seconds per phase (alone, then with the simulator and the controller running).
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// SCHED_FIFO priority of the measuring thread (the cell's 1 kHz processes run at 50).
    #[arg(long, default_value_t = 50)]
    pub priority: i32,
    /// Measure alone only, without the simulator and the controller.
    #[arg(long)]
    pub alone: bool,
    /// One JSON object on stdout instead of the text.
    #[arg(long)]
    pub json: bool,
}

/// Upper edges of the lateness histogram's buckets, µs; the last bucket takes the rest.
pub const BUCKETS_US: [u64; 10] = [50, 100, 200, 500, 1_000, 2_000, 3_000, 5_000, 10_000, 20_000];

/// One wake-up later than a tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stall {
    /// How late, ns.
    pub late_ns: u64,
    /// Of that, the time the thread sat runnable behind another task of this machine, ns.
    pub queued_ns: u64,
}

/// The lateness of one phase's wake-ups.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Lateness {
    /// Wake-ups.
    pub ticks: u64,
    /// Counts per bucket of [`BUCKETS_US`] (and one more for the rest).
    pub histogram: Vec<u64>,
    /// The latest wake-up, ns.
    pub worst_ns: u64,
    /// 99th and 99.9th percentile, ns (from the histogram: the bucket's upper edge).
    pub p99_ns: u64,
    pub p999_ns: u64,
    /// Every wake-up more than a tick late.
    pub stalls: Vec<Stall>,
}

impl Lateness {
    /// The lateness of `samples`: each wake-up's lateness and the run-queue delay it grew by
    /// (ns). The probe measures them; tests pass them in.
    pub fn of(samples: &[(u64, u64)]) -> Self {
        let mut histogram = vec![0u64; BUCKETS_US.len() + 1];
        let mut stalls = Vec::new();
        let mut worst_ns = 0;
        for &(late_ns, queued_ns) in samples {
            let bucket = BUCKETS_US
                .iter()
                .position(|&edge| late_ns < edge * 1_000)
                .unwrap_or(BUCKETS_US.len());
            histogram[bucket] += 1;
            worst_ns = worst_ns.max(late_ns);
            if late_ns > limits::TICK_NS {
                stalls.push(Stall { late_ns, queued_ns: queued_ns.min(late_ns) });
            }
        }
        let ticks = samples.len() as u64;
        let quantile = |q: f64| {
            let wanted = (ticks as f64 * q).ceil() as u64;
            let mut seen = 0;
            for (i, count) in histogram.iter().enumerate() {
                seen += count;
                if seen >= wanted.max(1) {
                    return BUCKETS_US.get(i).map_or(worst_ns, |edge| edge * 1_000);
                }
            }
            worst_ns
        };
        let (p99_ns, p999_ns) = if ticks == 0 { (0, 0) } else { (quantile(0.99), quantile(0.999)) };
        Self { ticks, histogram, worst_ns, p99_ns, p999_ns, stalls }
    }

    /// Stalled time in all, and the part of it spent behind other tasks of this machine, ns.
    pub fn stalled_ns(&self) -> (u64, u64) {
        self.stalls.iter().fold((0, 0), |(all, queued), s| (all + s.late_ns, queued + s.queued_ns))
    }
}

/// What the cell's own loops did during a phase (from their heartbeats and `/proc`).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CellLoop {
    /// The service.
    pub service: String,
    /// Ticks, and ticks that missed their deadline, over the phase.
    pub ticks: u64,
    pub deadline_misses: u64,
    /// Its latest wake-up since it started, ns.
    pub max_late_ns: u64,
    /// The simulator's slips of cell time over its own stalls, and the time left out, ns.
    pub slips: u64,
    pub slipped_ns: u64,
    /// Minor and major page faults and involuntary context switches of the process over the
    /// phase (its own work on the 1 kHz path shows here).
    pub minor_faults: u64,
    pub major_faults: u64,
    pub involuntary_switches: u64,
}

/// One phase of the measurement.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Phase {
    /// `alone` or `cell`.
    pub name: String,
    /// Its length, s.
    pub seconds: f64,
    /// The measuring thread's wake-ups.
    pub lateness: Lateness,
    /// Steal time over the phase on all CPUs (`/proc/stat`, in 10 ms steps), ms; `None` where
    /// the kernel does not report it.
    pub steal_ms: Option<f64>,
    /// Minor page faults and involuntary switches of the measuring thread over the phase.
    pub minor_faults: u64,
    pub involuntary_switches: u64,
    /// The cell's loops beside it (the `cell` phase).
    pub cell: Vec<CellLoop>,
}

/// What the host offers a real-time process.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct HostFacts {
    /// `uname -v` and whether it is a PREEMPT_RT kernel.
    pub kernel: String,
    pub preempt_rt: bool,
    /// The kernel's preemption model (`none`, `voluntary`, `full`, `lazy`, `rt`; empty where
    /// it cannot be told): from `preempt=` on the command line, the scheduler's debugfs, or
    /// the build's config.
    pub preemption: String,
    /// `kernel.sched_rt_runtime_us` (-1: no RT throttling).
    pub rt_runtime_us: Option<i64>,
    /// Each CPU's frequency governor (empty where none is exposed).
    pub governors: Vec<String>,
    /// `/sys/devices/system/cpu/isolated` (empty: no isolated cores).
    pub isolated: String,
    /// The CPU says it runs under a hypervisor.
    pub virtual_machine: bool,
    /// CPUs online.
    pub cpus: usize,
    /// The SCHED_FIFO priority granted to the measuring thread, and memory locked.
    pub fifo_priority: Option<i32>,
    pub memory_locked: bool,
}

/// How the host will treat the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Level {
    /// Every wake-up within the tick.
    Fit,
    /// Stalls past the tick: late ticks, counted, no stop.
    LateTicks,
    /// Stalls past the controller's limit for a joint state: safe stops.
    StaleStates,
    /// Stalls past the drives' watchdog: safe stops.
    Watchdog,
}

/// The verdict: a level, a sentence, and what would help.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    pub level: Level,
    pub summary: String,
    /// Where the stalled time went.
    pub attribution: Vec<String>,
    /// The host settings that would help, each with how.
    pub advice: Vec<String>,
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

/// The verdict on `phases` of a host with `facts`.
pub fn verdict(phases: &[Phase], facts: &HostFacts) -> Verdict {
    let worst = phases.iter().map(|p| p.lateness.worst_ns).max().unwrap_or(0);
    let stalled = format!("this host stalled a 1 kHz thread by up to {:.1} ms", ms(worst));
    let (level, summary) = if worst <= limits::TICK_NS {
        (Level::Fit, format!("{stalled}, within the 1 ms tick: fit for the cell"))
    } else if worst <= limits::STATE_STALE_NS {
        (
            Level::LateTicks,
            format!(
                "{stalled}, more than the 1 ms tick: expect late ticks (counted in the heartbeats), \
                 no safe stops"
            ),
        )
    } else if worst <= limits::DRIVE_WATCHDOG_NS {
        (
            Level::StaleStates,
            format!(
                "{stalled}; the controller's limit for a joint state is {:.0} ms: expect safe \
                 stops with hardware in the cell (a simulated cell slips its time instead); a \
                 PREEMPT_RT kernel with isolated cores is what the cell PC needs",
                ms(limits::STATE_STALE_NS)
            ),
        )
    } else {
        (
            Level::Watchdog,
            format!(
                "{stalled}; the drive watchdog is {:.0} ms: expect safe stops with hardware in \
                 the cell (a simulated cell slips its time instead); a PREEMPT_RT kernel with \
                 isolated cores is what the cell PC needs",
                ms(limits::DRIVE_WATCHDOG_NS)
            ),
        )
    };
    let mut attribution = Vec::new();
    for phase in phases {
        let (all, queued) = phase.lateness.stalled_ns();
        if phase.lateness.stalls.is_empty() {
            attribution.push(format!("{}: no stall over 1 ms", phase.name));
        } else {
            attribution.push(stalls_line(phase, all, queued));
        }
        for cell in &phase.cell {
            attribution.push(format!(
                "{}: {}: {} of {} ticks late, worst wake-up {:.1} ms, {} slip(s) ({:.0} ms), page \
                 faults {} minor / {} major, involuntary switches {}",
                phase.name,
                cell.service,
                cell.deadline_misses,
                cell.ticks,
                ms(cell.max_late_ns),
                cell.slips,
                ms(cell.slipped_ns),
                cell.minor_faults,
                cell.major_faults,
                cell.involuntary_switches,
            ));
        }
    }
    advice_lines(facts, level, summary, attribution)
}

/// Where one phase's stalled time went.
fn stalls_line(phase: &Phase, all: u64, queued: u64) -> String {
    let steal = phase
        .steal_ms
        .map_or_else(|| "not reported".to_owned(), |s| format!("{s:.0} ms on all CPUs"));
    format!(
        "{}: {} stall(s) over 1 ms, {:.1} ms in all: {:.1} ms waiting behind other tasks of \
             this machine, {:.1} ms not run by anything this kernel sees (the hypervisor; \
             steal time {steal}); the thread's page faults {}, involuntary switches {}",
        phase.name,
        phase.lateness.stalls.len(),
        ms(all),
        ms(queued),
        ms(all - queued),
        phase.minor_faults,
        phase.involuntary_switches,
    )
}

/// The verdict with the advice the host's settings call for.
fn advice_lines(
    facts: &HostFacts,
    level: Level,
    summary: String,
    attribution: Vec<String>,
) -> Verdict {
    let mut advice = Vec::new();
    if !facts.preempt_rt {
        advice.push(format!(
            "the kernel is not PREEMPT_RT ({}): a PREEMPT_RT kernel bounds the kernel's own \
             latency (Debian: linux-image-rt-amd64)",
            facts.kernel
        ));
    }
    if matches!(facts.preemption.as_str(), "none" | "voluntary") {
        advice.push(format!(
            "the kernel preempts kernel code only where it offers to (preempt={}): a 1 kHz thread \
             waits for another task's system call to finish; boot with `preempt=full` (this \
             kernel is PREEMPT_DYNAMIC) or run PREEMPT_RT",
            facts.preemption
        ));
    }
    if let Some(runtime) = facts.rt_runtime_us
        && runtime >= 0
    {
        advice.push(format!(
            "RT throttling is on (kernel.sched_rt_runtime_us = {runtime}): real-time tasks can \
             be held off {} ms in every second; `sysctl kernel.sched_rt_runtime_us=-1` on the \
             cell PC",
            (1_000_000 - runtime.min(1_000_000)) / 1_000
        ));
    }
    if facts.governors.is_empty() {
        advice.push(
            "no CPU frequency governor is exposed (a virtual machine's host decides the clock)"
                .to_owned(),
        );
    } else if facts.governors.iter().any(|g| g != "performance") {
        advice.push(format!(
            "CPU governors {}: `cpupower frequency-set -g performance` keeps the cores at speed",
            facts.governors.join(", ")
        ));
    }
    if facts.isolated.trim().is_empty() {
        advice.push(
            "no isolated cores: `isolcpus=1 nohz_full=1 rcu_nocbs=1` on the kernel command line \
             keeps one core for the cell's 1 kHz processes"
                .to_owned(),
        );
    }
    if facts.virtual_machine {
        advice.push(format!(
            "a virtual machine ({} CPUs): its host can stop it for milliseconds, which no setting \
             inside it prevents; the cell PC runs on bare metal",
            facts.cpus
        ));
    }
    if facts.fifo_priority.is_none() {
        advice.push(
            "SCHED_FIFO was refused: grant the cell's user an rtprio limit (LimitRTPRIO= in the \
             service unit, or /etc/security/limits.conf)"
                .to_owned(),
        );
    }
    if !facts.memory_locked {
        advice.push(
            "memory could not be locked: raise the cell's user's memlock limit (LimitMEMLOCK=)"
                .to_owned(),
        );
    }
    Verdict { level, summary, attribution, advice }
}

/// Reads what the host offers a real-time process (the measuring thread's grants are filled
/// in by [`measure`]).
pub fn host_facts() -> HostFacts {
    let read = |path: &str| std::fs::read_to_string(path).unwrap_or_default();
    let version = read("/proc/sys/kernel/version").trim().to_owned();
    let release = read("/proc/sys/kernel/osrelease").trim().to_owned();
    let realtime_flag = read("/sys/kernel/realtime").trim() == "1";
    let mut governors = Vec::new();
    if let Ok(entries) = std::fs::read_dir("/sys/devices/system/cpu") {
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path().join("cpufreq/scaling_governor")))
            .filter(|p| p.exists())
            .collect();
        paths.sort();
        for path in paths {
            let governor = std::fs::read_to_string(&path).unwrap_or_default().trim().to_owned();
            if !governors.contains(&governor) {
                governors.push(governor);
            }
        }
    }
    let preempt_rt = realtime_flag || version.contains("PREEMPT_RT");
    HostFacts {
        preemption: if preempt_rt { "rt".to_owned() } else { preemption() },
        preempt_rt,
        kernel: format!("{release} {version}"),
        rt_runtime_us: read("/proc/sys/kernel/sched_rt_runtime_us").trim().parse().ok(),
        governors,
        isolated: read("/sys/devices/system/cpu/isolated").trim().to_owned(),
        virtual_machine: read("/proc/cpuinfo")
            .lines()
            .any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor")),
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        fifo_priority: None,
        memory_locked: false,
    }
}

/// The preemption model in effect: `preempt=` on the kernel's command line, else the one the
/// scheduler's debugfs marks, else the build's default from `/proc/config.gz`.
fn preemption() -> String {
    let cmdline = std::fs::read_to_string("/proc/cmdline").unwrap_or_default();
    if let Some(mode) = cmdline.split_whitespace().find_map(|w| w.strip_prefix("preempt=")) {
        return mode.to_owned();
    }
    if let Ok(modes) = std::fs::read_to_string("/sys/kernel/debug/sched/preempt")
        && let Some(mode) = modes
            .split_whitespace()
            .find_map(|m| m.strip_prefix('(').and_then(|m| m.strip_suffix(')')))
    {
        return mode.to_owned();
    }
    let mut config = String::new();
    if let Ok(file) = std::fs::File::open("/proc/config.gz") {
        let _ = flate2::read::GzDecoder::new(file).read_to_string(&mut config);
    }
    [
        ("CONFIG_PREEMPT_RT=y", "rt"),
        ("CONFIG_PREEMPT_LAZY=y", "lazy"),
        ("CONFIG_PREEMPT=y", "full"),
        ("CONFIG_PREEMPT_VOLUNTARY=y", "voluntary"),
        ("CONFIG_PREEMPT_NONE=y", "none"),
    ]
    .into_iter()
    .find(|(line, _)| config.lines().any(|l| l == *line))
    .map_or_else(String::new, |(_, mode)| mode.to_owned())
}

/// Steal time on all CPUs so far, ms (`None` if `/proc/stat` has no steal column).
fn steal_ms() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let steal: f64 = line.split_whitespace().nth(8)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as f64;
    Some(steal * 1_000.0 / hz)
}

/// The calling thread's page faults and involuntary switches.
fn thread_usage() -> (u64, u64) {
    // SAFETY: an all-zero rusage is valid; getrusage only writes it.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `usage` is a valid, writable rusage.
    unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut usage) };
    (usage.ru_minflt as u64, usage.ru_nivcsw as u64)
}

/// The calling thread's run-queue delay so far, ns, read from an open
/// `/proc/thread-self/schedstat` (its second field).
fn run_delay_ns(file: &std::fs::File, buffer: &mut [u8; 96]) -> u64 {
    let n = file.read_at(buffer, 0).unwrap_or(0);
    std::str::from_utf8(&buffer[..n])
        .ok()
        .and_then(|text| text.split_whitespace().nth(1))
        .and_then(|field| field.parse().ok())
        .unwrap_or(0)
}

/// Wakes at 1 kHz for `seconds` at SCHED_FIFO `priority` with memory locked, on a thread of
/// its own; the wake-ups' lateness and what the thread could be granted.
pub fn measure(seconds: f64, priority: i32) -> anyhow::Result<(Phase, Option<i32>, bool)> {
    let ticks = (seconds * 1_000.0).round().max(1.0) as usize;
    std::thread::Builder::new()
        .name("probe-rt".into())
        .spawn(move || -> anyhow::Result<(Phase, Option<i32>, bool)> {
            let granted =
                enable_realtime(&RealtimeConfig { priority, ..RealtimeConfig::default() });
            let schedstat = std::fs::File::open("/proc/thread-self/schedstat").ok();
            let mut buffer = [0u8; 96];
            let mut samples: Vec<(u64, u64)> = Vec::with_capacity(ticks);
            let steal_before = steal_ms();
            let (faults_before, switches_before) = thread_usage();
            let mut ticker = Ticker::new(limits::TICK_NS);
            let mut delay = schedstat.as_ref().map_or(0, |f| run_delay_ns(f, &mut buffer));
            while samples.len() < ticks {
                let tick = ticker.wait();
                let now_delay = schedstat.as_ref().map_or(0, |f| run_delay_ns(f, &mut buffer));
                samples.push((tick.late_ns, now_delay.saturating_sub(delay)));
                delay = now_delay;
            }
            let (faults_after, switches_after) = thread_usage();
            let steal = steal_before.zip(steal_ms()).map(|(before, after)| after - before);
            sandcell_ipc::runtime::normal_scheduling().ok();
            let phase = Phase {
                name: "alone".to_owned(),
                seconds,
                lateness: Lateness::of(&samples),
                steal_ms: steal,
                minor_faults: faults_after - faults_before,
                involuntary_switches: switches_after - switches_before,
                cell: Vec::new(),
            };
            Ok((phase, granted.fifo_priority, granted.memory_locked))
        })
        .context("starting the measuring thread")?
        .join()
        .map_err(|_| anyhow::anyhow!("the measuring thread panicked"))?
}

/// The whole check: the phase alone, then (unless `alone`) the phase with a simulator and a
/// controller running beside it.
pub fn check(args: &RtArgs) -> anyhow::Result<(Vec<Phase>, HostFacts)> {
    anyhow::ensure!(
        args.seconds > 0.0 && args.seconds <= 3_600.0,
        "--seconds {}: give more than 0 and at most 3600",
        args.seconds
    );
    let mut facts = host_facts();
    let (alone, fifo, locked) = measure(args.seconds, args.priority)?;
    facts.fifo_priority = fifo;
    facts.memory_locked = locked;
    let mut phases = vec![alone];
    if !args.alone {
        phases.push(with_cell(args.seconds, args.priority)?);
    }
    Ok((phases, facts))
}

/// A process of the loaded phase, stopped (SIGTERM, then SIGKILL) when dropped.
struct Service(Child, &'static str);

impl Drop for Service {
    fn drop(&mut self) {
        // SAFETY: the pid is this child's, not yet reaped.
        unsafe { libc::kill(self.0.id() as i32, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if matches!(self.0.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `/proc/<pid>/stat`'s minor and major faults, `/proc/<pid>/status`'s involuntary switches.
fn process_usage(pid: u32) -> (u64, u64, u64) {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    // The fields after the command's closing parenthesis: state is field 3, minflt 10, majflt 12.
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map(|(_, rest)| rest.split_whitespace().collect())
        .unwrap_or_default();
    let field = |n: usize| fields.get(n - 3).and_then(|f| f.parse().ok()).unwrap_or(0);
    let mut status = String::new();
    if let Ok(mut file) = std::fs::File::open(format!("/proc/{pid}/status")) {
        let _ = file.read_to_string(&mut status);
    }
    let switches = status
        .lines()
        .find_map(|l| l.strip_prefix("nonvoluntary_ctxt_switches:"))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0);
    (field(10), field(12), switches)
}

/// The measurement again with a realtime simulator and controller of a private domain running
/// (the robot released and held by the controller, the sensor biased).
fn with_cell(seconds: f64, priority: i32) -> anyhow::Result<Phase> {
    let domain = sandcell_ipc::testing::TestDomain::new("probert");
    let exe = std::env::current_exe().context("finding the sandcell executable")?;
    let spawn = |args: &[&str], name: &'static str| -> anyhow::Result<Service> {
        let mut command = Command::new(&exe);
        command.args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::null());
        for (key, value) in domain.env() {
            command.env(key, value);
        }
        command.env("SANDCELL_LOG", "warn");
        let child = command.spawn().with_context(|| format!("starting the {name}"))?;
        Ok(Service(child, name))
    };
    let node = create_node("probe-rt", domain.domain())?;
    let heartbeats = HEARTBEAT.receiver(&node, 256)?;
    let states = JOINT_STATE.receiver(&node, 16)?;
    let sim = spawn(&["service", "sim", "--clock", "realtime", "--machine-ready"], "simulator")?;
    let controller = spawn(&["service", "controller", "--clock", "realtime"], "controller")?;
    let request = |op: sandcell_ipc::msg::DeviceOp| sandcell_ipc::msg::DeviceRequest {
        request_id: 1,
        op: op.code(),
        arg: 0,
    };
    SENSOR_COMMAND
        .client(&node)?
        .call(request(sandcell_ipc::msg::DeviceOp::Bias), Duration::from_secs(30))
        .context("biasing the simulator's sensor")?;
    ROBOT_COMMAND
        .client(&node)?
        .call(request(sandcell_ipc::msg::DeviceOp::Release), Duration::from_secs(30))
        .context("releasing the simulator's drives")?;
    // The controller holds the robot once joint states flow.
    let flowing = Instant::now() + Duration::from_secs(30);
    while states.receive()?.is_none() {
        anyhow::ensure!(Instant::now() < flowing, "the simulator publishes no joint state");
        states.wait(Duration::from_millis(50))?;
    }
    let newest =
        |heartbeats: &sandcell_ipc::port::Receiver<Heartbeat>| -> anyhow::Result<Vec<Heartbeat>> {
            let mut beats: Vec<Heartbeat> = Vec::new();
            while let Some(sample) = heartbeats.receive()? {
                let beat = *sample.payload();
                beats.retain(|b| b.pid != beat.pid);
                beats.push(beat);
            }
            Ok(beats)
        };
    std::thread::sleep(Duration::from_millis(300));
    let before = newest(&heartbeats)?;
    let usage_before = [process_usage(sim.0.id()), process_usage(controller.0.id())];
    let (mut phase, _, _) = measure(seconds, priority)?;
    let usage_after = [process_usage(sim.0.id()), process_usage(controller.0.id())];
    std::thread::sleep(Duration::from_millis(150));
    let after = newest(&heartbeats)?;
    phase.name = "cell".to_owned();
    for ((service, usage_before), usage_after) in
        [&sim, &controller].into_iter().zip(usage_before).zip(usage_after)
    {
        let pid = service.0.id();
        let (Some(first), Some(last)) =
            (before.iter().find(|b| b.pid == pid), after.iter().find(|b| b.pid == pid))
        else {
            anyhow::bail!("the {} sent no heartbeat during the measurement", service.1);
        };
        phase.cell.push(CellLoop {
            service: service.1.to_owned(),
            ticks: last.ticks - first.ticks,
            deadline_misses: last.deadline_misses - first.deadline_misses,
            max_late_ns: last.max_late_ns,
            slips: last.slips - first.slips,
            slipped_ns: last.slipped_ns - first.slipped_ns,
            minor_faults: usage_after.0 - usage_before.0,
            major_faults: usage_after.1 - usage_before.1,
            involuntary_switches: usage_after.2 - usage_before.2,
        });
    }
    drop(controller);
    drop(sim);
    drop(node);
    Ok(phase)
}

/// The measurement and its verdict for a person.
pub fn text(phases: &[Phase], facts: &HostFacts, verdict: &Verdict) -> String {
    let mut out = Vec::new();
    let scheduling = match facts.fifo_priority {
        Some(p) => format!("SCHED_FIFO {p}"),
        None => "normal scheduling (SCHED_FIFO refused)".to_owned(),
    };
    let locked = if facts.memory_locked { "memory locked" } else { "memory not locked" };
    out.push(format!("1 kHz wake-ups on absolute deadlines, {scheduling}, {locked}"));
    let mut header = format!(
        "{:<6} {:>7} {:>9} {:>9} {:>9} {:>10}",
        "phase", "ticks", "p99", "p99.9", "worst", "steal"
    );
    let mut edges = Vec::new();
    for (i, edge) in BUCKETS_US.iter().enumerate() {
        edges.push(if i == 0 { format!("<{edge}µs") } else { format!("<{}", us(*edge)) });
    }
    edges.push(format!("≥{}", us(*BUCKETS_US.last().unwrap_or(&0))));
    for edge in &edges {
        header.push_str(&format!(" {edge:>8}"));
    }
    out.push(header);
    for phase in phases {
        let l = &phase.lateness;
        let mut line = format!(
            "{:<6} {:>7} {:>9} {:>9} {:>9} {:>10}",
            phase.name,
            l.ticks,
            us(l.p99_ns / 1_000),
            us(l.p999_ns / 1_000),
            us(l.worst_ns / 1_000),
            phase.steal_ms.map_or_else(|| "-".to_owned(), |s| format!("{s:.0} ms")),
        );
        for count in &l.histogram {
            line.push_str(&format!(" {count:>8}"));
        }
        out.push(line);
    }
    out.push(format!("verdict: {}", verdict.summary));
    out.extend(verdict.attribution.iter().map(|a| format!("  {a}")));
    if !verdict.advice.is_empty() {
        out.push("what would help:".to_owned());
        out.extend(verdict.advice.iter().map(|a| format!("  - {a}")));
    }
    out.join("\n")
}

/// A duration in µs as a person reads it: `850µs`, `8.3ms`.
fn us(value: u64) -> String {
    if value < 1_000 { format!("{value}µs") } else { format!("{:.1}ms", value as f64 / 1_000.0) }
}

/// The host check before a realtime batch: 2 s alone, before the cell starts, the verdict as lines of
/// text, or as one JSON line (`"event": "host_check"`) for `sandcell run --json`.
pub fn preflight(json: bool) -> anyhow::Result<String> {
    let (phase, fifo_priority, memory_locked) = measure(2.0, 50)?;
    let facts = HostFacts { fifo_priority, memory_locked, ..host_facts() };
    let verdict = verdict(std::slice::from_ref(&phase), &facts);
    if json {
        return Ok(serde_json::json!({
            "event": "host_check", "seconds": phase.seconds,
            "worst_ms": ms(phase.lateness.worst_ns), "verdict": verdict,
        })
        .to_string());
    }
    let mut lines =
        vec![format!("host check (2 s; `sandcell probe rt` for more): {}", verdict.summary)];
    lines.extend(verdict.attribution.iter().chain(&verdict.advice).map(|l| format!("  {l}")));
    Ok(lines.join("\n"))
}

/// `sandcell probe rt`.
pub(crate) fn rt(args: RtArgs) -> anyhow::Result<()> {
    let (phases, facts) = check(&args)?;
    let verdict = verdict(&phases, &facts);
    if args.json {
        crate::common::emit(&serde_json::json!({
            "phases": phases, "host": facts, "verdict": verdict,
        }))
    } else {
        println!("{}", text(&phases, &facts, &verdict));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn phase(samples: &[(u64, u64)]) -> Phase {
        Phase {
            name: "alone".to_owned(),
            seconds: samples.len() as f64 / 1_000.0,
            lateness: Lateness::of(samples),
            steal_ms: Some(10.0),
            minor_faults: 0,
            involuntary_switches: 0,
            cell: Vec::new(),
        }
    }

    fn tuned() -> HostFacts {
        HostFacts {
            kernel: "6.12.0-rt #1 SMP PREEMPT_RT".to_owned(),
            preempt_rt: true,
            preemption: "rt".to_owned(),
            rt_runtime_us: Some(-1),
            governors: vec!["performance".to_owned()],
            isolated: "1".to_owned(),
            virtual_machine: false,
            cpus: 4,
            fifo_priority: Some(50),
            memory_locked: true,
        }
    }

    #[test]
    fn lateness_counts_buckets_quantiles_and_stalls() {
        let mut samples = vec![(20_000, 0); 998];
        samples.push((1_500_000, 1_000_000));
        samples.push((8_300_000, 0));
        let l = Lateness::of(&samples);
        assert_eq!(l.ticks, 1_000);
        assert_eq!(l.histogram[0], 998);
        assert_eq!(l.histogram[5], 1, "1.5 ms is in the < 2 ms bucket");
        assert_eq!(l.histogram[8], 1, "8.3 ms is in the < 10 ms bucket");
        assert_eq!(l.worst_ns, 8_300_000);
        assert_eq!(l.p99_ns, 50_000);
        assert_eq!(l.p999_ns, 2_000_000);
        assert_eq!(l.stalls.len(), 2);
        assert_eq!(l.stalled_ns(), (9_800_000, 1_000_000));
    }

    #[test]
    fn the_verdict_follows_the_worst_stall_through_the_cells_limits() {
        let cases = [
            (400_000, Level::Fit, "within the 1 ms tick"),
            (2_000_000, Level::LateTicks, "expect late ticks"),
            (4_000_000, Level::StaleStates, "limit for a joint state is 3 ms"),
            (
                8_300_000,
                Level::Watchdog,
                "stalled a 1 kHz thread by up to 8.3 ms; the drive watchdog is 5 ms: expect safe stops",
            ),
        ];
        for (worst, level, words) in cases {
            let v = verdict(&[phase(&[(10_000, 0), (worst, 0)])], &tuned());
            assert_eq!(v.level, level, "{worst} ns: {}", v.summary);
            assert!(v.summary.contains(words), "{worst} ns: {}", v.summary);
            assert!(v.advice.is_empty(), "a tuned host needs no advice: {:?}", v.advice);
        }
        // The worst of every phase counts.
        let v = verdict(&[phase(&[(10_000, 0)]), phase(&[(6_000_000, 0)])], &tuned());
        assert_eq!(v.level, Level::Watchdog);
    }

    #[test]
    fn the_attribution_splits_queued_from_unseen_time() {
        let v = verdict(&[phase(&[(3_000_000, 2_000_000), (2_000_000, 0)])], &tuned());
        let line = &v.attribution[0];
        assert!(line.contains("2 stall(s) over 1 ms, 5.0 ms in all"), "{line}");
        assert!(line.contains("2.0 ms waiting behind other tasks"), "{line}");
        assert!(line.contains("3.0 ms not run by anything this kernel sees"), "{line}");
        assert!(line.contains("steal time 10 ms"), "{line}");
    }

    #[test]
    fn an_untuned_virtual_machine_gets_every_piece_of_advice() {
        let facts = HostFacts {
            kernel: "6.18 #1 SMP PREEMPT_DYNAMIC".to_owned(),
            preempt_rt: false,
            preemption: "none".to_owned(),
            rt_runtime_us: Some(950_000),
            governors: Vec::new(),
            isolated: String::new(),
            virtual_machine: true,
            cpus: 2,
            fifo_priority: None,
            memory_locked: false,
        };
        let advice = verdict(&[phase(&[(8_300_000, 0)])], &facts).advice.join("\n");
        for words in [
            "not PREEMPT_RT",
            "preempt=none",
            "preempt=full",
            "sched_rt_runtime_us = 950000",
            "held off 50 ms in every second",
            "no CPU frequency governor",
            "isolcpus=1",
            "a virtual machine (2 CPUs)",
            "SCHED_FIFO was refused",
            "memlock",
        ] {
            assert!(advice.contains(words), "{words:?} missing from:\n{advice}");
        }
        let slow = HostFacts { governors: vec!["powersave".to_owned()], ..tuned() };
        let advice = verdict(&[phase(&[(10_000, 0)])], &slow).advice;
        assert_eq!(advice.len(), 1);
        assert!(advice[0].contains("powersave") && advice[0].contains("performance"));
    }

    #[test]
    fn the_text_shows_the_histogram_and_the_verdict() {
        let phases = [phase(&[(10_000, 0), (8_300_000, 0)])];
        let text = text(&phases, &tuned(), &verdict(&phases, &tuned()));
        assert!(text.contains("SCHED_FIFO 50, memory locked"), "{text}");
        assert!(text.contains("<50µs") && text.contains("≥20.0ms"), "{text}");
        assert!(text.contains("verdict: this host stalled"), "{text}");
        assert!(text.lines().any(|l| l.starts_with("alone") && l.contains("8.3ms")), "{text}");
    }
}
