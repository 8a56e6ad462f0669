//! The scanner from files: a folder recorded from the simulator's captures replays byte for
//! byte behind the scanner's services; bad folders are refused with the file named.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{TempFolder, spawn, stop};
use sandcell_ipc::msg::{
    CloudHeader, CloudPurpose, Point, ReplyCode, ScannerOp, ScannerReply, ScannerRequest,
    ServiceState,
};
use sandcell_ipc::port::SliceReceiver;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{HEARTBEAT, SCANNER_CLOUD, SCANNER_COMMAND};
use sandcell_ipc::testing::TestDomain;
use sandcell_pointcloud::{Cloud, pcd};

fn folder(domain: &TestDomain) -> TempFolder {
    TempFolder::new(&format!("{}-scans", domain.name()))
}

fn requests() -> Vec<ScannerRequest> {
    let capture =
        |id: u64, purpose: CloudPurpose, view: u32, count: u32, face: i32| ScannerRequest {
            request_id: id,
            scan_set_id: 5,
            op: ScannerOp::Capture.code(),
            purpose: purpose.code(),
            view_index: view,
            view_count: count,
            face_id: face,
            reserved: 0,
        };
    vec![
        capture(1, CloudPurpose::Model, 0, 2, -1),
        capture(2, CloudPurpose::Model, 1, 2, -1),
        capture(3, CloudPurpose::Inspect, 0, 1, 3),
        capture(4, CloudPurpose::Inspect, 0, 1, 3),
    ]
}

/// Sends every request and collects the published clouds (header and point bits).
fn capture_all(domain: &TestDomain, requests: &[ScannerRequest]) -> Vec<(CloudHeader, Vec<u32>)> {
    let node = create_node("test", domain.domain()).unwrap();
    let clouds: SliceReceiver<CloudHeader, Point> = SCANNER_CLOUD.receiver(&node, 8).unwrap();
    let client = SCANNER_COMMAND.client(&node).unwrap();
    let mut out = Vec::new();
    for request in requests {
        let reply: ScannerReply = client.call(*request, Duration::from_secs(30)).unwrap();
        assert_eq!(reply.status.code(), Some(ReplyCode::Ok), "{}", reply.status.message.as_str());
        let deadline = Instant::now() + Duration::from_secs(5);
        let sample = loop {
            if let Some(sample) = clouds.receive().unwrap() {
                break sample;
            }
            assert!(Instant::now() < deadline, "no cloud for request {}", request.request_id);
            clouds.wait(Duration::from_millis(20)).unwrap();
        };
        let bits = sample
            .payload()
            .iter()
            .flat_map(|p| [p.x.to_bits(), p.y.to_bits(), p.z.to_bits(), p.intensity.to_bits()])
            .collect();
        out.push((*sample.user_header(), bits));
    }
    out
}

fn wait_ready(domain: &TestDomain, pid: u32) {
    let node = create_node("test-beats", domain.domain()).unwrap();
    let beats = HEARTBEAT.receiver(&node, 64).unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        while let Some(beat) = beats.receive().unwrap() {
            if beat.payload().pid == pid && beat.payload().state() == Some(ServiceState::Ready) {
                return;
            }
        }
        assert!(Instant::now() < deadline, "process {pid} not ready");
        beats.wait(Duration::from_millis(20)).unwrap();
    }
}

#[test]
fn a_folder_recorded_from_simulated_views_replays_byte_for_byte() {
    let domain = TestDomain::new("scanfiles");
    let dir = folder(&domain);
    let out = dir.0.to_str().unwrap().to_owned();

    // Record: the simulator captures, `scans record` writes the folder.
    let mut sim =
        spawn(&domain, "sim", &["service", "sim", "--clock", "lockstep", "--machine-ready"]);
    let mut recorder =
        spawn(&domain, "record", &["scans", "record", "--out", &out, "--count", "4"]);
    recorder.wait_ready();
    wait_ready(&domain, sim.pid());
    let recorded = capture_all(&domain, &requests());
    recorder.wait_success(Duration::from_secs(30));
    stop(&mut sim);

    // Replay: the same requests answered from the files.
    let mut replayer =
        spawn(&domain, "scanner-files", &["service", "scanner-files", "--folder", &out]);
    wait_ready(&domain, replayer.pid());
    let replayed = capture_all(&domain, &requests());
    for ((a, a_bits), (b, b_bits)) in recorded.iter().zip(&replayed) {
        assert!(!a_bits.is_empty());
        assert!(a_bits == b_bits, "cloud {}: the points differ", a.request_id);
        let strip = |h: &CloudHeader| CloudHeader { stamp: Default::default(), ..*h };
        assert_eq!(strip(a), strip(b), "headers differ except their stamp");
    }
    assert_eq!(recorded.len(), 4);

    // A fifth inspection of face 3 was never recorded: refused with the reason.
    let node = create_node("test", domain.domain()).unwrap();
    let client = SCANNER_COMMAND.client(&node).unwrap();
    let mut fifth = requests()[3];
    fifth.request_id = 9;
    let reply: ScannerReply = client.call(fifth, Duration::from_secs(10)).unwrap();
    assert_eq!(reply.status.code(), Some(ReplyCode::InvalidRequest));
    assert!(reply.status.message.as_str().contains("2 inspection scan(s) of face 3"));
    drop((client, node));
    stop(&mut replayer);
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

fn refused(domain: &TestDomain, dir: &Path) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_sandcell"))
        .args(["service", "scanner-files", "--folder"])
        .arg(dir)
        .envs(domain.env())
        .output()
        .unwrap();
    assert!(!output.status.success(), "a bad folder must be refused");
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn a_missing_file_a_bad_manifest_or_a_malformed_pcd_is_named() {
    let domain = TestDomain::new("scanbad");
    let dir = folder(&domain);
    std::fs::create_dir_all(&dir.0).unwrap();
    let view = |file: &str| format!("[[view]]\nfile = \"{file}\"\nq = [0.0, 0.0, 0.0, 0.0]\n");

    let error = refused(&domain, &dir.0);
    assert!(error.contains("views.toml"), "no manifest: {error}");

    std::fs::write(dir.0.join("views.toml"), view("gone.pcd")).unwrap();
    let error = refused(&domain, &dir.0);
    assert!(error.contains("gone.pcd"), "missing file: {error}");

    std::fs::write(dir.0.join("views.toml"), "[[view]]\nfile = 3\n").unwrap();
    let error = refused(&domain, &dir.0);
    assert!(error.contains("views.toml") && error.contains("line"), "bad manifest: {error}");

    let mut cloud = Cloud::default();
    for i in 0..100 {
        cloud.push([i as f32, 0.0, 0.0], 0.5);
    }
    let path = dir.0.join("cut.pcd");
    pcd::write_pcd(&path, &cloud, pcd::Encoding::Binary).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 100]).unwrap();
    std::fs::write(dir.0.join("views.toml"), view("cut.pcd")).unwrap();
    let error = refused(&domain, &dir.0);
    assert!(error.contains("cut.pcd"), "malformed pcd: {error}");
    println!("{error}");
    assert!(domain.domain().leftovers().is_empty());
}
