//! Recording a whole batch: the quick cell in lockstep at full speed with the supervisor's
//! recorder on and off, alternately in one run, and what the recording holds.
//!
//! - per run: wall and cell time per object, the cell's speed-up (cell s per wall s), the
//!   samples the recorder missed, the recorder's CPU time;
//! - the recording's size per second of cell time, and per channel (messages, bytes as written,
//!   bytes alone in a file of its own with the recorder's compression);
//! - the same samples in other layouts and compressions, each written again from the recording:
//!   the layout before (a JSON copy of every sample beside its raw copy) uncompressed and with
//!   zstd, and the recorder's layout (raw, JSON views) without compression, lz4 and zstd levels
//!   1 and 3, with the time each took to write.
//!
//! - in real time, 40 s of the quick cell with recording off and on, twice: the controller's
//!   ticks, deadline misses and longest tick, the simulator's slips.
//!
//! `cargo bench --bench recording`: two runs of each; `-- --smoke`: one lockstep run of each.

#[path = "common.rs"]
mod common;
#[path = "summary.rs"]
mod summary;

use std::collections::BTreeMap;
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use sandcell_cellscope::recording;
use sandcell_ipc::msg::Heartbeat;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::HEARTBEAT;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;

/// What one batch measured.
#[derive(Debug, Default)]
struct Outcome {
    /// (cell s, wall s) per object.
    objects: Vec<(f64, f64)>,
    faces_passed: usize,
    recordings: Vec<PathBuf>,
    missing: u64,
    recorder_cpu_s: Option<f64>,
    /// The controller's (ticks, deadline misses, longest tick µs), and the simulator's slips.
    controller: (u64, u64, f64),
    slips: u64,
}

/// A batch of the quick cell: in lockstep to its end, or `realtime` for that long.
fn run(dir: &Path, record: bool, realtime: Option<std::time::Duration>) -> Outcome {
    let domain = TestDomain::new(if record { "recon" } else { "recoff" });
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir_all(dir).expect("bench folder");
    let config = common::config_copy("quick.toml", dir, domain.name());
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.arg("run").arg("--config").arg(&config).arg("--new-batch");
    if !record {
        command.arg("--no-record");
    }
    if realtime.is_some() {
        command.arg("--realtime");
    }
    let node = create_node("bench-recording", domain.domain()).expect("node");
    let heartbeats = HEARTBEAT.receiver(&node, 256).expect("heartbeats");
    let started = Instant::now();
    let mut child = command
        .envs(domain.env())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("sandcell run");
    let mut outcome = Outcome::default();
    let mut beats: BTreeMap<String, (Heartbeat, u64)> = BTreeMap::new();
    let mut interrupted = false;
    let status = loop {
        while let Ok(Some(sample)) = heartbeats.receive() {
            let beat = *sample.payload();
            let entry = beats.entry(beat.service.as_str().to_owned()).or_default();
            *entry = (beat, entry.1.max(beat.max_tick_ns));
        }
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if !interrupted && realtime.is_some_and(|limit| started.elapsed() > limit) {
            // SAFETY: plain syscall on the process this benchmark started.
            unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
            interrupted = true;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    if let Some((beat, max_ns)) = beats.get("controller") {
        outcome.controller = (beat.ticks, beat.deadline_misses, *max_ns as f64 / 1000.0);
    }
    outcome.slips = beats.get("sim").map_or(0, |(beat, _)| beat.slips);
    if !(status.success() || interrupted) {
        println!("`sandcell run` ended with {status} (logs in {})", dir.display());
    }
    let journal = std::fs::read_to_string(dir.join("state/journal.jsonl")).unwrap_or_default();
    for record in journal.lines().filter_map(|l| serde_json::from_str::<Record>(l).ok()) {
        match record {
            Record::ObjectDone { cell_s, wall_s, .. } => outcome.objects.push((cell_s, wall_s)),
            Record::FaceDone { passed: true, .. } => outcome.faces_passed += 1,
            _ => {}
        }
    }
    let log = std::fs::read_to_string(dir.join("state/logs/recorder.log")).unwrap_or_default();
    for line in log.lines() {
        if let Some(missing) = line.split("missing=").nth(1) {
            outcome.missing += missing.trim().parse::<u64>().unwrap_or(0);
        }
        if let Some(cpu) = line.split("cpu_s=").nth(1) {
            outcome.recorder_cpu_s = cpu.split_whitespace().next().and_then(|v| v.parse().ok());
        }
    }
    let folder = dir.join("state/recordings");
    outcome.recordings = std::fs::read_dir(&folder)
        .map(|e| e.filter_map(Result::ok).map(|e| e.path()).collect())
        .unwrap_or_default();
    outcome.recordings.sort();
    outcome
}

/// How to write the samples again.
#[derive(Debug, Clone, Copy)]
enum Layout {
    /// A JSON copy of every sample beside its raw copy.
    Before,
    /// The recorder's: raw channels and JSON views, clouds once.
    Recorder,
}

/// Writes `messages` into `path` in `layout` with `compression` (level for zstd); bytes and
/// seconds.
fn rewrite(
    messages: &[&mcap::Message<'_>],
    path: &Path,
    layout: Layout,
    compression: Option<mcap::Compression>,
    level: u32,
) -> (u64, f64) {
    let started = Instant::now();
    let file = std::fs::File::create(path).expect("rewrite file");
    let mut writer = mcap::WriteOptions::new()
        .compression(compression)
        .compression_level(level)
        .compression_threads(0)
        .chunk_size(Some(4 << 20))
        .disable_seeking(true)
        .create(BufWriter::with_capacity(1 << 20, file))
        .expect("writer");
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    let mut channel = |writer: &mut mcap::Writer<_>, topic: &str, encoding: &str| -> u16 {
        if let Some(id) = channels.get(topic) {
            return *id;
        }
        let schema = writer.add_schema(topic, "jsonschema", b"{}").expect("schema");
        let id = writer.add_channel(schema, topic, encoding, &BTreeMap::new()).expect("channel");
        channels.insert(topic.to_owned(), id);
        id
    };
    for message in messages {
        let header = |channel_id| mcap::records::MessageHeader {
            channel_id,
            sequence: message.sequence,
            log_time: message.log_time,
            publish_time: message.publish_time,
        };
        match layout {
            Layout::Recorder => {
                let id =
                    channel(&mut writer, &message.channel.topic, &message.channel.message_encoding);
                writer.write_to_known_channel(&header(id), &message.data).expect("write");
            }
            Layout::Before => {
                let Some(sample) = recording::raw_sample(message).expect("sample") else {
                    continue;
                };
                let service = sample.service.to_owned();
                let view = recording::view_of(&service, &sample.bytes).expect("a sample");
                let json = channel(&mut writer, &service, "json");
                writer.write_to_known_channel(&header(json), view.to_string().as_bytes()).unwrap();
                let raw = channel(&mut writer, &format!("{service}/raw"), "sandcell/raw");
                writer.write_to_known_channel(&header(raw), &sample.bytes).expect("write");
            }
        }
    }
    let mut inner = {
        writer.finish().expect("finish");
        writer.into_inner()
    };
    inner.flush().expect("flush");
    drop(inner);
    let bytes = std::fs::metadata(path).map_or(0, |m| m.len());
    (bytes, started.elapsed().as_secs_f64())
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    if n == 0 { f64::NAN } else { sum / n as f64 }
}

fn main() {
    let smoke = std::env::args().any(|a| a == "--smoke");
    let command = if smoke {
        "cargo bench --bench recording -- --smoke"
    } else {
        "cargo bench --bench recording"
    };
    let dir = std::env::temp_dir().join(format!("sandcell-bench-recording-{}", std::process::id()));
    let order: &[bool] = if smoke { &[false, true] } else { &[false, true, false, true] };
    println!("## Recording a batch\n");
    println!("`{command}`: the quick cell in lockstep, recording off and on in turn.\n");
    println!(
        "| run | faces passed | cell s per object | wall s per object | cell s per wall s \
         | samples missed | recorder CPU s | recording MB | kB per cell s |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    let mut kept: Option<(PathBuf, f64)> = None;
    let mut speed: BTreeMap<bool, Vec<f64>> = BTreeMap::new();
    let mut rates = Vec::new();
    for (i, &record) in order.iter().enumerate() {
        let run_dir = dir.join(format!("run{i}"));
        let o = run(&run_dir, record, None);
        let cell = mean(o.objects.iter().map(|x| x.0));
        let wall = mean(o.objects.iter().map(|x| x.1));
        speed.entry(record).or_default().push(cell / wall);
        let bytes: u64 =
            o.recordings.iter().filter_map(|f| std::fs::metadata(f).ok()).map(|m| m.len()).sum();
        let cell_total: f64 = o.objects.iter().map(|x| x.0).sum();
        let rate = bytes as f64 / 1e3 / cell_total;
        if record {
            rates.push(rate);
        }
        println!(
            "| recording {} | {} | {cell:.1} | {wall:.1} | {:.1} | {} | {} | {} | {} |",
            if record { "on" } else { "off" },
            o.faces_passed,
            cell / wall,
            if record { o.missing.to_string() } else { "n/a".into() },
            o.recorder_cpu_s.map_or("n/a".into(), |c| format!("{c:.1}")),
            if record { format!("{:.0}", bytes as f64 / 1e6) } else { "n/a".into() },
            if record { format!("{rate:.0}") } else { "n/a".into() },
        );
        if record && let Some(file) = o.recordings.first() {
            let keep = dir.join("kept.mcap");
            std::fs::rename(file, &keep).expect("keep the recording");
            kept = Some((keep, cell_total));
        }
        let _ = std::fs::remove_dir_all(&run_dir);
    }
    let on = mean(speed.get(&true).into_iter().flatten().copied());
    let off = mean(speed.get(&false).into_iter().flatten().copied());
    println!(
        "\nSpeed-up with recording on / off: {on:.1}× / {off:.1}× ({:+.1} %)\n",
        (on / off - 1.0) * 100.0
    );
    summary::row(
        "recording",
        "lockstep quick cell, cell s per wall s, recording on / off",
        &format!("{on:.1} / {off:.1}"),
        command,
    );
    summary::row(
        "recording",
        "recording size, quick cell, every topic (zstd)",
        &format!("{:.0} kB per s of cell time", mean(rates.iter().copied())),
        command,
    );
    if !smoke {
        println!("### Real time: the 1 kHz loop with recording on and off\n");
        println!(
            "| run | controller ticks | deadline misses | longest tick µs | simulator slips \
             | samples missed | recording MB |"
        );
        println!("|---|---:|---:|---:|---:|---:|---:|");
        for record in [false, true, false, true] {
            let run_dir = dir.join("realtime");
            let o = run(&run_dir, record, Some(std::time::Duration::from_secs(40)));
            let bytes: u64 = o
                .recordings
                .iter()
                .filter_map(|f| std::fs::metadata(f).ok())
                .map(|m| m.len())
                .sum();
            println!(
                "| recording {}, 40 s | {} | {} | {:.0} | {} | {} | {} |",
                if record { "on" } else { "off" },
                o.controller.0,
                o.controller.1,
                o.controller.2,
                o.slips,
                if record { o.missing.to_string() } else { "n/a".into() },
                if record { format!("{:.0}", bytes as f64 / 1e6) } else { "n/a".into() },
            );
            let _ = std::fs::remove_dir_all(&run_dir);
        }
        println!();
    }
    let Some((file, cell_s)) = kept else {
        println!("no recording to look into");
        return;
    };
    let bytes = std::fs::read(&file).expect("the recording");
    let read = recording::read(&file, &bytes).expect("readable");
    // Per channel: messages, bytes as written, bytes alone in a zstd file.
    let mut by_channel: BTreeMap<&str, Vec<&mcap::Message<'_>>> = BTreeMap::new();
    for message in &read.messages {
        by_channel.entry(message.channel.topic.as_str()).or_default().push(message);
    }
    println!("### Per channel (one recording, {cell_s:.0} s of cell time)\n");
    println!("| channel | messages | MB as sampled | MB zstd | kB per cell s |");
    println!("|---|---:|---:|---:|---:|");
    let alone = dir.join("channel.mcap");
    for (topic, messages) in &by_channel {
        let raw: usize = messages.iter().map(|m| m.data.len()).sum();
        let (size, _) =
            rewrite(messages, &alone, Layout::Recorder, Some(mcap::Compression::Zstd), 1);
        println!(
            "| {topic} | {} | {:.2} | {:.2} | {:.1} |",
            messages.len(),
            raw as f64 / 1e6,
            size as f64 / 1e6,
            size as f64 / 1e3 / cell_s
        );
    }
    println!("\n### Layouts and compressions (the same samples written again)\n");
    println!("| layout | compression | MB | kB per cell s | write s | MB/s written |");
    println!("|---|---|---:|---:|---:|---:|");
    let options: Vec<(&str, Layout, &str, Option<mcap::Compression>, u32)> = vec![
        ("JSON of every sample + raw (before)", Layout::Before, "none", None, 0),
        (
            "JSON of every sample + raw (before)",
            Layout::Before,
            "zstd 1",
            Some(mcap::Compression::Zstd),
            1,
        ),
        ("raw + JSON views (recorder)", Layout::Recorder, "none", None, 0),
        ("raw + JSON views (recorder)", Layout::Recorder, "lz4", Some(mcap::Compression::Lz4), 0),
        (
            "raw + JSON views (recorder)",
            Layout::Recorder,
            "zstd 1",
            Some(mcap::Compression::Zstd),
            1,
        ),
        (
            "raw + JSON views (recorder)",
            Layout::Recorder,
            "zstd 3",
            Some(mcap::Compression::Zstd),
            3,
        ),
    ];
    let options = if smoke { options.into_iter().skip(4).take(1).collect() } else { options };
    let again = dir.join("again.mcap");
    let all: Vec<&mcap::Message<'_>> = read.messages.iter().collect();
    let uncompressed: usize = all.iter().map(|m| m.data.len()).sum();
    for (layout_name, layout, compression, c, level) in options {
        let (size, seconds) = rewrite(&all, &again, layout, c, level);
        println!(
            "| {layout_name} | {compression} | {:.0} | {:.0} | {seconds:.1} | {:.0} |",
            size as f64 / 1e6,
            size as f64 / 1e3 / cell_s,
            uncompressed as f64 / 1e6 / seconds
        );
    }
    println!("\n### What lossless compression could reach on the 1 kHz streams\n");
    println!(
        "zstd level 3 on blocks of 5,000 samples of one stream: as they are, and split into byte \
         columns after XOR with the previous sample (each 8-byte word), the best transform tried.\n"
    );
    println!(
        "| channel | samples | kB per cell s, as they are | kB per cell s, byte columns + XOR |"
    );
    println!("|---|---:|---:|---:|");
    let (mut plain_total, mut columns_total) = (0usize, 0usize);
    for (topic, messages) in &by_channel {
        let Some(service) = topic.strip_suffix("/raw") else { continue };
        let size = messages.first().map_or(0, |m| m.data.len());
        if !STREAMS.contains(&service) || size % 8 != 0 {
            continue;
        }
        let (plain, columns) = lossless_floor(messages, size);
        plain_total += plain;
        columns_total += columns;
        println!(
            "| {topic} | {} | {:.0} | {:.0} |",
            messages.len(),
            plain as f64 / 1e3 / cell_s,
            columns as f64 / 1e3 / cell_s
        );
    }
    println!(
        "| the four streams | | {:.0} | {:.0} |",
        plain_total as f64 / 1e3 / cell_s,
        columns_total as f64 / 1e3 / cell_s
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The 1 kHz streams.
const STREAMS: &[&str] = &[
    "sandcell/robot/joint_state",
    "sandcell/robot/joint_command",
    "sandcell/sensor/wrench",
    "sandcell/controller/status",
];

/// Bytes after zstd 3 of `messages` (each `size` bytes) in blocks of 5,000: as they are, and as
/// byte columns of each sample XOR-ed with the one before.
fn lossless_floor(messages: &[&mcap::Message<'_>], size: usize) -> (usize, usize) {
    let (mut plain, mut columns) = (0, 0);
    for block in messages.chunks(5000) {
        let rows: Vec<&[u8]> =
            block.iter().map(|m| &m.data[..]).filter(|d| d.len() == size).collect();
        let joined: Vec<u8> = rows.concat();
        plain += zstd::bulk::compress(&joined, 3).expect("zstd").len();
        let mut transposed = vec![0u8; joined.len()];
        for (r, row) in rows.iter().enumerate() {
            for word in 0..size / 8 {
                let at = word * 8;
                let mut value = u64::from_le_bytes(row[at..at + 8].try_into().expect("8 bytes"));
                if r > 0 {
                    value ^=
                        u64::from_le_bytes(rows[r - 1][at..at + 8].try_into().expect("8 bytes"));
                }
                for (b, byte) in value.to_le_bytes().iter().enumerate() {
                    transposed[(at + b) * rows.len() + r] = *byte;
                }
            }
        }
        columns += zstd::bulk::compress(&transposed, 3).expect("zstd").len();
    }
    (plain, columns)
}
