//! `cellscope` against live cells: `nodes` sees a killed service dead, `hz` measures the 1 kHz
//! joint state in realtime, `echo --json` decodes every message type of a quick batch, `record`
//! then `replay` gives back every sample byte for byte from the compressed file, read by the mcap
//! crate and by Python's `mcap` package; `plot` draws a PNG, a file cut short is read up to its
//! last complete chunk and said so, and a file with nothing readable gets a clear error.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};
use std::time::Duration;

use common::{TempFolder, spawn, stop};
use sandcell_ipc::testing::TestDomain;

fn cellscope(domain: &TestDomain, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cellscope"))
        .args(args)
        .envs(domain.env())
        .output()
        .expect("running cellscope")
}

fn stdout_of(output: &Output) -> String {
    assert!(
        output.status.success(),
        "cellscope failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn json_lines(text: &str) -> Vec<serde_json::Value> {
    text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}"))).collect()
}

/// The tests of this file one at a time: `hz` measures a realtime stream, which a batch
/// running beside it on a 2-core machine would slow down.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn hz_measures_the_realtime_joint_state_and_nodes_shows_a_killed_service_dead() {
    let _alone = one_at_a_time();
    let domain = TestDomain::new("scopehz");
    let mut sim = spawn(&domain, "sim", &["service", "sim", "--clock", "realtime"]);
    // Streaming before `hz` starts counting: its first joint state.
    {
        let node = sandcell_ipc::runtime::create_node("test", domain.domain()).unwrap();
        let states = sandcell_ipc::services::JOINT_STATE.receiver(&node, 4).unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        while states.receive().unwrap().is_none() {
            assert!(std::time::Instant::now() < deadline, "no joint state from the simulator");
            states.wait(Duration::from_millis(20)).unwrap();
        }
    }
    let out = stdout_of(&cellscope(
        &domain,
        &["hz", "sandcell/robot/joint_state", "--duration-s", "3", "--window-s", "1", "--json"],
    ));
    let reports = json_lines(&out);
    let total = reports.last().unwrap();
    assert_eq!(total["total"], true, "{out}");
    let rate = total["rate_hz"].as_f64().unwrap();
    println!("joint state: {rate:.1} Hz, period {}, gaps {}", total["period_ms"], total["gaps"]);
    assert!((rate - 1000.0).abs() <= 10.0, "{out}");
    assert_eq!(total["gaps"], 0, "{out}");
    assert!(total["samples"].as_u64().unwrap() >= 2900, "{out}");

    let nodes = json_lines(&stdout_of(&cellscope(&domain, &["nodes", "--json"])));
    let sim_node = nodes.iter().find(|n| n["name"] == "sim").expect("the sim's node");
    assert_eq!(
        (sim_node["state"].as_str(), sim_node["pid"].as_u64()),
        (Some("alive"), Some(u64::from(sim.pid())))
    );
    assert_eq!(sim_node["executable"], "sandcell");
    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(sim.pid() as libc::pid_t, libc::SIGKILL) }, 0);
    let _ = sim.wait_exit(Duration::from_secs(10));
    let nodes = json_lines(&stdout_of(&cellscope(&domain, &["nodes", "--json"])));
    let sim_node = nodes.iter().find(|n| n["name"] == "sim").expect("the dead sim's node");
    assert_eq!(sim_node["state"], "dead", "{nodes:?}");
    let table = stdout_of(&cellscope(&domain, &["nodes"]));
    assert!(table.lines().any(|l| l.starts_with("sim ") && l.contains(" dead ")), "{table}");
}

#[test]
fn echo_decodes_every_message_type_of_a_running_batch_and_services_lists_their_ports() {
    let _alone = one_at_a_time();
    let domain = TestDomain::new("scopeecho");
    let dir = TempFolder::new(&format!("{}-scope", domain.name()));
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = std::fs::read_to_string(repo.join("cells/quick.toml"))
        .unwrap()
        .replace("\"../target/cell-quick\"", &format!("{:?}", dir.0.join("state")))
        .replace("\"../objects/", &format!("\"{}/objects/", repo.display()))
        .replace("\"quick/", &format!("\"{}/cells/quick/", repo.display()));
    let path = dir.0.join("cell.toml");
    std::fs::write(&path, config).unwrap();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", path.to_str().unwrap()]);

    // Every topic carries its type; each one's first sample decodes to its fields.
    let expectations: &[(&str, &[&str])] = &[
        ("sandcell/supervisor/cell_state", &["state", "services", "object"]),
        ("sandcell/health/heartbeat", &["service", "pid", "state", "ticks"]),
        ("sandcell/robot/joint_state", &["q", "qd", "tau", "tick", "drive_flags"]),
        ("sandcell/robot/joint_command", &["tau", "tick", "mode"]),
        ("sandcell/sensor/wrench", &["force", "torque", "sensor_flags"]),
        ("sandcell/controller/status", &["z_q", "u", "contact_force_n", "phase"]),
        ("sandcell/scanner/cloud", &["points", "bounds_m", "purpose", "q_at_capture"]),
        ("sandcell/modeler/model", &["faces", "face_count", "registration_rms_m"]),
        ("sandcell/planner/trajectory", &["waypoints", "kind", "q_bounds", "duration_s"]),
        ("sandcell/inspector/result", &["verdict", "displacement_m", "overexposed_fraction"]),
    ];
    for (service, fields) in expectations {
        let out = stdout_of(&cellscope(
            &domain,
            &["echo", service, "--json", "--count", "1", "--duration-s", "120"],
        ));
        let lines = json_lines(&out);
        assert_eq!(lines.len(), 1, "{service}: one sample within 120 s: {out}");
        for field in *fields {
            assert!(!lines[0][*field].is_null(), "{service}: no {field} in {}", lines[0]);
        }
        assert!(lines[0]["stamp"]["seq"].as_u64().unwrap() >= 1, "{service}: {}", lines[0]);
        // The same in words.
        let text = stdout_of(&cellscope(
            &domain,
            &["echo", service, "--count", "1", "--duration-s", "120"],
        ));
        assert!(text.contains(fields[0]) && text.contains("stamp.seq="), "{service}: {text}");
    }
    let services = json_lines(&stdout_of(&cellscope(&domain, &["services", "--json"])));
    let joint_state = services.iter().find(|s| s["name"] == "sandcell/robot/joint_state").unwrap();
    assert_eq!(joint_state["publishers"], 1, "{joint_state}");
    assert!(joint_state["subscribers"].as_u64().unwrap() >= 1, "{joint_state}");
    assert_eq!(joint_state["payload"], "sandcell/JointState");
    let robot = services.iter().find(|s| s["name"] == "sandcell/robot/command").unwrap();
    assert_eq!((robot["pattern"].as_str(), robot["servers"].as_u64()), (Some("req-rep"), Some(1)));
    let state = stdout_of(&cellscope(&domain, &["state", "--once"]));
    assert!(state.contains("controller") && state.contains("healthy"), "{state}");
    let top = stdout_of(&cellscope(&domain, &["top", "--frames", "1", "--refresh-ms", "600"]));
    assert!(top.contains("sandcell/robot/joint_state") && top.contains("controller"), "{top}");
    let refused = cellscope(&domain, &["echo", "sandcell/robot/command", "--count", "1"]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("request-response"));
    // Stopped mid-batch: the supervisor ends the batch (the journal keeps it) and says so.
    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(supervisor.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    supervisor.wait_exit(Duration::from_secs(60));
}

/// Per raw channel: (sequence, payload) of every message, by service.
fn raw_messages(file: &Path) -> BTreeMap<String, Vec<(u32, Vec<u8>)>> {
    let bytes = std::fs::read(file).unwrap();
    let mut out: BTreeMap<String, Vec<(u32, Vec<u8>)>> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.message_encoding == "sandcell/raw" {
            let service = message.channel.metadata["sandcell.service"].clone();
            out.entry(service).or_default().push((message.sequence, message.data.to_vec()));
        }
    }
    out
}

#[test]
fn a_recording_replays_every_sample_byte_for_byte_and_plots_and_a_corrupt_file_is_named() {
    let _alone = one_at_a_time();
    let source = TestDomain::new("scoperec");
    let dir = TempFolder::new(&format!("{}-scope", source.name()));
    let original = dir.0.join("run.mcap");
    let mut sim = spawn(&source, "sim", &["service", "sim", "--clock", "realtime"]);
    let hold = spawn(&source, "hold", &["probe", "hold", "--ticks", "4000"]);
    hold.wait_ready();
    let services = [
        "sandcell/robot/joint_state",
        "sandcell/sensor/wrench",
        "sandcell/robot/joint_command",
        "sandcell/health/heartbeat",
    ];
    let mut args = vec!["record", "-o", original.to_str().unwrap(), "--duration-s", "2"];
    args.extend(services);
    let summary = json_lines(&stdout_of(&cellscope(&source, &args)));
    println!("{}", summary.last().unwrap());
    stop(&mut sim);
    drop(hold);
    let recorded = raw_messages(&original);
    assert!(recorded["sandcell/robot/joint_state"].len() > 1000, "{:?}", recorded.keys());

    // Replay into another domain where a second recorder listens.
    let target = TestDomain::new("scopeplay");
    let copy = dir.0.join("replayed.mcap");
    let mut record_args: Vec<String> = vec![
        "record".into(),
        "-o".into(),
        copy.display().to_string(),
        "--duration-s".into(),
        "6".into(),
    ];
    record_args.extend(services.iter().map(|s| (*s).to_owned()));
    let mut recorder = Command::new(env!("CARGO_BIN_EXE_cellscope"))
        .args(&record_args)
        .envs(target.env())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    {
        use std::io::BufRead;
        let stdout = recorder.stdout.as_mut().unwrap();
        let mut line = String::new();
        std::io::BufReader::new(stdout).read_line(&mut line).unwrap();
        assert!(line.contains("\"ready\":true"), "{line}");
    }
    let replayed = json_lines(&stdout_of(&cellscope(
        &target,
        &["replay", original.to_str().unwrap(), "--speed", "1"],
    )));
    assert_eq!(replayed.len(), services.len(), "{replayed:?}");
    assert!(recorder.wait().unwrap().success());
    let copied = raw_messages(&copy);
    for service in services {
        let (a, b) = (&recorded[service], &copied[service]);
        assert_eq!(a.len(), b.len(), "{service}: every sample comes back");
        assert!(a == b, "{service}: the same sequence numbers and payload bytes");
    }

    // An independent reader: Python's mcap package.
    let site = dir.0.join("python");
    let pip = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--target"])
        .arg(&site)
        .args(["mcap", "zstandard"])
        .output()
        .expect("python3 with pip (the test installs the mcap package from PyPI)");
    assert!(pip.status.success(), "pip install mcap: {}", String::from_utf8_lossy(&pip.stderr));
    let script = "import sys, collections\nfrom mcap.reader import make_reader\ncounts = collections.Counter()\nwith open(sys.argv[1], 'rb') as f:\n    for schema, channel, message in make_reader(f).iter_messages():\n        counts[channel.topic] += 1\nfor topic, n in sorted(counts.items()):\n    print(topic, n)\n";
    let python = Command::new("python3")
        .arg("-c")
        .arg(script)
        .arg(&original)
        .env("PYTHONPATH", &site)
        .output()
        .unwrap();
    assert!(python.status.success(), "{}", String::from_utf8_lossy(&python.stderr));
    let text = String::from_utf8_lossy(&python.stdout);
    let count = |topic: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{topic} ")))
            .and_then(|n| n.parse::<usize>().ok())
            .unwrap_or_else(|| panic!("no channel {topic}: {text}"))
    };
    for service in services {
        let n = recorded[service].len();
        assert_eq!(count(&format!("{service}/raw")), n, "raw channel of {service}: {text}");
        // The JSON view: every heartbeat, one sample of the 1 kHz streams per 20 ms.
        let views = count(service);
        if service == "sandcell/health/heartbeat" {
            assert_eq!(views, n, "{text}");
        } else {
            assert!(views.abs_diff(n / 20) <= 2, "{service}: {views} views of {n}: {text}");
        }
    }

    // A plot of the recording (joint traces; no controller status in it).
    let png = dir.0.join("fig.png");
    stdout_of(&cellscope(
        &source,
        &["plot", "--from", original.to_str().unwrap(), "-o", png.to_str().unwrap()],
    ));
    let image = std::fs::read(&png).unwrap();
    assert!(image.starts_with(b"\x89PNG\r\n\x1a\n") && image.len() > 10_000);

    // A file cut short (a recorder killed): read up to its last complete chunk, and said so.
    let cut = dir.0.join("cut.mcap");
    let bytes = std::fs::read(&original).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out =
        cellscope(&target, &["plot", "--from", cut.to_str().unwrap(), "-o", png.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("cut.mcap: cut short") && stderr.contains("recovered"), "{stderr}");
    let info = stdout_of(&cellscope(&target, &["info", cut.to_str().unwrap()]));
    assert!(
        info.contains("cut short") && info.contains("sandcell/robot/joint_state/raw"),
        "{info}"
    );

    // A file with nothing readable: named, with what is wrong.
    let corrupt = dir.0.join("corrupt.mcap");
    std::fs::write(&corrupt, &bytes[..64]).unwrap();
    for args in [
        vec!["plot", "--from", corrupt.to_str().unwrap(), "-o", png.to_str().unwrap()],
        vec!["replay", corrupt.to_str().unwrap(), "--speed", "0"],
    ] {
        let out = cellscope(&target, &args);
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("corrupt.mcap") && stderr.contains("not a readable MCAP"),
            "{stderr}"
        );
    }
    std::fs::write(&corrupt, b"not an mcap file at all").unwrap();
    let out = cellscope(&target, &["replay", corrupt.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a readable MCAP"));
}
