//! Every batch recorded: the supervisor's recorder writes a quick batch in lockstep into the
//! state folder, a new part per size limit, and is killed once (SIGKILL) and restarted mid-batch.
//! Afterwards every file names the journal's batch; the killed one is read up to its last
//! complete chunk and `cellscope info` says so; no 1 kHz sample is missing within or between
//! the parts but across the kill; Python's `mcap` package reads every file with the same
//! messages per channel; and every `foxglove.*` message validates against Foxglove's published
//! JSON schemas (`@foxglove/schemas` from the npm registry, with Ajv).

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use common::cell::CellDir;
use common::netns::pip_install_all;
use common::spawn;
use sandcell_cellscope::recording;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;

/// The streams whose every sample must be in the recording, one publisher each.
const STREAMS: &[&str] = &[
    "sandcell/robot/joint_state",
    "sandcell/robot/joint_command",
    "sandcell/sensor/wrench",
    "sandcell/controller/status",
];

/// The recordings in `folder` in the order they were written (by part number).
fn recordings(folder: &Path) -> Vec<PathBuf> {
    let mut files: Vec<(u32, PathBuf)> = std::fs::read_dir(folder)
        .map(|entries| {
            entries
                .filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .filter_map(|p| {
                    let stem = p.file_stem()?.to_str()?.to_owned();
                    Some((stem.rsplit('-').next()?.parse().ok()?, p))
                })
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files.into_iter().map(|(_, p)| p).collect()
}

fn recorder_pid(domain: &TestDomain) -> Option<i32> {
    sandcell_ipc::nodes::list(domain.domain())
        .ok()?
        .into_iter()
        .find(|n| n.name == "recorder" && n.liveness == sandcell_ipc::nodes::Liveness::Alive)
        .map(|n| n.pid)
}

#[test]
fn every_batch_is_recorded_and_a_killed_recorder_loses_nothing_it_wrote() {
    let domain = TestDomain::new("recording");
    let dir = CellDir::with("recording", |text| format!("{text}\n[record]\nfile-mb = 60\n"));
    let folder = dir.0.join("state/recordings");
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &dir.config()]);

    // Mid-batch, once the first part is well under way: the recorder killed.
    let deadline = Instant::now() + Duration::from_secs(300);
    let killed = loop {
        let files = recordings(&folder);
        let bytes = files.first().and_then(|f| std::fs::metadata(f).ok()).map_or(0, |m| m.len());
        if bytes >= 20_000_000
            && let Some(pid) = recorder_pid(&domain)
        {
            // SAFETY: plain syscall on a process of the cell this test started.
            assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
            break pid;
        }
        assert!(Instant::now() < deadline, "no recording grew to 20 MB: {files:?}");
        std::thread::sleep(Duration::from_millis(20));
    };
    supervisor.wait_success(Duration::from_secs(900));
    dir.assert_watch_box_batch_done();
    let journal = dir.journal();
    let batch_unix_s = journal
        .iter()
        .find_map(|r| match r {
            Record::BatchStarted { unix_s, .. } => Some(*unix_s),
            _ => None,
        })
        .expect("the batch's start");

    let files = recordings(&folder);
    assert!(files.len() >= 3, "parts of 60 MB and one after the restart: {files:?}");
    let mut cut = Vec::new();
    // Per stream, per file: the sequence numbers of its raw channel.
    let mut sequences: BTreeMap<&str, Vec<Vec<u64>>> = BTreeMap::new();
    let mut rust_counts: Vec<BTreeMap<String, u64>> = Vec::new();
    let mut clouds = 0;
    for (i, file) in files.iter().enumerate() {
        let bytes = std::fs::read(file).unwrap();
        let read = recording::read(file, &bytes).unwrap();
        assert_eq!(read.metadata["batch_started_unix_s"], format!("{batch_unix_s:.3}"), "{file:?}");
        assert_eq!(read.metadata["object"], "1");
        assert_eq!(read.metadata["part"], (i + 1).to_string(), "{file:?}");
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with(&read.metadata["batch"]), "{name}");
        if read.cut.is_some() {
            cut.push(i);
        }
        let mut counts = BTreeMap::new();
        let mut per_stream: BTreeMap<&str, Vec<u64>> = BTreeMap::new();
        for message in &read.messages {
            *counts.entry(message.channel.topic.clone()).or_default() += 1;
            let Some(sample) = recording::raw_sample(message).unwrap() else { continue };
            if let Some(stream) = STREAMS.iter().find(|s| **s == sample.service) {
                let value = recording::view_of(stream, &sample.bytes).unwrap();
                per_stream.entry(stream).or_default().push(value["stamp"]["seq"].as_u64().unwrap());
            }
            if sample.service.ends_with("cloud") && read.cut.is_none() {
                clouds += 1;
            }
        }
        for stream in STREAMS {
            sequences
                .entry(stream)
                .or_default()
                .push(per_stream.remove(stream).unwrap_or_default());
        }
        rust_counts.push(counts);
    }
    assert_eq!(cut.len(), 1, "one file cut short, by the kill of pid {killed}: {files:?}");
    let cut = cut[0];
    let info = Command::new(env!("CARGO_BIN_EXE_cellscope")).arg("info").arg(&files[cut]).output();
    let info = String::from_utf8_lossy(&info.unwrap().stdout).into_owned();
    assert!(info.contains("cut short") && info.contains("recovered"), "{info}");
    let mut total = 0;
    for (stream, per_file) in &sequences {
        let all: Vec<u64> = per_file.iter().flatten().copied().collect();
        total += all.len();
        let mut gaps = Vec::new();
        for (k, pair) in all.windows(2).enumerate() {
            if pair[1] != pair[0] + 1 {
                gaps.push((k, pair[0], pair[1]));
            }
        }
        // The one gap allowed: while the recorder was dead, after the cut file's last sample.
        let cut_end: usize = per_file[..=cut].iter().map(Vec::len).sum();
        assert!(
            gaps.iter().all(|&(k, a, b)| k + 1 == cut_end && b > a),
            "{stream}: samples missing at {gaps:?} (the cut file ends at {cut_end})"
        );
        println!("{stream}: {} samples, seq {:?}..{:?}", all.len(), all.first(), all.last());
    }
    assert!(total > 100_000, "{total} samples of the 1 kHz streams");
    let log = std::fs::read_to_string(dir.0.join("state/logs/recorder.log")).unwrap();
    assert!(!log.contains("samples lost"), "the recorder kept up:\n{log}");

    // An independent reader, and Foxglove's schemas.
    let site = pip_install_all(&dir.0, &["mcap", "zstandard"]);
    let messages = dir.0.join("foxglove.jsonl");
    let whole: Vec<&PathBuf> =
        files.iter().enumerate().filter(|(i, _)| *i != cut).map(|(_, f)| f).collect();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/recording/read.py");
    let python = Command::new("python3")
        .arg(&script)
        .arg(&messages)
        .args(&whole)
        .env("PYTHONPATH", &site)
        .output()
        .unwrap();
    assert!(python.status.success(), "{}", String::from_utf8_lossy(&python.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&python.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), whole.len());
    for (line, file) in lines.iter().zip(&whole) {
        let i = files.iter().position(|f| f == *file).unwrap();
        let python_counts: BTreeMap<String, u64> =
            serde_json::from_value(line["channels"].clone()).unwrap();
        assert_eq!(python_counts, rust_counts[i], "{file:?}");
    }
    let npm = dir.0.join("npm");
    let install = Command::new("npm")
        .args(["install", "--silent", "--no-audit", "--no-fund", "--prefix"])
        .arg(&npm)
        .args(["@foxglove/schemas", "ajv"])
        .output()
        .expect("npm (the test installs @foxglove/schemas and ajv from the npm registry)");
    assert!(install.status.success(), "{}", String::from_utf8_lossy(&install.stderr));
    let node = Command::new("node")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/recording/validate.js"))
        .arg(&messages)
        .env("NODE_PATH", npm.join("node_modules"))
        .output()
        .unwrap();
    assert!(node.status.success(), "{}", String::from_utf8_lossy(&node.stderr));
    let verdict: serde_json::Value = serde_json::from_slice(&node.stdout).unwrap();
    println!("Foxglove schemas: {verdict}");
    assert_eq!(verdict["invalid"], serde_json::json!([]), "{verdict}");
    assert!(clouds >= 20, "{clouds} clouds");
    assert_eq!(verdict["schemas"]["foxglove.PointCloud"], clouds, "{verdict}");
    assert_eq!(verdict["valid"], clouds, "{verdict}");
}
