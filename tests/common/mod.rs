//! Helpers for tests that run the real `sandcell` binary as separate processes.

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use sandcell_ipc::testing::TestDomain;

/// A process of the test, killed (by its pid) if the test ends before it does.
pub struct Proc {
    pub name: String,
    child: Child,
    lines: mpsc::Receiver<String>,
}

/// Starts `sandcell ARGS…` in the test's domain with piped stdout; stderr goes to the test's.
pub fn spawn(domain: &TestDomain, name: &str, args: &[&str]) -> Proc {
    spawn_with(domain, name, args, Stdio::null())
}

/// Like [`spawn`] with the given stdin.
pub fn spawn_with(domain: &TestDomain, name: &str, args: &[&str], stdin: Stdio) -> Proc {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.args(args).stdin(stdin).stdout(Stdio::piped()).stderr(Stdio::inherit());
    for (key, value) in domain.env() {
        command.env(key, value);
    }
    command.env("SANDCELL_LOG", "warn");
    let mut child = command.spawn().unwrap_or_else(|e| panic!("spawning {name}: {e}"));
    let stdout: ChildStdout = child.stdout.take().expect("piped stdout");
    let (tx, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Proc { name: name.to_owned(), child, lines }
}

impl Proc {
    /// The next JSON line on stdout, within `timeout`.
    pub fn json(&self, timeout: Duration) -> serde_json::Value {
        let line = self
            .lines
            .recv_timeout(timeout)
            .unwrap_or_else(|e| panic!("{}: no output line within {timeout:?} ({e})", self.name));
        serde_json::from_str(&line)
            .unwrap_or_else(|e| panic!("{}: not JSON: {line:?} ({e})", self.name))
    }

    /// Waits for the `{"ready":true}` line.
    pub fn wait_ready(&self) {
        let line = self.json(Duration::from_secs(20));
        assert_eq!(line["ready"], true, "{}: expected ready, got {line}", self.name);
    }

    /// Waits up to `timeout` for the process to exit and asserts that it succeeded.
    pub fn wait_success(&mut self, timeout: Duration) {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().expect("try_wait") {
                assert!(status.success(), "{} exited with {status}", self.name);
                return;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "{} still running after {timeout:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The process's stdin, if piped.
    pub fn close_stdin(&mut self) {
        drop(self.child.stdin.take());
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Disk blocks actually used by the domain's shared-memory files, bytes (tmpfs allocates a page
/// only when it is written, so this is the physical memory the files hold).
pub fn shm_bytes_used(domain: &TestDomain) -> u64 {
    use std::os::unix::fs::MetadataExt;
    domain
        .domain()
        .resources()
        .iter()
        .filter(|path| path.starts_with("/dev/shm"))
        .filter_map(|path| std::fs::metadata(path).ok())
        .map(|meta| meta.blocks() * 512)
        .sum()
}

/// The scan set of CELL.md §1 (8 turns of θ2 and one tilted view) of an object from `objects/`,
/// captured by the simulator in-process, with the world that captured it.
pub fn scan_set(object_file: &str) -> (sandcell_sim::world::World, Vec<sandcell_modeler::View>) {
    use nalgebra::Vector4;
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("objects").join(object_file);
    let object = sandcell_sim::object::Object::load(&path).unwrap();
    let mut world = sandcell_sim::world::World::new(sandcell_sim::SimConfig::default(), object);
    let mut views = Vec::new();
    for (i, q) in sandcell_cell::CellGeometry::default().scan_views(8).into_iter().enumerate() {
        world
            .set_state(sandcell_sim::dynamics::State { q: Vector4::from(q), qd: Vector4::zeros() });
        let (points, _) = world.capture(i as u64 + 1);
        let mut cloud = sandcell_pointcloud::Cloud::with_capacity(points.len());
        for p in points {
            cloud.push([p.x, p.y, p.z], p.intensity);
        }
        views.push(sandcell_modeler::View { cloud, q });
    }
    (world, views)
}

/// The watch box as the modeler would describe it.
pub fn watch_box_model(model_id: u64) -> sandcell_ipc::msg::ObjectModel {
    let object = sandcell_sim::object::Object::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"),
    )
    .unwrap();
    let mut model = sandcell_ipc::msg::ObjectModel {
        model_id,
        face_count: object.faces.len() as u32,
        ..Default::default()
    };
    for (i, face) in object.faces.iter().enumerate() {
        let mut wire = sandcell_ipc::msg::Face {
            normal: face.normal.into(),
            offset_m: face.offset,
            centroid: face.centroid.coords.into(),
            area_m2: face.area_m2,
            vertex_count: face.polygon.len() as u32,
            face_id: i as u32,
            sandable: u32::from(face.sandable),
            ..sandcell_ipc::msg::Face::default()
        };
        for (slot, v) in wire.vertices.iter_mut().zip(&face.polygon) {
            *slot = v.coords.into();
        }
        model.faces[i] = wire;
    }
    model
}
