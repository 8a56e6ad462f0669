//! Whole batches as a user runs them (`sandcell run`, every service a process): wall time and
//! cell time per object in lockstep and in real time, idle and with both cores busy with other
//! work (`stress-ng --cpu 2`), the control ticks missed by the controller and the simulator, the
//! contact force and its error, the safe stops, and the peak memory of the whole process set
//! (the sum of every process's proportional set size, so shared memory counts once), and the size
//! of the batch's recordings (the supervisor records every batch, as a user's run does).
//!
//! `cargo bench --bench cell`: the default cell (three watch boxes, 45 s per face) in lockstep,
//! and the quick cell's watch box in real time, idle and loaded. `-- --smoke`: the quick cell in
//! lockstep, and 30 s of the quick cell in real time under load.

#[path = "common.rs"]
mod common;
#[path = "summary.rs"]
mod summary;

use common::{config_copy, stress_ng};

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use sandcell_ipc::msg::Heartbeat;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::HEARTBEAT;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;

/// One batch to run.
struct Run {
    label: &'static str,
    /// A config under `cells/`.
    config: &'static str,
    realtime: bool,
    loaded: bool,
    /// Stop the batch (SIGINT) after this long.
    limit: Option<Duration>,
}

/// What a run measured.
#[derive(Debug, Default)]
struct Outcome {
    finished: bool,
    /// (cell s, wall s) per object done.
    objects: Vec<(f64, f64)>,
    faces_passed: usize,
    inspections: usize,
    /// (mean force, RMS error) per sanded contact, N.
    contacts: Vec<(f64, f64)>,
    safe_stops: usize,
    /// Safe stops the host alone caused (late commands), recovered as host stalls.
    host_stalls: usize,
    /// The simulator's slips of cell time over its own stalls, and the time they left out, ms.
    slips: u64,
    slipped_ms: f64,
    /// Per 1 kHz service: (ticks, missed ticks, longest tick µs).
    ticks: BTreeMap<String, (u64, u64, f64)>,
    peak_pss_mib: f64,
    wall_s: f64,
    /// The batch's recordings (the supervisor records every batch), bytes.
    recorded_bytes: u64,
}

/// The processes whose parent is `pid`, and `pid`.
fn process_set(pid: u32) -> Vec<u32> {
    let mut set = vec![pid];
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(child) = entry.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{child}/stat")) else { continue };
        let ppid = stat.rsplit(')').next().and_then(|rest| rest.split_whitespace().nth(1));
        if ppid.and_then(|p| p.parse::<u32>().ok()) == Some(pid) {
            set.push(child);
        }
    }
    set
}

/// Proportional set size of `pid`, KiB.
fn pss_kib(pid: u32) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/smaps_rollup")).unwrap_or_default();
    text.lines()
        .find_map(|l| l.strip_prefix("Pss:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

fn run(spec: &Run) -> Option<Outcome> {
    let domain = TestDomain::new(spec.label);
    let load = if spec.loaded { Some(stress_ng()?) } else { None };
    let dir = std::env::temp_dir().join(format!("sandcell-bench-{}", domain.name()));
    std::fs::create_dir_all(&dir).expect("bench folder");
    let config = config_copy(spec.config, &dir, domain.name());
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.arg("run").arg("--config").arg(&config).arg("--new-batch");
    if spec.realtime {
        command.arg("--realtime");
    }
    for (key, value) in domain.env() {
        command.env(key, value);
    }
    let node = create_node("bench-cell", domain.domain()).expect("node");
    let heartbeats = HEARTBEAT.receiver(&node, 256).expect("heartbeats");
    let started = Instant::now();
    let errors = std::fs::File::create(dir.join("run.err")).expect("stderr file");
    let mut supervisor =
        command.stdout(Stdio::null()).stderr(errors).spawn().expect("sandcell run");
    let mut outcome = Outcome::default();
    // Per (service, pid): its newest heartbeat and its longest tick.
    let mut beats: BTreeMap<(String, u32), (Heartbeat, u64)> = BTreeMap::new();
    let mut interrupted = false;
    let status = loop {
        while let Ok(Some(sample)) = heartbeats.receive() {
            let beat = *sample.payload();
            let entry = beats.entry((beat.service.as_str().to_owned(), beat.pid)).or_default();
            *entry = (beat, entry.1.max(beat.max_tick_ns));
        }
        let pss: u64 = process_set(supervisor.id()).into_iter().map(pss_kib).sum();
        outcome.peak_pss_mib = outcome.peak_pss_mib.max(pss as f64 / 1024.0);
        if let Some(status) = supervisor.try_wait().expect("wait") {
            break status;
        }
        if !interrupted && spec.limit.is_some_and(|limit| started.elapsed() > limit) {
            // SAFETY: plain syscall on the process this benchmark started.
            unsafe { libc::kill(supervisor.id() as libc::pid_t, libc::SIGINT) };
            interrupted = true;
        }
        std::thread::sleep(Duration::from_millis(250));
    };
    outcome.wall_s = started.elapsed().as_secs_f64();
    drop(load);
    drop(heartbeats);
    drop(node);
    for ((service, _), (beat, max_ns)) in beats {
        let (ticks, missed) = (beat.ticks, beat.deadline_misses);
        outcome.slips += beat.slips;
        outcome.slipped_ms += beat.slipped_ns as f64 * 1e-6;
        if ticks == 0 || !matches!(service.as_str(), "sim" | "controller") {
            continue;
        }
        let entry = outcome.ticks.entry(service).or_default();
        entry.0 += ticks;
        entry.1 += missed;
        entry.2 = entry.2.max(max_ns as f64 / 1000.0);
    }
    let journal = std::fs::read_to_string(dir.join("state/journal.jsonl")).unwrap_or_default();
    for record in journal.lines().filter_map(|l| serde_json::from_str::<Record>(l).ok()) {
        match record {
            Record::ObjectDone { cell_s, wall_s, .. } => outcome.objects.push((cell_s, wall_s)),
            Record::FaceDone { passed: true, .. } => outcome.faces_passed += 1,
            Record::Inspected { .. } => outcome.inspections += 1,
            Record::Sanded { force_mean_n, force_rms_error_n, .. } => {
                outcome.contacts.push((force_mean_n, force_rms_error_n))
            }
            Record::Incident { what, .. }
                if what.starts_with(sandcell_supervisor::journal::HOST_STALL_PREFIX) =>
            {
                outcome.host_stalls += 1
            }
            Record::Incident { what, .. } if what.contains("segment") => outcome.safe_stops += 1,
            Record::BatchEnded { how, .. } => outcome.finished = how == "done",
            _ => {}
        }
    }
    outcome.recorded_bytes = std::fs::read_dir(dir.join("state/recordings"))
        .into_iter()
        .flatten()
        .filter_map(|e| e.ok()?.metadata().ok())
        .map(|m| m.len())
        .sum();
    if !(status.success() || interrupted) {
        let errors = std::fs::read_to_string(dir.join("run.err")).unwrap_or_default();
        let tail: Vec<&str> = errors.lines().rev().take(5).collect();
        println!("{}: `sandcell run` ended with {status}: {}", spec.label, tail.join(" / "));
    }
    let _ = std::fs::remove_dir_all(&dir);
    Some(outcome)
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let runs = if smoke {
        vec![
            Run {
                label: "lockstep quick cell",
                config: "quick.toml",
                realtime: false,
                loaded: false,
                limit: None,
            },
            Run {
                label: "real time quick cell, loaded, 30 s",
                config: "quick.toml",
                realtime: true,
                loaded: true,
                limit: Some(Duration::from_secs(30)),
            },
        ]
    } else {
        vec![
            Run {
                label: "lockstep default cell",
                config: "sim.toml",
                realtime: false,
                loaded: false,
                limit: None,
            },
            Run {
                label: "real time quick cell, idle",
                config: "quick.toml",
                realtime: true,
                loaded: false,
                limit: None,
            },
            Run {
                label: "real time quick cell, loaded",
                config: "quick.toml",
                realtime: true,
                loaded: true,
                limit: None,
            },
        ]
    };
    let command =
        if smoke { "cargo bench --bench cell -- --smoke" } else { "cargo bench --bench cell" };
    println!("## Whole batches\n");
    println!(
        "| run | objects done | faces passed / inspections | cell s per object | wall s per object \
         | contact force N (mean) | force RMS error N (mean) | safe stops | host stalls | slips (ms) \
         | controller ticks missed \
         | simulator ticks missed | longest tick µs (controller) | peak memory MiB (PSS) | wall s \
         | recorded MB |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for spec in &runs {
        let Some(o) = run(spec) else {
            println!("| {} | not run: stress-ng missing | | | | | | | | | | | | | | |", spec.label);
            continue;
        };
        let per_object = |f: fn(&(f64, f64)) -> f64| {
            if o.objects.is_empty() {
                "n/a".to_owned()
            } else {
                format!("{:.1}", mean(o.objects.iter().map(f)))
            }
        };
        let (cell, wall) = (per_object(|x| x.0), per_object(|x| x.1));
        let figure = |v: f64| if v.is_finite() { format!("{v:.2}") } else { "n/a".to_owned() };
        let force = figure(mean(o.contacts.iter().map(|c| c.0)));
        let rms = figure(mean(o.contacts.iter().map(|c| c.1)));
        let ticks = |s: &str| {
            o.ticks.get(s).map_or("n/a".to_owned(), |(n, missed, _)| format!("{missed} of {n}"))
        };
        let longest = o.ticks.get("controller").map_or("n/a".to_owned(), |t| format!("{:.0}", t.2));
        println!(
            "| {} | {}{} | {} / {} | {cell} | {wall} | {force} | {rms} | {} | {} | {} ({:.0}) | {} | {} | {longest} | {:.0} | {:.0} | {:.0} |",
            spec.label,
            o.objects.len(),
            if o.finished { "" } else { " (not finished)" },
            o.faces_passed,
            o.inspections,
            o.safe_stops,
            o.host_stalls,
            o.slips,
            o.slipped_ms,
            ticks("controller"),
            ticks("sim"),
            o.peak_pss_mib,
            o.wall_s,
            o.recorded_bytes as f64 / 1e6
        );
        let area = format!("batch, {}", spec.label);
        if !o.objects.is_empty() {
            summary::row(
                &area,
                "cell time / wall time per object",
                &format!("{cell} s / {wall} s"),
                command,
            );
        }
        if spec.realtime {
            summary::row(&area, "control ticks missed (controller)", &ticks("controller"), command);
            summary::row(
                &area,
                "contact force, RMS force error",
                &format!("{force} N, {rms} N"),
                command,
            );
            summary::row(
                &area,
                "safe stops / host stalls (all recovered unless not finished)",
                &format!("{} / {}", o.safe_stops, o.host_stalls),
                command,
            );
            summary::row(
                &area,
                "cell time slipped over the simulator's stalls",
                &format!("{} times, {:.0} ms", o.slips, o.slipped_ms),
                command,
            );
        }
        summary::row(
            &area,
            "peak memory of the process set (PSS)",
            &format!("{:.0} MiB", o.peak_pss_mib),
            command,
        );
    }
}
