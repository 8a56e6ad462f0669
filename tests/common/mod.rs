//! Helpers for tests that run the real `sandcell` binary as separate processes.

#![allow(dead_code)]

pub mod cell;
pub mod modbus;
pub mod netns;
pub mod stray;

use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use sandcell_ipc::msg::{
    ControllerOp, ControllerReply, ControllerRequest, DeviceOp, DeviceRequest, Heartbeat,
    PlannerOp, PlannerRequest, ReplyCode, SegmentOutcome,
};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{
    CONTROLLER_COMMAND, HEARTBEAT, JOINT_STATE, OBJECT_MODEL, PLANNER_COMMAND, ROBOT_COMMAND,
    SENSOR_COMMAND,
};
use sandcell_ipc::testing::TestDomain;

/// A process of the test, killed (by its pid) if the test ends before it does.
pub struct Proc {
    pub name: String,
    child: Started,
    lines: mpsc::Receiver<String>,
}

/// Starts `sandcell ARGS…` in the test's domain with piped stdout; stderr goes to the test's.
pub fn spawn(domain: &TestDomain, name: &str, args: &[&str]) -> Proc {
    spawn_with(domain, name, args, Stdio::null())
}

/// Like [`spawn`] with the given stdin.
pub fn spawn_with(domain: &TestDomain, name: &str, args: &[&str], stdin: Stdio) -> Proc {
    spawn_env(domain, name, args, stdin, &[])
}

/// Like [`spawn_with`] with more environment variables.
pub fn spawn_env(
    domain: &TestDomain,
    name: &str,
    args: &[&str],
    stdin: Stdio,
    env: &[(&str, &str)],
) -> Proc {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.args(args).stdin(stdin).stdout(Stdio::piped()).stderr(Stdio::inherit());
    for (key, value) in domain.env() {
        command.env(key, value);
    }
    command.envs(env.iter().copied());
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
    Proc { name: name.to_owned(), child: Started(child), lines }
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

    /// The next JSON line on stdout, or `None` if none came within `timeout`.
    pub fn try_json(&self, timeout: Duration) -> Option<serde_json::Value> {
        let line = self.lines.recv_timeout(timeout).ok()?;
        Some(
            serde_json::from_str(&line)
                .unwrap_or_else(|e| panic!("{}: not JSON: {line:?} ({e})", self.name)),
        )
    }

    /// Waits for the `{"ready":true}` line.
    pub fn wait_ready(&self) {
        let line = self.json(Duration::from_secs(20));
        assert_eq!(line["ready"], true, "{}: expected ready, got {line}", self.name);
    }

    /// Waits up to `timeout` for the process to exit and asserts that it succeeded; on failure
    /// the panic shows the last 40 lines it printed.
    pub fn wait_success(&mut self, timeout: Duration) {
        let deadline = std::time::Instant::now() + timeout;
        let mut lines = Vec::new();
        loop {
            lines.extend(self.lines.try_iter());
            if let Some(status) = self.child.0.try_wait().expect("try_wait") {
                // The rest of what it printed: the reader thread ends at the end of its output.
                let until = std::time::Instant::now() + Duration::from_secs(2);
                while let Ok(line) = self
                    .lines
                    .recv_timeout(until.saturating_duration_since(std::time::Instant::now()))
                {
                    lines.push(line);
                }
                let tail = lines[lines.len().saturating_sub(40)..].join("\n");
                assert!(
                    status.success(),
                    "{} exited with {status}; it printed:\n{tail}",
                    self.name
                );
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

    /// Waits up to `timeout` for the process to exit; its status.
    pub fn wait_exit(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.0.try_wait().expect("try_wait") {
                return status;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "{} still running after {timeout:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// True once the process has exited (its status is kept for [`Proc::wait_exit`]).
    pub fn exited(&mut self) -> bool {
        self.child.0.try_wait().expect("try_wait").is_some()
    }

    /// Writes one line to the process's stdin (spawned with `Stdio::piped()`).
    pub fn send_line(&mut self, line: &str) {
        use std::io::Write as _;
        let stdin = self.child.0.stdin.as_mut().expect("spawned with a piped stdin");
        writeln!(stdin, "{line}")
            .and_then(|()| stdin.flush())
            .unwrap_or_else(|e| panic!("{}: stdin: {e}", self.name));
    }

    /// The process's stdin, if piped.
    pub fn close_stdin(&mut self) {
        drop(self.child.0.stdin.take());
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.0.id()
    }

    /// Waits up to `timeout` for the process to exit; its status and every line it printed
    /// that was not read before.
    pub fn lines_until_exit(
        &mut self,
        timeout: Duration,
    ) -> (std::process::ExitStatus, Vec<String>) {
        let status = self.wait_exit(timeout);
        // The reader thread ends at the pipe's end of file.
        let mut lines = Vec::new();
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            lines.push(line);
        }
        (status, lines)
    }
}

/// A process a test started, killed by its pid if the test ends before it does (a [`Proc`]'s,
/// or one a test started with a command of its own: in a network namespace, its output where
/// the test wants it).
pub struct Started(pub Child);

impl Drop for Started {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// A fresh folder `sandcell-NAME-PID` in the temporary directory, removed when dropped.
pub struct TempFolder(pub std::path::PathBuf);

impl TempFolder {
    /// Creates it empty (removing what an earlier run of the same name left).
    pub fn new(name: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("sandcell-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempFolder {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Asks the modeler for `op` on scan set `scan_set_id` of `view_count` views (the request id
/// made from both), waiting up to 120 s for the reply.
pub fn modeler_call(
    client: &sandcell_ipc::port::Client<
        sandcell_ipc::msg::ModelerRequest,
        sandcell_ipc::msg::ModelerReply,
    >,
    op: sandcell_ipc::msg::ModelerOp,
    scan_set_id: u64,
    view_count: u32,
) -> sandcell_ipc::msg::ModelerReply {
    let request = sandcell_ipc::msg::ModelerRequest {
        request_id: scan_set_id * 10 + op.code() as u64,
        scan_set_id,
        op: op.code(),
        view_count,
    };
    client.call(request, Duration::from_secs(120)).unwrap()
}

/// Publishes one view of a scan set to the modeler and, unless it is the set's last, waits until
/// the modeler has taken it: a build of the set then lacks only the views after it. (The
/// modeler's cloud buffer holds four samples: views published faster than it takes them would
/// push each other out. It answers a request only after taking the samples published before it,
/// so after the last view the build itself can follow at once.) Views go in index order.
pub fn send_view(
    clouds: &mut sandcell_ipc::port::SliceSender<
        sandcell_ipc::msg::CloudHeader,
        sandcell_ipc::msg::Point,
    >,
    modeler: &sandcell_ipc::port::Client<
        sandcell_ipc::msg::ModelerRequest,
        sandcell_ipc::msg::ModelerReply,
    >,
    header: sandcell_ipc::msg::CloudHeader,
    points: &[sandcell_ipc::msg::Point],
) {
    clouds.send_from_slice(header, points).unwrap();
    let (view, count) = (header.view_index, header.view_count);
    if view + 1 >= count {
        return;
    }
    let reply =
        modeler_call(modeler, sandcell_ipc::msg::ModelerOp::Build, header.scan_set_id, count);
    let missing: Vec<u32> = (view + 1..count).collect();
    let message = reply.status.message.as_str();
    assert!(
        reply.status.code() == Some(ReplyCode::OutOfOrder)
            && message.contains(&format!("lacks views {missing:?}")),
        "the modeler after view {view} of scan set {}: {message}",
        header.scan_set_id
    );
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
    for (i, q) in sandcell_cell::CellGeometry::default()
        .scan_views(sandcell_cell::SCAN_TURNS)
        .into_iter()
        .enumerate()
    {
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

/// Calls `plan` until the planner has the model it names (a model is a published sample the
/// planner takes on its next round), at most 10 s; the last reply. Between the calls `models`
/// hands its last sample to a planner that subscribed after it was sent (a planner just
/// started).
pub fn once_model_received(
    models: &sandcell_ipc::port::Sender<sandcell_ipc::msg::ObjectModel>,
    mut plan: impl FnMut() -> sandcell_ipc::msg::PlannerReply,
) -> sandcell_ipc::msg::PlannerReply {
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    loop {
        models.connect_new_receivers().unwrap();
        let reply = plan();
        let missing = reply.status.code() == Some(ReplyCode::OutOfOrder)
            && reply.status.message.as_str().contains("has not been received");
        if !missing || std::time::Instant::now() > deadline {
            return reply;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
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

/// A planner config with a contact phase of `seconds`, in a directory the test removes.
struct PlannerConfigFile(std::path::PathBuf);

impl PlannerConfigFile {
    fn new(name: &str, seconds: f64) -> Self {
        let dir = std::env::temp_dir().join(format!("sandcell-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("planner.toml");
        std::fs::write(&file, format!("[contact]\nduration-s = {seconds}\n")).unwrap();
        Self(file)
    }
}

impl Drop for PlannerConfigFile {
    fn drop(&mut self) {
        if let Some(dir) = self.0.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

pub fn stop(process: &mut Proc) {
    // SAFETY: plain syscall on a child this test started.
    assert_eq!(unsafe { libc::kill(process.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    process.wait_success(Duration::from_secs(10));
}

/// Drives one face of the watch box: plan, to the scan station, the four sanding segments,
/// back to the scan station. Returns the final replies of the six segments.
pub fn sand_one_face(
    domain: &TestDomain,
    clock: &str,
    sand_s: f64,
) -> (Vec<ControllerReply>, Option<Heartbeat>) {
    let config = PlannerConfigFile::new(&format!("ctl-{clock}"), sand_s);
    let config_arg = config.0.to_string_lossy().into_owned();
    let mut sim = spawn(domain, "sim", &["service", "sim", "--clock", clock, "--machine-ready"]);
    let mut planner = spawn(domain, "planner", &["service", "planner", "--config", &config_arg]);
    let mut controller = spawn(domain, "controller", &["service", "controller", "--clock", clock]);
    let mut finals = Vec::new();
    let mut controller_health = None;
    {
        let node = create_node("test-supervisor", domain.domain()).unwrap();
        let mut models = OBJECT_MODEL.sender(&node).unwrap();
        let states = JOINT_STATE.receiver(&node, 4).unwrap();
        let health = HEARTBEAT.receiver(&node, 1024).unwrap();
        let planner_client = PLANNER_COMMAND.client(&node).unwrap();
        let controller_client = CONTROLLER_COMMAND.client(&node).unwrap();
        let robot = ROBOT_COMMAND.client(&node).unwrap();
        let sensor = SENSOR_COMMAND.client(&node).unwrap();
        let device =
            |op: DeviceOp| DeviceRequest { request_id: op.code() as u64, op: op.code(), arg: 0 };
        let reply = sensor.call(device(DeviceOp::Bias), Duration::from_secs(20)).unwrap();
        assert!(reply.status.is_ok(), "{:?}", reply.status);
        let reply = robot.call(device(DeviceOp::Release), Duration::from_secs(20)).unwrap();
        assert!(reply.status.is_ok(), "{:?}", reply.status);

        // Out of order: a segment nobody published.
        let refused = controller_client
            .call(
                ControllerRequest {
                    request_id: 1,
                    segment_id: 77,
                    op: ControllerOp::Execute.code(),
                    reserved: 0,
                },
                Duration::from_secs(20),
            )
            .unwrap();
        assert_eq!(refused.status.code(), Some(ReplyCode::OutOfOrder), "{:?}", refused.status);
        assert!(refused.status.message.as_str().contains("segment 77"), "{:?}", refused.status);

        models.send(watch_box_model(1)).unwrap();
        let q_now = || {
            let deadline = std::time::Instant::now() + Duration::from_secs(10);
            loop {
                if let Some(state) = states.latest().unwrap() {
                    return state.q;
                }
                assert!(std::time::Instant::now() < deadline, "no joint state");
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        let plan_call = |request_id: u64, op: PlannerOp, face_id: i32| {
            let request = PlannerRequest {
                request_id,
                model_id: 1,
                q_start: q_now(),
                op: op.code(),
                face_id,
            };
            let reply = once_model_received(&models, || {
                planner_client.call(request, Duration::from_secs(60)).unwrap()
            });
            assert!(reply.status.is_ok(), "{op:?}: {:?}", reply.status);
            reply
        };
        let plan = plan_call(10, PlannerOp::Plan, -1);
        let face = plan.order[0] as i32;
        let execute = |request_id: u64, segment_id: u64| {
            let request = ControllerRequest {
                request_id,
                segment_id,
                op: ControllerOp::Execute.code(),
                reserved: 0,
            };
            let pending = controller_client.request(request).unwrap();
            let accepted = controller_client.wait_reply(&pending, Duration::from_secs(20)).unwrap();
            assert!(accepted.status.is_ok(), "segment {segment_id}: {:?}", accepted.status);
            assert_eq!(accepted.outcome, SegmentOutcome::Accepted.code());
            controller_client.wait_reply(&pending, Duration::from_secs(240)).unwrap()
        };
        let mut request_id = 100;
        for op in [PlannerOp::ToScanStation, PlannerOp::Segments, PlannerOp::ToScanStation] {
            let published = plan_call(request_id, op, face);
            for k in 0..published.segment_count as u64 {
                request_id += 1;
                finals.push(execute(request_id, published.first_segment_id + k));
            }
        }
        // The controller's first heartbeat sent after the last segment ended (one comes every
        // 100 ms), which counts every tick of the segments.
        let done_ns = sandcell_ipc::runtime::mono_now_ns();
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        loop {
            while let Some(sample) = health.receive().unwrap() {
                let beat = *sample.payload();
                if beat.service.as_str() == "controller" && beat.stamp.publish_mono_ns > done_ns {
                    controller_health = Some(beat);
                    break;
                }
            }
            if controller_health.is_some() || std::time::Instant::now() >= deadline {
                break;
            }
            health.wait(Duration::from_millis(20)).unwrap();
        }
    }
    for process in [&mut controller, &mut planner, &mut sim] {
        stop(process);
    }
    (finals, controller_health)
}
