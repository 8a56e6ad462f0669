//! The simulator as a process: lockstep determinism, holding the robot in realtime, captures on
//! request, bad input.

mod common;

use std::process::Command;
use std::time::Duration;

use common::spawn;
use sandcell_ipc::msg::{CloudPurpose, ReplyCode, ScannerOp, ScannerRequest};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{SCANNER_CLOUD, SCANNER_COMMAND};
use sandcell_ipc::testing::TestDomain;

/// Runs the simulator in lockstep for `ticks` against the PD hold stand-in; returns its report.
fn lockstep_run(seed: u64, ticks: u64) -> serde_json::Value {
    let domain = TestDomain::new("lock");
    let ticks_arg = ticks.to_string();
    let mut hold = spawn(&domain, "hold", &["probe", "hold", "--lockstep", "--ticks", &ticks_arg]);
    hold.wait_ready();
    let seed_arg = seed.to_string();
    let mut sim = spawn(
        &domain,
        "sim",
        &["service", "sim", "--clock", "lockstep", "--seed", &seed_arg, "--max-ticks", &ticks_arg],
    );
    let report = hold.json(Duration::from_secs(120));
    sim.wait_success(Duration::from_secs(30));
    hold.wait_success(Duration::from_secs(10));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    report
}

#[test]
fn two_lockstep_runs_with_one_seed_publish_identical_samples() {
    let first = lockstep_run(7, 2000);
    let second = lockstep_run(7, 2000);
    let other = lockstep_run(8, 2000);
    assert_eq!(first["answered"], 2000, "{first}");
    assert_eq!(first["released"], true, "{first}");
    assert_eq!(first["state_gaps"], 0, "{first}");
    for run in [&first, &second] {
        assert_eq!(run["wrenches"], 2000, "every tick's wrench is fingerprinted: {run}");
    }
    assert_eq!(first["state_fingerprint"], second["state_fingerprint"], "{first}\n{second}");
    assert_eq!(first["wrench_fingerprint"], second["wrench_fingerprint"], "{first}\n{second}");
    // Another seed draws other sensor noise: the fingerprint sees the difference.
    assert_ne!(first["wrench_fingerprint"], other["wrench_fingerprint"]);
}

#[test]
fn a_pd_hold_process_keeps_the_robot_still_for_5_s_in_realtime() {
    let domain = TestDomain::new("hold");
    let mut hold = spawn(&domain, "hold", &["probe", "hold", "--ticks", "5000"]);
    hold.wait_ready();
    let mut sim =
        spawn(&domain, "sim", &["service", "sim", "--clock", "realtime", "--max-ticks", "5600"]);
    let report = hold.json(Duration::from_secs(60));
    sim.wait_success(Duration::from_secs(30));
    hold.wait_success(Duration::from_secs(10));
    println!("realtime hold: {report}");
    assert_eq!(report["released"], true, "{report}");
    assert_eq!(report["answered"], 5000, "{report}");
    let deviation: Vec<f64> =
        report["max_deviation"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!(deviation[0] < 1e-3 && deviation[1] < 1e-3, "x/y moved: {deviation:?} m");
    assert!(deviation[2] < 5e-3 && deviation[3] < 5e-3, "θ moved: {deviation:?} rad");
}

#[test]
fn a_capture_request_is_answered_with_one_tagged_cloud_and_bad_requests_are_refused() {
    let domain = TestDomain::new("scan");
    let mut sim =
        spawn(&domain, "sim", &["service", "sim", "--clock", "lockstep", "--machine-ready"]);
    {
        let node = create_node("test-supervisor", domain.domain()).unwrap();
        let clouds = SCANNER_CLOUD.receiver(&node, 2).unwrap();
        let scanner = SCANNER_COMMAND.client(&node).unwrap();
        let request = ScannerRequest {
            request_id: 41,
            scan_set_id: 5,
            op: ScannerOp::Capture.code(),
            purpose: CloudPurpose::Model.code(),
            view_index: 3,
            view_count: 9,
            face_id: -1,
            ..Default::default()
        };
        let reply = scanner.call(request, Duration::from_secs(60)).expect("capture reply");
        assert!(reply.status.is_ok(), "{:?}", reply.status);
        assert_eq!(reply.request_id, 41);
        assert!(reply.point_count > 50_000, "{reply:?}");
        let cloud = clouds.receive().unwrap().expect("the cloud is published before the reply");
        let header = cloud.user_header();
        assert_eq!(
            (header.request_id, header.scan_set_id, header.view_index, header.view_count),
            (41, 5, 3, 9)
        );
        assert_eq!(header.cloud_id, reply.cloud_id);
        assert_eq!(cloud.payload().len() as u64, reply.point_count);
        assert_eq!(header.purpose(), Some(CloudPurpose::Model));

        let bad = ScannerRequest { request_id: 42, view_index: 9, ..request };
        let reply = scanner.call(bad, Duration::from_secs(10)).expect("reply to a bad request");
        assert_eq!(reply.status.code(), Some(ReplyCode::InvalidRequest));
        assert!(
            reply.status.message.as_str().contains("view 9 of 9"),
            "{:?}",
            reply.status.message
        );
    }
    // SAFETY: plain syscall on the child this test started.
    assert_eq!(unsafe { libc::kill(sim.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    sim.wait_success(Duration::from_secs(10));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

#[test]
fn a_bad_object_file_stops_the_simulator_with_a_message_naming_it() {
    let domain = TestDomain::new("badobj");
    let dir = std::env::temp_dir().join(format!("sandcell-badobj-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        (
            "open.toml",
            "name = \"open\"\n[[face]]\nname = \"a\"\nnormal = [0, 0, -1]\noffset = 0\n",
            "at least 4",
        ),
        ("typo.toml", "name = \"x\"\nfaces = []\n", "faces"),
        ("missing.toml", "", "cannot read"),
    ];
    for (file, text, expected) in cases {
        let path = dir.join(file);
        if !text.is_empty() {
            std::fs::write(&path, text).unwrap();
        }
        let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
        command.args(["service", "sim", "--object"]).arg(&path);
        for (key, value) in domain.env() {
            command.env(key, value);
        }
        let output = command.output().unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{file} was accepted");
        assert!(stderr.contains(file) && stderr.contains(expected), "{file}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
