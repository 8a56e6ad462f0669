//! The cell beyond one PC, on a small plant of the test's own: network namespaces joined by
//! veth pairs (10.231.0.0/16 inside them, nothing outside touched), a Zenoh router
//! (`sandcell router`) in one, three quick cells with their gateways in three more, and the
//! viewers (cellscope, and an independent ROS 2 client: Python's eclipse-zenoh and rosbags from
//! PyPI) in a fifth.
//!
//! - `cellscope plant` shows the three cells and their progress; a gateway killed is shown
//!   lost, is restarted by its supervisor and shows up again; every batch ends done;
//! - the ROS 2 client decodes `JointState` and `WrenchStamped` samples (keys with the type
//!   hashes rosbags computes, attachments, CDR) whose values equal those a local `cellscope
//!   record` saw for the same stamps, every service's status on `/diagnostics`, and finds the
//!   node's and publishers' tokens; `cellscope record` and `top` work across the network;
//! - a pause sent without credentials is refused (through the router: dropped by the gateway's
//!   access control; straight to the gateway: the link is refused); with them it pauses the
//!   cell; a gateway without authentication refuses every command with the reason;
//! - the scanner backend `ros2` models the watch box from `PointCloud2` captures that a Python
//!   stand-in for a scanner driver publishes, and a capture with nothing on the topic fails
//!   naming it.

mod common;

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::Started;
use common::cell::{CellDir, cell_command};
use common::netns::{Host, root_user, site_packages};
use sandcell_ipc::testing::TestDomain;
use serde_json::Value;

const ZENOH_PY: [&str; 2] = ["eclipse-zenoh==1.10.2", "rosbags==0.11.9"];

/// A child's stdout, line by line.
fn lines_of(child: &mut std::process::Child) -> mpsc::Receiver<String> {
    let stdout = child.stdout.take().expect("piped stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// The next plant frame that satisfies `done`, within `timeout`.
fn wait_frame(
    frames: &mpsc::Receiver<String>,
    what: &str,
    timeout: Duration,
    done: impl Fn(&BTreeMap<String, Value>) -> bool,
) -> BTreeMap<String, Value> {
    let deadline = Instant::now() + timeout;
    let mut last = BTreeMap::new();
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let line = frames
            .recv_timeout(left)
            .unwrap_or_else(|_| panic!("{what}: not within {timeout:?}; last frame {last:?}"));
        let frame: Value = serde_json::from_str(&line).unwrap();
        last = frame["cells"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| (c["cell"].as_str().unwrap().to_owned(), c.clone()))
            .collect();
        if done(&last) {
            return last;
        }
    }
}

fn up(frame: &BTreeMap<String, Value>, cell: &str) -> bool {
    frame.get(cell).is_some_and(|c| c["status"] == "up")
}

/// The gateway's config of a cell.
fn gateway_config(dir: &Path, cell: &str, router: &str, extra: &str) -> String {
    let path = dir.join("gateway.toml");
    let text = format!(
        "name = \"{cell}\"\n[zenoh]\nmode = \"peer\"\nconnect = [\"tcp/{router}:7447\"]\n{extra}"
    );
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// cellscope on `host`, run to its end: (success, stdout, stderr).
fn cellscope(host: &Host, args: &[&str]) -> (bool, String, String) {
    let out = host
        .command(env!("CARGO_BIN_EXE_cellscope"))
        .args(args)
        .env("SANDCELL_LOG", "warn")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Every recorded sample of a service as JSON, by its cell time in ns: decoded from its raw
/// channel (a local recording's; its JSON view keeps fewer of the 1 kHz samples), else the JSON
/// channel (a recording over Zenoh has JSON only).
fn recorded(file: &Path, service: &str) -> BTreeMap<u64, Value> {
    let bytes = std::fs::read(file).unwrap();
    let (mut raw, mut json) = (BTreeMap::new(), BTreeMap::new());
    let at = |value: &Value| (value["stamp"]["cell_time_s"].as_f64().unwrap() * 1e9).round() as u64;
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        if message.channel.topic == format!("{service}/raw") {
            // As text and back, as the other side's values come: serde_json's float parsing
            // may differ from the value in the last bit, the same way on both sides.
            let value = sandcell_cellscope::recording::view_of(service, &message.data).unwrap();
            let value: Value = serde_json::from_str(&value.to_string()).unwrap();
            raw.insert(at(&value), value);
        } else if message.channel.topic == service && message.channel.message_encoding == "json" {
            let value: Value = serde_json::from_slice(&message.data).unwrap();
            json.insert(at(&value), value);
        }
    }
    if raw.is_empty() { json } else { raw }
}

/// `sandcell run` of a cell on its host, its output in a file; stopped (SIGTERM: the supervisor
/// stops its process set, the drives brake) if the test ends before it does.
struct Run {
    child: std::process::Child,
    out: std::path::PathBuf,
}

impl Run {
    fn start(host: &Host, dir: &CellDir, domain: &TestDomain) -> Self {
        let out = dir.0.join("run.out");
        let file = std::fs::File::create(&out).unwrap();
        let child = host
            .command(env!("CARGO_BIN_EXE_sandcell"))
            .args(["run", "--config", &dir.config()])
            .envs(domain.env())
            .stdin(Stdio::null())
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .spawn()
            .unwrap();
        Self { child, out }
    }

    /// Waits for the run's end: (success, what it printed); stopped and failed after `timeout`.
    fn wait(&mut self, timeout: Duration) -> (bool, String) {
        let deadline = Instant::now() + timeout;
        let status = loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                break status;
            }
            let text = std::fs::read_to_string(&self.out).unwrap_or_default();
            assert!(
                Instant::now() < deadline,
                "`sandcell run` still ran after {timeout:?}:\n{text}"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        (status.success(), std::fs::read_to_string(&self.out).unwrap_or_default())
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // SAFETY: kill has no memory preconditions; the pid is this test's child.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
            let deadline = Instant::now() + Duration::from_secs(30);
            while matches!(self.child.try_wait(), Ok(None)) && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

#[test]
fn a_plant_of_three_cells_on_zenoh() {
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let python = site_packages(&ZENOH_PY, "zenoh-1.10.2-rosbags-0.11.9", "zenoh");
    let router = Host::new("zr");
    let cells = [Host::new("za"), Host::new("zb"), Host::new("zc")];
    let viewer = Host::new("zv");
    let mut addresses = Vec::new();
    for (i, host) in cells.iter().enumerate() {
        addresses.push(router.wire(host, i as u8 + 1));
    }
    let (router_for_viewer, _) = router.wire(&viewer, 4);
    let mut router_process = Started(
        router
            .command(env!("CARGO_BIN_EXE_sandcell"))
            .args(["router", "--listen", "tcp/0.0.0.0:7447"])
            .env("SANDCELL_LOG", "warn")
            .stdin(Stdio::null())
            .spawn()
            .unwrap(),
    );

    // cell-a: the ROS 2 mirror, and commands from "operator" over a link to its gateway.
    let names = ["cell-a", "cell-b", "cell-c"];
    let dirs: Vec<CellDir> =
        names.iter().map(|name| CellDir::with(&format!("zenoh-{name}"), |text| text)).collect();
    let a_listen = format!("tcp/{}:7448", addresses[0].1);
    std::fs::write(dirs[0].0.join("users.txt"), "operator:sesame\n").unwrap();
    std::fs::write(dirs[0].0.join("operator.password"), "sesame\n").unwrap();
    std::fs::write(dirs[0].0.join("intruder.password"), "guess\n").unwrap();
    for (i, (dir, name)) in dirs.iter().zip(names).enumerate() {
        let extra = match i {
            0 => format!(
                "listen = [\"{a_listen}\"]\n[zenoh.auth]\nusers-file = \"users.txt\"\n\
                 [commands]\nallow = [\"operator\"]\n[ros2]\nenabled = true\n"
            ),
            // Commands named but no authentication: refused with the reason.
            1 => "[commands]\nallow = [\"operator\"]\n".to_owned(),
            _ => String::new(),
        };
        let gateway = gateway_config(&dir.0, name, &addresses[i].0, &extra);
        let mut text = std::fs::read_to_string(dir.config()).unwrap();
        text.push_str(&format!(
            "\n[services.gateway]\nbuiltin = \"gateway\"\nconfig = {gateway:?}\n"
        ));
        std::fs::write(dir.config(), text).unwrap();
    }
    let domains: Vec<TestDomain> =
        names.iter().map(|n| TestDomain::new(&n.replace('-', ""))).collect();
    let mut runs: Vec<Run> = cells
        .iter()
        .zip(&dirs)
        .zip(&domains)
        .map(|((host, dir), domain)| Run::start(host, dir, domain))
        .collect();

    // The plant, from the viewer's host.
    let endpoint = format!("tcp/{router_for_viewer}:7447");
    let mut plant = Started(
        viewer
            .command(env!("CARGO_BIN_EXE_cellscope"))
            .args(["--zenoh", &endpoint, "plant", "--json", "--refresh-ms", "100"])
            .env("SANDCELL_LOG", "warn")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let frames = lines_of(&mut plant.0);
    let frame = wait_frame(&frames, "three cells up", Duration::from_secs(120), |f| {
        names.iter().all(|n| up(f, n))
    });
    for name in names {
        assert_eq!(frame[name]["objects"], 1, "{name}: {:?}", frame[name]);
        assert!(frame[name]["services"].as_array().unwrap().len() >= 6, "{:?}", frame[name]);
    }
    // Progress: every cell comes to sand its faces.
    wait_frame(&frames, "every cell sanding", Duration::from_secs(300), |f| {
        names.iter().all(|n| f.get(*n).is_some_and(|c| c["faces"].as_u64() > Some(0)))
    });
    // In lockstep a quick batch sands its faces in seconds: every cell is paused (locally) at
    // its next step so that it is still there for what follows, and resumed at the end. A
    // paused cell's simulator and controller go on holding the robot at 1 kHz.
    let local = |i: usize, command: &str| {
        let (ok, text) = cell_command(&domains[i], &dirs[i].config(), &[command]);
        assert!(ok, "{}: cell {command}: {text}", names[i]);
    };
    for i in 0..names.len() {
        local(i, "pause");
    }

    // The ROS 2 mirror, decoded by an independent client, beside a local recording.
    let recording = dirs[0].0.join("local.mcap");
    let mut record = Started(
        Command::new(env!("CARGO_BIN_EXE_cellscope"))
            .args(["record", "-o"])
            .arg(&recording)
            .args(["sandcell/robot/joint_state", "sandcell/sensor/wrench", "--duration-s", "8"])
            .envs(domains[0].env())
            .env("SANDCELL_LOG", "warn")
            .spawn()
            .unwrap(),
    );
    let client = viewer
        .command("python3")
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/zenoh/ros2_client.py"))
        .args([&endpoint, "/sandcell/cell_a", "4"])
        .env("PYTHONPATH", &python)
        .output()
        .unwrap();
    let client_out = String::from_utf8_lossy(&client.stdout);
    assert!(client.status.success(), "{client_out}\n{}", String::from_utf8_lossy(&client.stderr));
    assert!(record.0.wait().unwrap().success());
    let samples: Vec<Value> =
        client_out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let errors: Vec<&Value> = samples.iter().filter(|s| s.get("error").is_some()).collect();
    assert!(errors.is_empty(), "{errors:?}");
    let local_joints = recorded(&recording, "sandcell/robot/joint_state");
    let local_wrenches = recorded(&recording, "sandcell/sensor/wrench");
    let (mut joints, mut wrenches) = (0, 0);
    for sample in samples.iter().filter(|s| s.get("topic").is_some()) {
        let ns = sample["stamp_ns"].as_u64().unwrap();
        match sample["topic"].as_str().unwrap() {
            "diagnostics" => {}
            "joint_states" => {
                assert_eq!(sample["name"], serde_json::json!(["x", "y", "theta1", "theta2"]));
                if let Some(local) = local_joints.get(&ns) {
                    assert_eq!(sample["position"], local["q"], "{ns}");
                    assert_eq!(sample["velocity"], local["qd"], "{ns}");
                    assert_eq!(sample["effort"], local["tau"], "{ns}");
                    joints += 1;
                }
            }
            _ => {
                if let Some(local) = local_wrenches.get(&ns) {
                    assert_eq!(sample["force"], local["force"], "{ns}");
                    assert_eq!(sample["torque"], local["torque"], "{ns}");
                    wrenches += 1;
                }
            }
        }
    }
    assert!(joints >= 10 && wrenches >= 10, "matched {joints} joint states, {wrenches} wrenches");
    // Every service's health on /diagnostics, once a second.
    let diagnostics: Vec<&Value> = samples.iter().filter(|s| s["topic"] == "diagnostics").collect();
    assert!(!diagnostics.is_empty(), "no /diagnostics in {} samples", samples.len());
    let statuses = diagnostics.last().unwrap()["statuses"].as_array().unwrap();
    for service in ["sandcell/gateway", "sandcell/controller", "sandcell/sim", "sandcell/modeler"] {
        let status = statuses.iter().find(|s| s["name"] == service);
        assert!(
            status.is_some_and(|s| s["level"] == 0 && s["values"]["pid"].as_str().is_some()),
            "{service} on /diagnostics: {statuses:?}"
        );
    }
    let tokens = samples.iter().find_map(|s| s.get("tokens")).unwrap();
    let tokens: Vec<&str> =
        tokens.as_array().unwrap().iter().map(|t| t.as_str().unwrap()).collect();
    assert!(
        tokens.iter().any(|t| t.contains("/NN/%/%sandcell%cell_a/gateway")),
        "the node's token: {tokens:?}"
    );
    assert!(
        tokens.iter().any(|t| t.contains("/MP/")
            && t.contains(
                "%sandcell%cell_a%joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_"
            )),
        "the joint states publisher's token: {tokens:?}"
    );

    // record and top over the network.
    let remote = dirs[0].0.join("remote.mcap");
    let recorded_remotely = cellscope(
        &viewer,
        &[
            "--zenoh",
            &endpoint,
            "--cell",
            "cell-a",
            "record",
            "-o",
            remote.to_str().unwrap(),
            "sandcell/sensor/wrench",
            "--duration-s",
            "2",
        ],
    );
    assert!(recorded_remotely.0, "{recorded_remotely:?}");
    let remote_wrenches = recorded(&remote, "sandcell/sensor/wrench");
    assert!(remote_wrenches.len() >= 20, "{} wrenches recorded over Zenoh", remote_wrenches.len());
    let top = cellscope(
        &viewer,
        &["--zenoh", &endpoint, "--cell", "cell-a", "top", "--frames", "1", "--refresh-ms", "1500"],
    );
    assert!(top.0, "{top:?}");
    for expected in
        ["cell cell-a on Zenoh", "gateway", "controller", "sandcell/sensor/wrench (Zenoh)"]
    {
        assert!(top.1.contains(expected), "{expected:?} not in\n{}", top.1);
    }

    // Commands. Without credentials, through the router: dropped by cell-a's access control.
    let refused =
        cellscope(&viewer, &["--zenoh", &endpoint, "--cell", "cell-a", "command", "pause"]);
    assert!(!refused.0 && refused.2.contains("access control"), "{refused:?}");
    // Straight to the gateway without credentials, or with wrong ones: the link is refused.
    let cell_a = &cells[0];
    let refused =
        cellscope(cell_a, &["--zenoh", &a_listen, "--cell", "cell-a", "command", "pause"]);
    assert!(!refused.0, "{refused:?}");
    let wrong = dirs[0].0.join("intruder.password").display().to_string();
    let refused = cellscope(
        cell_a,
        &[
            "--zenoh",
            &a_listen,
            "--user",
            "operator",
            "--password-file",
            &wrong,
            "--cell",
            "cell-a",
            "command",
            "pause",
        ],
    );
    assert!(!refused.0, "{refused:?}");
    // A gateway that authenticates no one refuses with the reason.
    let refused =
        cellscope(&viewer, &["--zenoh", &endpoint, "--cell", "cell-b", "command", "pause"]);
    assert!(!refused.0 && refused.2.contains("authenticates no one"), "{refused:?}");
    // With the operator's credentials: paused, then resumed (cell-a resumed locally first).
    let paused_at =
        |f: &BTreeMap<String, Value>, n: &str| f.get(n).is_some_and(|c| c["state"] == "paused");
    wait_frame(&frames, "cell-a paused locally", Duration::from_secs(120), |f| {
        paused_at(f, "cell-a")
    });
    local(0, "resume");
    wait_frame(&frames, "cell-a going on", Duration::from_secs(30), |f| {
        up(f, "cell-a") && !paused_at(f, "cell-a")
    });
    let password = dirs[0].0.join("operator.password").display().to_string();
    let operator = |command: &str| {
        cellscope(
            cell_a,
            &[
                "--zenoh",
                &a_listen,
                "--user",
                "operator",
                "--password-file",
                &password,
                "--cell",
                "cell-a",
                "command",
                command,
            ],
        )
    };
    let paused = operator("pause");
    assert!(paused.0, "{paused:?}");
    wait_frame(&frames, "cell-a paused", Duration::from_secs(120), |f| paused_at(f, "cell-a"));
    let resumed = operator("resume");
    assert!(resumed.0, "{resumed:?}");

    // cell-c's gateway killed: shown lost, restarted by its supervisor, shown again.
    let state = cellscope(
        &viewer,
        &["--zenoh", &endpoint, "--cell", "cell-c", "state", "--once", "--json"],
    );
    let state: Value = serde_json::from_str(state.1.trim()).unwrap_or_else(|_| panic!("{state:?}"));
    let gateway_pid = state["services"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == "gateway")
        .and_then(|s| s["pid"].as_u64())
        .unwrap();
    // SAFETY: kill has no memory preconditions; the pid is the gateway this test's cell started.
    unsafe { libc::kill(gateway_pid as i32, libc::SIGKILL) };
    let killed = Instant::now();
    wait_frame(&frames, "cell-c lost", Duration::from_secs(30), |f| {
        f.get("cell-c").is_some_and(|c| c["status"] == "lost")
    });
    let lost_after = killed.elapsed();
    wait_frame(&frames, "cell-c back", Duration::from_secs(60), |f| up(f, "cell-c"));
    println!("cell-c shown lost {lost_after:?} after its gateway was killed, and back");

    // Every batch ends done, undisturbed.
    wait_frame(&frames, "cell-b and cell-c paused", Duration::from_secs(120), |f| {
        paused_at(f, "cell-b") && paused_at(f, "cell-c")
    });
    for i in 1..names.len() {
        local(i, "resume");
    }
    for (run, dir) in runs.iter_mut().zip(&dirs) {
        let (ok, out) = run.wait(Duration::from_secs(600));
        assert!(ok, "{out}");
        dir.assert_watch_box_batch_done();
    }
    drop(plant);
    let _ = router_process.0.kill();
    let _ = router_process.0.wait();
}

#[test]
fn the_ros2_scanner_backend_models_an_object_from_point_cloud2_captures() {
    use common::{spawn, stop};
    use sandcell_ipc::msg::{
        CloudPurpose, JointState, ModelerOp, ReplyCode, ScannerOp, ScannerRequest, ServiceState,
    };
    use sandcell_ipc::runtime::create_node;
    use sandcell_ipc::services::{HEARTBEAT, JOINT_STATE, MODELER_COMMAND, SCANNER_COMMAND};
    use std::io::Write as _;

    let python = site_packages(&ZENOH_PY, "zenoh-1.10.2-rosbags-0.11.9", "zenoh");
    let domain = TestDomain::new("zscan");
    let dir = common::TempFolder::new(&format!("{}-ros2", domain.name()));
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let mut router = Started(
        Command::new(env!("CARGO_BIN_EXE_sandcell"))
            .args(["router", "--listen", &endpoint])
            .env("SANDCELL_LOG", "warn")
            .spawn()
            .unwrap(),
    );
    let settings = dir.0.join("scanner-ros2.toml");
    std::fs::write(
        &settings,
        format!("topic = \"/scanner/points\"\nmode = \"client\"\nconnect = [\"{endpoint}\"]\nsettle-ms = 100\n"),
    )
    .unwrap();
    let node = create_node("test-ros2-scanner", domain.domain()).unwrap();
    let beats = HEARTBEAT.receiver(&node, 64).unwrap();
    let mut scanner = spawn(
        &domain,
        "scanner-ros2",
        &["service", "scanner-ros2", "--config", settings.to_str().unwrap()],
    );
    let mut modeler = spawn(&domain, "modeler", &["service", "modeler"]);
    let mut ready = std::collections::BTreeSet::new();
    common::cell::wait_for("scanner-ros2 and modeler ready", Duration::from_secs(60), || {
        while let Some(beat) = beats.receive().unwrap() {
            if beat.payload().state() == Some(ServiceState::Ready) {
                ready.insert(beat.payload().service.as_str().to_owned());
            }
        }
        ready.contains("scanner-ros2") && ready.contains("modeler")
    });
    let mut driver = Started(
        Command::new("python3")
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/zenoh/ros2_scanner_driver.py"))
            .args([&endpoint, "/scanner/points"])
            .env("PYTHONPATH", &python)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap(),
    );
    let driver_lines = lines_of(&mut driver.0);
    let mut driver_in = driver.0.stdin.take().unwrap();

    let mut joints = JOINT_STATE.sender(&node).unwrap();
    let scanner_client = SCANNER_COMMAND.client(&node).unwrap();
    let modeler_client = MODELER_COMMAND.client(&node).unwrap();
    let (_, views) = common::scan_set("watch_box.toml");
    let count = views.len() as u32;
    let begun = common::modeler_call(&modeler_client, ModelerOp::BeginScanSet, 7, count);
    assert!(begun.status.is_ok(), "{}", begun.status.message.as_str());
    for (i, view) in views.iter().enumerate() {
        let file = dir.0.join(format!("view-{i}.bin"));
        let mut raw = Vec::new();
        for (p, intensity) in view.cloud.points.iter().zip(&view.cloud.intensity) {
            for v in [p[0], p[1], p[2], *intensity] {
                raw.extend_from_slice(&v.to_le_bytes());
            }
        }
        std::fs::write(&file, raw).unwrap();
        writeln!(driver_in, "{}", file.display()).unwrap();
        let line = driver_lines.recv_timeout(Duration::from_secs(30)).expect("the driver streams");
        assert!(line.starts_with("streaming"), "{line}");
        // The robot at the view, as the drives would report it.
        joints.send(JointState { q: view.q, ..JointState::default() }).unwrap();
        let request = ScannerRequest {
            request_id: i as u64 + 1,
            scan_set_id: 7,
            op: ScannerOp::Capture.code(),
            purpose: CloudPurpose::Model.code(),
            view_index: i as u32,
            view_count: count,
            face_id: -1,
            reserved: 0,
        };
        let reply = scanner_client.call(request, Duration::from_secs(30)).unwrap();
        assert!(reply.status.is_ok(), "view {i}: {}", reply.status.message.as_str());
        assert_eq!(reply.point_count, view.cloud.points.len() as u64, "view {i}");
    }
    let reply = common::modeler_call(&modeler_client, ModelerOp::Build, 7, count);
    assert!(reply.status.is_ok(), "{}", reply.status.message.as_str());
    assert_eq!(reply.face_count, 14, "13 sandable faces and the held one");
    assert_eq!(reply.views_used, count);

    // Nothing on the topic: the capture fails, naming the topic.
    drop(driver_in);
    let _ = driver.0.wait();
    let request = ScannerRequest {
        request_id: 100,
        scan_set_id: 8,
        op: ScannerOp::Capture.code(),
        purpose: CloudPurpose::Model.code(),
        view_index: 0,
        view_count: 1,
        face_id: -1,
        reserved: 0,
    };
    let reply = scanner_client.call(request, Duration::from_secs(30)).unwrap();
    assert_eq!(reply.status.code(), Some(ReplyCode::Failed));
    assert!(
        reply.status.message.as_str().contains("/scanner/points"),
        "{}",
        reply.status.message.as_str()
    );
    stop(&mut scanner);
    stop(&mut modeler);
    let _ = router.0.kill();
    let _ = router.0.wait();
}
