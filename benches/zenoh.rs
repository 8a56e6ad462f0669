//! The cell on Zenoh, on this host's loopback: a router (`sandcell router`), a gateway joined to
//! it, and this process as the remote viewer (a Zenoh client of the router). Prints Markdown
//! tables.
//!
//! - The 1 kHz loop (simulator and controller in realtime, the robot held by the controller):
//!   joint state → command latency and ticks without a timely command, without and with the
//!   gateway forwarding every sample to a remote full-rate subscriber (same run, one after the
//!   other).
//! - Publish (iceoryx2, in the cell) → receive (Zenoh, here, through the router) latency of a
//!   wrench sample and of a cell state, p50/p99/max; the same monotonic clock on both ends.
//! - The gateway's CPU time per 1,000 forwarded samples.
//! - `cellscope plant`'s time from a gateway killed to its cell shown lost.
//!
//! `cargo bench --bench zenoh` or `cargo bench --bench zenoh -- --smoke`.

#[path = "common.rs"]
mod common;
#[path = "summary.rs"]
mod summary;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{Proc, quantiles};
use sandcell_ipc::msg::{CellState, DeviceOp, DeviceRequest};
use sandcell_ipc::runtime::{create_node, mono_now_ns};
use sandcell_ipc::services::{
    CELL_STATE, JOINT_COMMAND, JOINT_STATE, ROBOT_COMMAND, SENSOR_COMMAND,
};
use sandcell_ipc::testing::TestDomain;
use zenoh::Wait as _;

struct Dir(PathBuf);

impl Drop for Dir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn sandcell(domain: &TestDomain, args: &[&str]) -> Proc {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.args(args).stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::inherit());
    command.envs(domain.env()).env("SANDCELL_LOG", "warn");
    Proc(command.spawn().expect("spawn sandcell"))
}

/// CPU time (user + system) of a process so far.
fn cpu_time(pid: u32) -> Duration {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let fields: Vec<&str> =
        stat.rsplit_once(')').map_or("", |(_, rest)| rest).split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
    Duration::from_micros((ticks(11) + ticks(12)) * 1_000_000 / hz)
}

/// One run of the 1 kHz loop.
struct LoopRun {
    /// State → command latency quantiles, µs.
    latency: (f64, f64, f64),
    /// The share of ticks without a timely command.
    late: f64,
    /// With the gateway: samples the remote subscriber received, and the gateway's CPU time.
    forwarded: Option<(u64, Duration)>,
}

/// The 1 kHz loop for `ticks`, the simulator and the controller at SCHED_FIFO with `rt`; with
/// `gateway` (its config), the gateway (normal scheduling) forwards every sample to a remote
/// subscriber here.
fn control_loop(
    domain: &TestDomain,
    dir: &Path,
    ticks: u64,
    rt: bool,
    gateway: Option<&str>,
) -> LoopRun {
    let sim_config = dir.join("sim.toml");
    std::fs::write(&sim_config, format!("clock = \"realtime\"\n[realtime]\nenabled = {rt}\n"))
        .unwrap();
    let max = (ticks + 4000).to_string();
    let sim_arg = sim_config.display().to_string();
    let _sim = sandcell(
        domain,
        &["service", "sim", "--config", &sim_arg, "--max-ticks", &max, "--machine-ready"],
    );
    let mut controller_args = vec!["service", "controller"];
    if !rt {
        controller_args.push("--no-realtime");
    }
    let _controller = sandcell(domain, &controller_args);
    let node = create_node("zenohbench", domain.domain()).unwrap();
    let states = JOINT_STATE.receiver(&node, 1024).unwrap();
    let commands = JOINT_COMMAND.receiver(&node, 1024).unwrap();
    let device = |op: DeviceOp| DeviceRequest { request_id: 1, op: op.code(), arg: 0 };
    SENSOR_COMMAND
        .client(&node)
        .unwrap()
        .call(device(DeviceOp::Bias), Duration::from_secs(20))
        .unwrap();
    ROBOT_COMMAND
        .client(&node)
        .unwrap()
        .call(device(DeviceOp::Release), Duration::from_secs(20))
        .unwrap();
    // The gateway and a remote subscriber of every forwarded sample.
    let gateway_proc =
        gateway.map(|config| sandcell(domain, &["service", "gateway", "--config", config]));
    let viewer = gateway.map(|_| viewer_session(dir));
    let received = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let _subscriber = viewer.as_ref().map(|session| {
        let received = std::sync::Arc::clone(&received);
        session
            .declare_subscriber("sandcell/bench/**")
            .callback(move |_| {
                received.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            })
            .wait()
            .unwrap()
    });
    std::thread::sleep(Duration::from_millis(1500));
    while states.receive().unwrap().is_some() {}
    while commands.receive().unwrap().is_some() {}
    let cpu_before = gateway_proc.as_ref().map(|p| cpu_time(p.0.id()));
    let received_before = received.load(std::sync::atomic::Ordering::Relaxed);
    let mut published = std::collections::HashMap::new();
    let mut answered = std::collections::HashMap::new();
    let mut seen = 0;
    let deadline = Instant::now() + Duration::from_secs(ticks / 1000 + 30);
    while seen < ticks && Instant::now() < deadline {
        while let Some(s) = states.receive().unwrap() {
            published.insert(s.payload().tick, s.payload().stamp.publish_mono_ns);
            seen += 1;
        }
        while let Some(c) = commands.receive().unwrap() {
            answered.insert(c.payload().tick, c.payload().stamp.publish_mono_ns);
        }
        states.wait(Duration::from_millis(5)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(20));
    while let Some(c) = commands.receive().unwrap() {
        answered.insert(c.payload().tick, c.payload().stamp.publish_mono_ns);
    }
    let forwarded = gateway_proc.as_ref().map(|p| {
        let cpu = cpu_time(p.0.id()) - cpu_before.unwrap_or_default();
        (received.load(std::sync::atomic::Ordering::Relaxed) - received_before, cpu)
    });
    let (mut latencies, mut late) = (Vec::new(), 0u64);
    for (tick, sent) in &published {
        match answered.get(tick) {
            Some(&command) => {
                let latency = command.saturating_sub(*sent);
                if latency > 1_000_000 {
                    late += 1;
                }
                latencies.push(latency);
            }
            None => late += 1,
        }
    }
    LoopRun {
        latency: quantiles(latencies),
        late: late as f64 / published.len().max(1) as f64,
        forwarded,
    }
}

/// This process as the remote viewer: a client of the router whose endpoint is in `dir`.
fn viewer_session(dir: &Path) -> zenoh::Session {
    let endpoint = std::fs::read_to_string(dir.join("router")).unwrap();
    sandcell_gateway::session::ToolSession { connect: vec![endpoint], ..Default::default() }
        .open()
        .unwrap()
}

fn gateway_config(dir: &Path, router: &str, rate_hz: f64) -> String {
    let path = dir.join(format!("gateway-{rate_hz}.toml"));
    std::fs::write(
        &path,
        format!(
            "name = \"bench\"\n[zenoh]\nmode = \"client\"\nconnect = [\"{router}\"]\n\
             [streams]\nrate-hz = {rate_hz}\nclouds = false\n"
        ),
    )
    .unwrap();
    path.display().to_string()
}

/// Publish → remote receive latency of the wrench (forwarded at 1 kHz from a running sim) and
/// of a cell state published here: µs quantiles of each.
fn latency(
    domain: &TestDomain,
    dir: &Path,
    config: &str,
    samples: usize,
) -> ((f64, f64, f64), (f64, f64, f64)) {
    let sim_config = dir.join("sim-latency.toml");
    std::fs::write(&sim_config, "clock = \"realtime\"\n[realtime]\nenabled = false\n").unwrap();
    let sim_arg = sim_config.display().to_string();
    let _sim = sandcell(domain, &["service", "sim", "--config", &sim_arg, "--machine-ready"]);
    let _gateway = sandcell(domain, &["service", "gateway", "--config", config]);
    let session = viewer_session(dir);
    let wrenches = session.declare_subscriber("sandcell/bench/sensor/wrench").wait().unwrap();
    let states = session.declare_subscriber("sandcell/bench/supervisor/cell_state").wait().unwrap();
    let node = create_node("zenohbench-states", domain.domain()).unwrap();
    let mut sender = CELL_STATE.sender(&node).unwrap();
    let stamp_of = |sample: &zenoh::sample::Sample| -> Option<u64> {
        let value: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes()).ok()?;
        value["stamp"]["publish_mono_ns"].as_u64()
    };
    // Warm up: the first samples find the routes being made.
    let warm = Instant::now() + Duration::from_secs(2);
    while Instant::now() < warm {
        let _ = wrenches.recv_timeout(Duration::from_millis(10));
    }
    let mut wrench_ns = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while wrench_ns.len() < samples && Instant::now() < deadline {
        if let Ok(Some(sample)) = wrenches.recv_timeout(Duration::from_millis(50))
            && let Some(sent) = stamp_of(&sample)
        {
            wrench_ns.push(mono_now_ns().saturating_sub(sent));
        }
    }
    // A subscription not drained holds the session's other ones up: the wrench's goes first.
    drop(wrenches);
    // Cell states, 20 ms apart, each unlike the last (the gateway publishes on change), matched
    // by their attempt number as they arrive.
    let count = samples.min(250);
    let mut sent_at = std::collections::HashMap::new();
    let mut state_ns = Vec::new();
    let mut take = |sample: zenoh::sample::Sample,
                    sent_at: &mut std::collections::HashMap<u64, u64>| {
        let Ok(value) = serde_json::from_slice::<serde_json::Value>(&sample.payload().to_bytes())
        else {
            return;
        };
        // The first arrival of each (the gateway repeats the newest every 500 ms).
        if let Some(sent) = value["attempt"].as_u64().and_then(|a| sent_at.remove(&a)) {
            state_ns.push(mono_now_ns().saturating_sub(sent));
        }
    };
    for attempt in 1..=count as u64 {
        sent_at.insert(attempt, mono_now_ns());
        sender.send(CellState { attempt: attempt as u32, ..CellState::default() }).unwrap();
        let next = Instant::now() + Duration::from_millis(20);
        while let Ok(Some(sample)) =
            states.recv_timeout(next.saturating_duration_since(Instant::now()))
        {
            take(sample, &mut sent_at);
        }
    }
    while let Ok(Some(sample)) = states.recv_timeout(Duration::from_millis(500)) {
        take(sample, &mut sent_at);
    }
    println!("(cell states: {} of {count} received)", state_ns.len());
    (quantiles(wrench_ns), quantiles(state_ns))
}

/// From a gateway killed to `cellscope plant` (refreshing every 100 ms) showing its cell lost,
/// `runs` times: ms.
fn time_to_lost(domain: &TestDomain, dir: &Path, config: &str, runs: usize) -> Vec<f64> {
    let endpoint = std::fs::read_to_string(dir.join("router")).unwrap();
    let mut plant = Proc(
        Command::new(env!("CARGO_BIN_EXE_cellscope"))
            .args(["--zenoh", &endpoint, "plant", "--json", "--refresh-ms", "100"])
            .env("SANDCELL_LOG", "warn")
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let (tx, frames) = std::sync::mpsc::channel::<serde_json::Value>();
    let stdout = plant.0.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(serde_json::from_str(&line).unwrap_or_default()).is_err() {
                break;
            }
        }
    });
    let node = create_node("zenohbench-lost", domain.domain()).unwrap();
    let mut sender = CELL_STATE.sender(&node).unwrap();
    let status =
        |frame: &serde_json::Value| frame["cells"][0]["status"].as_str().map(str::to_owned);
    let mut lost_ms = Vec::new();
    for _ in 0..runs {
        let gateway = sandcell(domain, &["service", "gateway", "--config", config]);
        // Up: its token, and a state every 500 ms (a supervisor's, here this process's).
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            sender.send(CellState::default()).unwrap();
            if frames
                .recv_timeout(Duration::from_millis(200))
                .ok()
                .as_ref()
                .and_then(status)
                .as_deref()
                == Some("up")
            {
                break;
            }
            assert!(Instant::now() < deadline, "the cell never showed up");
        }
        // SAFETY: kill has no memory preconditions; the gateway is this benchmark's child.
        unsafe { libc::kill(gateway.0.id() as i32, libc::SIGKILL) };
        let killed = Instant::now();
        drop(gateway);
        loop {
            let frame = frames.recv_timeout(Duration::from_secs(10)).expect("plant frames");
            if status(&frame).as_deref() == Some("lost") {
                lost_ms.push(killed.elapsed().as_secs_f64() * 1e3);
                break;
            }
        }
    }
    lost_ms
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let command =
        if smoke { "cargo bench --bench zenoh -- --smoke" } else { "cargo bench --bench zenoh" };
    let dir =
        Dir(std::env::temp_dir().join(format!("sandcell-zenoh-bench-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).unwrap();
    let router_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    std::fs::write(dir.0.join("router"), &router_endpoint).unwrap();
    let _router = Proc(
        Command::new(env!("CARGO_BIN_EXE_sandcell"))
            .args(["router", "--listen", &router_endpoint])
            .env("SANDCELL_LOG", "warn")
            .spawn()
            .unwrap(),
    );
    let full_rate = gateway_config(&dir.0, &router_endpoint, 1000.0);

    let ticks = if smoke { 2_000 } else { 60_000 };
    println!("## The 1 kHz loop without and with the gateway (realtime clock), {ticks} ticks\n");
    println!(
        "| loop scheduling | gateway | p50 µs | p99 µs | max µs | ticks without a timely command | forwarded samples | gateway CPU per 1,000 |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    for (rt, with) in [(false, false), (false, true), (true, false), (true, true)] {
        let domain = TestDomain::new("zbloop");
        let scheduling = if rt { "SCHED_FIFO 50" } else { "normal" };
        let LoopRun { latency: (p50, p99, max), late, forwarded } =
            control_loop(&domain, &dir.0, ticks, rt, with.then_some(full_rate.as_str()));
        let (count, cpu) = forwarded.unwrap_or_default();
        let per_thousand =
            if count > 0 { cpu.as_secs_f64() * 1e3 * 1000.0 / count as f64 } else { 0.0 };
        println!(
            "| {scheduling} | {} | {p50:.1} | {p99:.1} | {max:.1} | {:.3} % | {} | {} |",
            if with { "every sample to a remote subscriber" } else { "none" },
            100.0 * late,
            if with { count.to_string() } else { "-".into() },
            if with { format!("{per_thousand:.1} ms") } else { "-".into() },
        );
        summary::row(
            &format!(
                "1 kHz loop, {scheduling}, {}",
                if with { "gateway forwarding every sample" } else { "no gateway" }
            ),
            &format!("{ticks} ticks: state → command p50 / p99; ticks without a timely command"),
            &format!("{p50:.1} µs / {p99:.1} µs; {:.3} %", 100.0 * late),
            command,
        );
        if with && rt {
            summary::row(
                "gateway",
                "CPU time per 1,000 forwarded samples",
                &format!("{per_thousand:.1} ms"),
                command,
            );
        }
    }

    let samples = if smoke { 200 } else { 5_000 };
    let domain = TestDomain::new("zblat");
    let (wrench, state) = latency(&domain, &dir.0, &full_rate, samples);
    println!(
        "\n## Publish (iceoryx2, in the cell) → receive (Zenoh, through the router), loopback\n"
    );
    println!("| sample | p50 µs | p99 µs | max µs |");
    println!("|---|---:|---:|---:|");
    for (label, (p50, p99, max)) in [("wrench (1 kHz stream)", wrench), ("cell state", state)] {
        println!("| {label} | {p50:.0} | {p99:.0} | {max:.0} |");
        summary::row(
            "Zenoh gateway",
            &format!("{label}: publish → remote receive p50 / p99"),
            &format!("{p50:.0} µs / {p99:.0} µs"),
            command,
        );
    }
    drop(domain);

    let runs = if smoke { 2 } else { 10 };
    let domain = TestDomain::new("zblost");
    let lost = time_to_lost(&domain, &dir.0, &full_rate, runs);
    let (p50, _, max) = quantiles(lost.iter().map(|ms| (ms * 1e6) as u64).collect());
    println!(
        "\n## A gateway killed → `cellscope plant` shows its cell lost ({runs} runs, refresh 100 ms)\n"
    );
    println!("| p50 ms | max ms |");
    println!("|---:|---:|");
    println!("| {:.0} | {:.0} |", p50 / 1000.0, max / 1000.0);
    summary::row(
        "plant view",
        &format!("gateway killed → cell shown lost, {runs} runs: p50 / max"),
        &format!("{:.0} ms / {:.0} ms", p50 / 1000.0, max / 1000.0),
        command,
    );
}
