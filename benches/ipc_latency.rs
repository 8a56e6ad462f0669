//! Cross-process latency, publish → receive, through iceoryx2 and through a Unix domain socket,
//! for a wrench sample and for clouds of 10 k to 2 M points. Prints a Markdown table.
//!
//! `cargo bench --bench ipc_latency` runs the full measurement (100,000 samples per iceoryx2
//! row); `cargo bench --bench ipc_latency -- --smoke` a short one that only checks it all works.

#[path = "summary.rs"]
mod summary;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::Duration;

use sandcell_ipc::testing::TestDomain;
use sandcell_probe::LatencyReport;

struct Row {
    transport: &'static str,
    wake: &'static str,
    payload: &'static str,
    points: usize,
    count: u64,
}

fn run(row: &Row) -> LatencyReport {
    let domain = TestDomain::new("bench");
    let socket = std::env::temp_dir().join(format!("sandcell-bench-{}.sock", std::process::id()));
    let points = row.points.to_string();
    let count = row.count.to_string();
    let socket_arg = socket.display().to_string();
    let mut common = vec![
        "--transport",
        row.transport,
        "--payload",
        row.payload,
        "--points",
        &points,
        "--count",
        &count,
    ];
    if row.transport == "uds" {
        common.extend(["--socket", &socket_arg]);
    }
    let spawn = |role: &str, extra: &[&str]| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
        command.arg("probe").arg(role).args(&common).args(extra);
        for (key, value) in domain.env() {
            command.env(key, value);
        }
        command.env("SANDCELL_LOG", "warn").stdout(Stdio::piped()).stderr(Stdio::inherit());
        command.spawn().expect("spawning the probe")
    };
    let wake = if row.transport == "uds" { "event" } else { row.wake };
    let mut sink = spawn("latency-sink", &["--wake", wake]);
    let mut lines = BufReader::new(sink.stdout.take().expect("stdout")).lines();
    let ready = lines.next().expect("sink output").expect("sink line");
    assert!(ready.contains("ready"), "sink said {ready}");
    // Clouds are paced more slowly: a subscriber buffers 4 clouds, so at 250 µs a stall of the
    // sink up to 1 ms loses nothing.
    let period_us = if row.points == 0 { "100" } else { "250" };
    let mut source = spawn("latency-source", &["--period-us", period_us]);
    let report = lines.next().expect("sink report").expect("sink line");
    assert!(source.wait().expect("source").success(), "source failed");
    assert!(sink.wait().expect("sink").success(), "sink failed");
    std::thread::sleep(Duration::from_millis(50));
    serde_json::from_str(&report).unwrap_or_else(|e| panic!("bad report {report}: {e}"))
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let n = |full: u64| if smoke { full.min(2_000) } else { full };
    let sizes = [
        ("wrench", 0usize),
        ("cloud", 10_000),
        ("cloud", 100_000),
        ("cloud", 1_000_000),
        ("cloud", 2_000_000),
    ];
    let mut rows = Vec::new();
    for wake in ["event", "spin"] {
        for (payload, points) in sizes {
            rows.push(Row { transport: "iceoryx2", wake, payload, points, count: n(100_000) });
        }
    }
    for (payload, points) in sizes {
        // A socket copies every byte twice; the largest payloads get fewer samples so the run
        // stays within minutes. The count is in the table.
        let count = match points {
            0 | 10_000 => 100_000,
            100_000 => 20_000,
            1_000_000 => 2_000,
            _ => 1_000,
        };
        rows.push(Row {
            transport: "uds",
            wake: "blocking read",
            payload,
            points,
            count: n(count).min(if smoke { 200 } else { u64::MAX }),
        });
    }

    println!(
        "| transport | wake-up | payload | bytes | samples | lost | p50 µs | p99 µs | max µs |"
    );
    println!("|---|---|---|---:|---:|---:|---:|---:|---:|");
    let mut p50 = std::collections::HashMap::new();
    for row in &rows {
        let report = run(row);
        let payload =
            if row.points == 0 { "wrench".to_owned() } else { format!("cloud {} pts", row.points) };
        println!(
            "| {} | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} |",
            row.transport,
            row.wake,
            payload,
            report.bytes,
            report.samples,
            report.lost,
            report.p50_us,
            report.p99_us,
            report.max_us
        );
        p50.insert((row.transport, row.wake, row.points), report.p50_us);
        if row.wake != "spin" {
            summary::row(
                &format!("IPC latency, {} ({})", row.transport, row.wake),
                &format!("{payload} ({} B), {} samples: p50 / p99", report.bytes, report.samples),
                &format!("{:.1} µs / {:.1} µs", report.p50_us, report.p99_us),
                if smoke {
                    "cargo bench --bench ipc_latency -- --smoke"
                } else {
                    "cargo bench --bench ipc_latency"
                },
            );
        }
    }
    if let (Some(iox), Some(uds)) =
        (p50.get(&("iceoryx2", "event", 2_000_000)), p50.get(&("uds", "blocking read", 2_000_000)))
    {
        println!(
            "\n2 M-point cloud, p50: iceoryx2 (event wake-up) {iox:.1} µs vs socket {uds:.1} µs: {:.0}× faster",
            uds / iox
        );
    }
}
