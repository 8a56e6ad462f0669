//! Bad input to the real binaries: every case gets an error that names the input and what to
//! do, no process panics, and a service that refuses a request keeps serving.
//!
//! Here: corrupted PLY views (offline modeling and the file scanner), a view above a cloud
//! sample's capacity, empty and NaN/inf clouds sent to a running modeler, a non-convex and an
//! unbounded object file, config values out of range, and operator commands out of order.
//! Elsewhere: a cut binary-compressed PCD, empty and NaN views offline
//! (`offline_model.rs`), a cut PCD for the file scanner (`scanner_files.rs`), object files
//! with too few faces or unknown keys (`sim_processes.rs`), unknown config keys and wrong types
//! (`supervisor.rs`), sanding before a plan and unknown segments (`common::sand_one_face`), the
//! planner before a plan and for faces that do not exist (`planner_process.rs`), the inspector
//! for unknown faces (`cloud_services.rs`), captures out of range (`sim_processes.rs`), and
//! garbage datagrams from a force sensor (`netft.rs`).

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::cell::{CellDir, cell_command, faces_done, wait_for};
use common::{TempFolder, spawn};
use sandcell_ipc::msg::{
    CloudFrame, CloudHeader, CloudPurpose, MAX_CLOUD_POINTS, ModelerOp, Point, ReplyCode,
};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{MODELER_COMMAND, SCANNER_CLOUD};
use sandcell_ipc::testing::TestDomain;
use sandcell_pointcloud::{Cloud, pcd, ply};

/// `sandcell ARGS…` in `domain` (if any): (success, stderr); asserts it did not panic.
fn run(domain: Option<&TestDomain>, args: &[&str], paths: &[&Path]) -> (bool, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.args(args).args(paths);
    if let Some(domain) = domain {
        for (key, value) in domain.env() {
            command.env(key, value);
        }
    }
    let out = command.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    (out.status.success(), stderr)
}

fn small_cloud(n: usize) -> Cloud {
    let mut cloud = Cloud::default();
    for i in 0..n {
        cloud.push([0.3 + i as f32 * 1e-5, 0.3, 0.3], 0.5);
    }
    cloud
}

fn manifest(file: &str) -> String {
    format!("[[view]]\nfile = \"{file}\"\nq = [0, 0, 0, 0]\n")
}

#[test]
fn corrupted_ply_views_and_a_view_above_capacity_are_refused_naming_the_file() {
    let dir = TempFolder::new("bad-ply");
    // A binary PLY cut in the middle of its vertices, and one whose header lies.
    ply::write_ply(&dir.0.join("cut.ply"), &small_cloud(5000), true).unwrap();
    let bytes = std::fs::read(dir.0.join("cut.ply")).unwrap();
    std::fs::write(dir.0.join("cut.ply"), &bytes[..bytes.len() / 2]).unwrap();
    std::fs::write(
        dir.0.join("liar.ply"),
        "ply\nformat ascii 1.0\nelement vertex 100\nproperty float x\nproperty float y\n\
         property float z\nend_header\n0.1 0.2 0.3\n0.2 0.3 oops\n",
    )
    .unwrap();
    std::fs::write(dir.0.join("junk.ply"), b"\x00\x01not a ply at all").unwrap();
    for file in ["cut.ply", "liar.ply", "junk.ply"] {
        std::fs::write(dir.0.join("views.toml"), manifest(file)).unwrap();
        let (ok, stderr) = run(None, &["model", "--views"], &[&dir.0]);
        assert!(!ok && stderr.contains(file), "model --views, {file}: {stderr}");
        let domain = TestDomain::new("badply");
        let (ok, stderr) = run(Some(&domain), &["service", "scanner-files", "--folder"], &[&dir.0]);
        assert!(!ok && stderr.contains(file), "scanner-files, {file}: {stderr}");
        println!("{file}: {}", stderr.lines().last().unwrap_or_default());
    }

    // One point more than a cloud sample carries.
    pcd::write_pcd(
        &dir.0.join("huge.pcd"),
        &small_cloud(MAX_CLOUD_POINTS + 1),
        pcd::Encoding::Binary,
    )
    .unwrap();
    std::fs::write(dir.0.join("views.toml"), manifest("huge.pcd")).unwrap();
    let domain = TestDomain::new("badhuge");
    let (ok, stderr) = run(Some(&domain), &["service", "scanner-files", "--folder"], &[&dir.0]);
    assert!(
        !ok && stderr.contains("huge.pcd")
            && stderr.contains(&format!("above the {MAX_CLOUD_POINTS}")),
        "{stderr}"
    );
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

#[test]
fn a_running_modeler_refuses_empty_and_non_finite_views_and_then_builds_from_good_ones() {
    let domain = TestDomain::new("badviews");
    let mut modeler = spawn(&domain, "modeler", &["service", "modeler"]);
    {
        let node = create_node("test-supervisor", domain.domain()).unwrap();
        let mut clouds = SCANNER_CLOUD.sender(&node).unwrap();
        let client = MODELER_COMMAND.client(&node).unwrap();
        let call = |op: ModelerOp, scan_set_id: u64, view_count: u32| {
            common::modeler_call(&client, op, scan_set_id, view_count)
        };
        let header = |scan_set_id: u64, view: u32, views: u32| CloudHeader {
            cloud_id: scan_set_id * 100 + u64::from(view),
            scan_set_id,
            view_index: view,
            view_count: views,
            purpose: CloudPurpose::Model.code(),
            frame: CloudFrame::World.code(),
            face_id: -1,
            ..CloudHeader::default()
        };
        let nan =
            Point { x: f32::NAN, y: f32::INFINITY, z: f32::NEG_INFINITY, intensity: f32::NAN };
        let bad_views: [(&str, Vec<Point>); 2] = [("empty", Vec::new()), ("nan", vec![nan; 5000])];
        for (i, (what, points)) in bad_views.iter().enumerate() {
            let set = i as u64 + 1;
            assert!(call(ModelerOp::BeginScanSet, set, 1).status.is_ok());
            // The build may follow the view at once: the modeler takes the samples published
            // before a request before it answers the request.
            common::send_view(&mut clouds, &client, header(set, 0, 1), points);
            let reply = call(ModelerOp::Build, set, 1);
            assert_eq!(reply.status.code(), Some(ReplyCode::Failed), "{what}: {:?}", reply.status);
            let message = reply.status.message.as_str();
            assert!(
                message.contains("view 0") && message.contains("field limits"),
                "{what}: {message}"
            );
            println!("{what} view: {message}");
        }

        // Nothing lost: the same process builds the watch box from a good scan set.
        let (_, views) = common::scan_set("watch_box.toml");
        let set = 3;
        assert!(call(ModelerOp::BeginScanSet, set, views.len() as u32).status.is_ok());
        for (v, view) in views.iter().enumerate() {
            let points: Vec<Point> = view
                .cloud
                .points
                .iter()
                .zip(&view.cloud.intensity)
                .map(|(p, &intensity)| Point { x: p[0], y: p[1], z: p[2], intensity })
                .collect();
            let header =
                CloudHeader { q_at_capture: view.q, ..header(set, v as u32, views.len() as u32) };
            common::send_view(&mut clouds, &client, header, &points);
        }
        let built = call(ModelerOp::Build, set, views.len() as u32);
        assert!(built.status.is_ok(), "{:?}", built.status);
        assert_eq!(built.face_count, 14, "13 sandable faces and the held one");
    }
    common::stop(&mut modeler);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

#[test]
fn a_non_convex_or_unbounded_object_file_is_refused_naming_it() {
    let dir = TempFolder::new("bad-obj");
    // A cube's eight corners and a ninth vertex pressed 10 mm into its top: not convex.
    let mut mesh = Cloud::default();
    for corner in 0..8 {
        let c = |bit: i32| if corner & bit != 0 { 0.05 } else { -0.05 };
        mesh.push([c(1), c(2), c(4)], 0.0);
    }
    mesh.push([0.0, 0.0, 0.04], 0.0);
    ply::write_ply(&dir.0.join("dented.ply"), &mesh, false).unwrap();
    // Three half-spaces bound nothing.
    std::fs::write(
        dir.0.join("open.toml"),
        "name = \"open\"\n[[face]]\nname = \"a\"\nnormal = [0, 0, -1]\noffset = 0\n\
         [[face]]\nname = \"b\"\nnormal = [1, 0, 0]\noffset = 0.05\n\
         [[face]]\nname = \"c\"\nnormal = [0, 1, 0]\noffset = 0.05\n",
    )
    .unwrap();
    let domain = TestDomain::new("badobj");
    for (file, expected) in [("dented.ply", "not convex"), ("open.toml", "at least 4")] {
        let (ok, stderr) =
            run(Some(&domain), &["service", "sim", "--object"], &[&dir.0.join(file)]);
        assert!(!ok && stderr.contains(file) && stderr.contains(expected), "{file}: {stderr}");
        println!("{file}: {}", stderr.lines().last().unwrap_or_default());
    }
}

#[test]
fn config_values_out_of_range_are_refused_naming_the_key() {
    let cell = CellDir::new("badrange");
    let good = std::fs::read_to_string(cell.0.join("cell.toml")).unwrap();
    let cases = [
        (
            good.replace("heartbeat-timeout-ms = 500", "heartbeat-timeout-ms = 50"),
            "heartbeat-timeout-ms",
        ),
        (good.replace("[batch]", "[quality]\nmax-attempts = 0\n[batch]"), "quality.max-attempts"),
        (good.replace("busy-timeout-s = 300", "busy-timeout-s = -1"), "busy-timeout-s"),
        (good.replace("objects = 1", "objects = -2"), "objects"),
    ];
    for (text, key) in cases {
        assert_ne!(text, good, "the case for {key} changed nothing");
        let path = cell.0.join("bad.toml");
        std::fs::write(&path, &text).unwrap();
        let (ok, stderr) = run(None, &["config", "check"], &[&path]);
        assert!(!ok && stderr.contains(key), "{key}: {stderr}");
        println!("{key}: {}", stderr.lines().last().unwrap_or_default());
    }
}

#[test]
fn operator_commands_out_of_order_are_refused_and_the_batch_goes_on() {
    let domain = TestDomain::new("badcmd");
    let cell = CellDir::new("badcmd");
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    wait_for("one face done", Duration::from_secs(300), || !faces_done(&cell.journal()).is_empty());
    // Each refused with the reason (any one of the listed words, by the state it finds).
    let cases: [(&[&str], &[&str]); 4] = [
        (&["resume"], &["not paused"]),
        (&["swap", "scanner", "files"], &["pause first", "contact"]),
        (&["swap", "robot", "netft"], &["robot", "pause first", "contact"]),
        (&["swap", "sensor", "laser"], &["laser"]),
    ];
    for (args, expected) in cases {
        let (ok, text) = cell_command(&domain, &config, args);
        assert!(!ok && expected.iter().any(|e| text.contains(e)), "{args:?}: {text}");
        assert!(!text.contains("panicked"), "{text}");
        println!("cell {}: {}", args.join(" "), text.trim());
    }
    // The batch goes on to its end.
    supervisor.wait_success(Duration::from_secs(600));
    let done = faces_done(&cell.journal());
    assert_eq!(done.len(), 13, "{done:?}");
    assert!(done.iter().all(|(_, passed)| *passed), "{done:?}");
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
