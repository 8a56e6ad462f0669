//! `sandcell cell check`: commissioning a running cell device by device, with its services
//! started and the job paused. Each check works the device through the same services the job
//! uses and gives one pass/fail line with its figures and, when it fails, what to do:
//!
//! - services: every one healthy;
//! - robot: joint states at their rate, finite, the drives enabled, no safe torque off; on
//!   EtherCAT every drive in OP without an error code, as the driver's bus status says (the
//!   driver matched every drive's identity against the config when it started, and owns the
//!   port: no scan beside it);
//! - sensor: a bias, then the noise of the biased wrench at rest;
//! - scanner: one capture, with its points;
//! - gripper: closed and opened again, each end position confirmed (only with no part in it);
//! - belt: started at a low speed until at speed, then stopped;
//! - safety circuit: the emergency-stop chain closed, the guard door closed, the air there.
//!
//! What a check changes it puts back: the gripper's and the belt's outputs as they were.

use std::time::{Duration, Instant};

use sandcell_ipc::msg::{
    BeltOp, BeltRequest, BeltState, CloudPurpose, DeviceOp, DeviceRequest, Health, IoInput,
    IoOutput, IoRequest, IoState, JobState, ReplyStatus, ScannerOp, ScannerRequest, drive_flags,
};
use sandcell_ipc::port::CellNode;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{
    BELT_COMMAND, BELT_STATE, IO_COMMAND, IO_STATE, JOINT_STATE, ROBOT_STATUS, SCANNER_COMMAND,
    SENSOR_COMMAND, WRENCH,
};

use crate::config::{Backend, CellConfig};

/// The belt's speed for its check, Hz: slow enough for a belt with nothing on it.
const BELT_CHECK_HZ: f64 = 5.0;
/// The largest force noise (standard deviation of any axis) of a sensor at rest, N.
const MAX_FORCE_NOISE_N: f64 = 0.5;
/// The largest force a biased sensor at rest may read, N.
const MAX_FORCE_AT_REST_N: f64 = 2.0;
/// Wrenches taken for the noise.
const NOISE_SAMPLES: usize = 500;

/// One device's line.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckLine {
    /// What was checked (`robot`, `sensor`, …).
    pub device: &'static str,
    /// Passed.
    pub ok: bool,
    /// What was found, or what failed and what to do.
    pub detail: String,
}

impl std::fmt::Display for CheckLine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mark = if self.ok { "ok  " } else { "FAIL" };
        write!(f, "{mark} {}: {}", self.device, self.detail)
    }
}

fn pass(device: &'static str, detail: String) -> CheckLine {
    CheckLine { device, ok: true, detail }
}

fn fail(device: &'static str, detail: String) -> CheckLine {
    CheckLine { device, ok: false, detail }
}

/// Runs every check on the cell of `config`, which must be running with its job paused; each
/// line is printed by `each` as it is done.
pub fn run(
    config: &CellConfig,
    mut each: impl FnMut(&CheckLine),
) -> anyhow::Result<Vec<CheckLine>> {
    let domain = config.domain()?;
    let state = crate::control::cell_state(&domain, Duration::from_secs(5))?;
    let job = state.state();
    if job != Some(JobState::Paused) {
        anyhow::bail!(
            "the job is {}: the checks work the devices, so the job must be paused first \
             (`sandcell cell pause`, or start the cell with `sandcell run --paused`)",
            job.map_or("unknown", |s| s.name())
        );
    }
    let node = create_node(&format!("cell-check-{}", std::process::id()), &domain)?;
    let check = Check { config, node: &node, state };
    let mut lines = Vec::new();
    let mut done = |line: CheckLine| {
        each(&line);
        lines.push(line);
    };
    done(check.services());
    done(check.robot());
    done(check.sensor());
    done(check.scanner());
    done(check.gripper());
    done(check.belt());
    done(check.safety());
    Ok(lines)
}

struct Check<'a> {
    config: &'a CellConfig,
    node: &'a CellNode,
    state: sandcell_ipc::msg::CellState,
}

impl Check<'_> {
    fn backend(&self, device: &str) -> Backend {
        self.config
            .devices
            .all()
            .into_iter()
            .find(|(d, _)| *d == device)
            .map_or(Backend::Sim, |(_, c)| c.backend)
    }

    fn services(&self) -> CheckLine {
        let services = self.state.services();
        let unwell: Vec<String> = services
            .iter()
            .filter(|s| Health::from_code(s.health) != Some(Health::Healthy))
            .map(|s| {
                format!(
                    "{} {}",
                    s.name.as_str(),
                    Health::from_code(s.health).map_or("unknown", |h| h.name())
                )
            })
            .collect();
        if unwell.is_empty() {
            pass("services", format!("{} of {} healthy", services.len(), services.len()))
        } else {
            fail(
                "services",
                format!(
                    "{} of {} not healthy: {}; see `sandcell cell state` and the service's log in \
                     the state folder's logs/",
                    unwell.len(),
                    services.len(),
                    unwell.join(", ")
                ),
            )
        }
    }

    fn robot(&self) -> CheckLine {
        let backend = self.backend("robot");
        let states = match JOINT_STATE.receiver(self.node, 1024) {
            Ok(r) => r,
            Err(e) => return fail("robot", format!("joint states not subscribed: {e}")),
        };
        let started = Instant::now();
        let mut samples = Vec::new();
        while samples.len() < 200 && started.elapsed() < Duration::from_secs(5) {
            let _ = states.wait(Duration::from_millis(20));
            while let Ok(Some(s)) = states.receive() {
                samples.push(*s.payload());
            }
        }
        let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
            return fail(
                "robot",
                format!(
                    "no joint state in 5 s: is its driver ({}) running? `sandcell cell state`",
                    backend.name()
                ),
            );
        };
        let span_s =
            (last.stamp.cell_time_ns.saturating_sub(first.stamp.cell_time_ns)) as f64 * 1e-9;
        let rate = if span_s > 0.0 { (samples.len() - 1) as f64 / span_s } else { 0.0 };
        let finite =
            samples.iter().all(|s| s.q.iter().chain(&s.qd).chain(&s.tau).all(|v| v.is_finite()));
        let flags = last.drive_flags;
        // On EtherCAT the bus as the driver sees it (its port is the driver's: no scan beside
        // it); every drive's identity was matched against the config when the driver started.
        let bus = if backend == Backend::Ethercat {
            match self.bus() {
                Ok(text) => text,
                Err(why) => return fail("robot", why),
            }
        } else {
            String::new()
        };
        let figures = format!(
            "{} joint states at {rate:.0} Hz of cell time (backend {}){bus}",
            samples.len(),
            backend.name()
        );
        if !finite {
            fail(
                "robot",
                format!(
                    "{figures}: a joint state is not finite: check the encoders' wiring and the axes' scale"
                ),
            )
        } else if flags & drive_flags::SAFE_TORQUE_OFF != 0 {
            fail(
                "robot",
                format!(
                    "{figures}: safe torque off (the emergency-stop chain is open): close it, then `sandcell cell reset`"
                ),
            )
        } else if flags & drive_flags::WATCHDOG_TRIPPED != 0 {
            fail(
                "robot",
                format!(
                    "{figures}: the drives' command watchdog tripped: is the controller running?"
                ),
            )
        } else if !(900.0..=1100.0).contains(&rate) {
            fail(
                "robot",
                format!(
                    "{figures}: expected 1000 Hz: check the drives' cycle (cycle-us) and the host's load"
                ),
            )
        } else {
            pass("robot", format!("{figures}, drives enabled, no fault"))
        }
    }

    /// The EtherCAT driver's latest status: every drive in OP, no error code.
    fn bus(&self) -> Result<String, String> {
        let statuses = ROBOT_STATUS.receiver(self.node, 4).map_err(|e| e.to_string())?;
        let status = latest_within(&statuses, Duration::from_secs(2)).ok_or_else(|| {
            "no EtherCAT status from the driver in 2 s: is it running? `sandcell cell state`"
                .to_owned()
        })?;
        let axes = status.error_code.len();
        let in_op = (0..axes).filter(|a| status.in_op & (1 << a) != 0).count();
        let faults: Vec<String> = status
            .error_code
            .iter()
            .enumerate()
            .filter(|(_, c)| **c != 0)
            .map(|(a, c)| format!("axis {a} error code {c:#06x}"))
            .collect();
        if in_op < axes || !faults.is_empty() {
            return Err(format!(
                "{in_op} of {axes} drives in OP{}{}: `sandcell cell state` and the driver's log say \
                 why; check the drives' power and the EtherCAT cables",
                if faults.is_empty() { String::new() } else { format!(", {}", faults.join(", ")) },
                if status.fault.as_str().is_empty() {
                    String::new()
                } else {
                    format!(" ({})", status.fault.as_str())
                }
            ));
        }
        Ok(format!(
            "; {in_op} of {axes} drives in OP, each identity as configured, {} lost frames of {} cycles",
            status.lost_frames, status.cycles
        ))
    }

    fn sensor(&self) -> CheckLine {
        let wrenches = match WRENCH.receiver(self.node, 1024) {
            Ok(r) => r,
            Err(e) => return fail("sensor", format!("wrenches not subscribed: {e}")),
        };
        let client = match SENSOR_COMMAND.client(self.node) {
            Ok(c) => c,
            Err(e) => return fail("sensor", format!("its command service not reached: {e}")),
        };
        let bias = DeviceRequest { request_id: request_id(), op: DeviceOp::Bias.code(), arg: 0 };
        match client.call(bias, Duration::from_secs(10)) {
            Ok(reply) if reply.status.is_ok() => {}
            Ok(reply) => {
                return fail("sensor", format!("the bias was refused: {}", message(&reply.status)));
            }
            Err(e) => {
                return fail(
                    "sensor",
                    format!("no answer to a bias ({e}): is its driver running?"),
                );
            }
        }
        // The wrenches from after the bias's reply.
        while let Ok(Some(_)) = wrenches.receive() {}
        let started = Instant::now();
        let mut forces: Vec<[f64; 3]> = Vec::new();
        while forces.len() < NOISE_SAMPLES && started.elapsed() < Duration::from_secs(10) {
            let _ = wrenches.wait(Duration::from_millis(20));
            while let Ok(Some(w)) = wrenches.receive() {
                forces.push(w.payload().force);
            }
        }
        if forces.len() < NOISE_SAMPLES {
            return fail(
                "sensor",
                format!(
                    "{} of {NOISE_SAMPLES} wrenches in 10 s after the bias: is the sensor streaming? `cellscope hz sandcell/sensor/wrench`",
                    forces.len()
                ),
            );
        }
        let n = forces.len() as f64;
        let mean: [f64; 3] = core::array::from_fn(|k| forces.iter().map(|f| f[k]).sum::<f64>() / n);
        let std = (0..3)
            .map(|k| (forces.iter().map(|f| (f[k] - mean[k]).powi(2)).sum::<f64>() / n).sqrt())
            .fold(0.0f64, f64::max);
        let at_rest = mean.iter().map(|m| m * m).sum::<f64>().sqrt();
        let figures = format!(
            "biased; {} wrenches: noise {std:.3} N (largest axis), {at_rest:.3} N at rest",
            forces.len()
        );
        if !std.is_finite() || std > MAX_FORCE_NOISE_N {
            fail(
                "sensor",
                format!(
                    "{figures}: noise above {MAX_FORCE_NOISE_N} N: check the sensor's cable and grounding, and that nothing touches the tool"
                ),
            )
        } else if at_rest > MAX_FORCE_AT_REST_N {
            fail(
                "sensor",
                format!(
                    "{figures}: above {MAX_FORCE_AT_REST_N} N after the bias: the tool is touching something, or the sensor drifts"
                ),
            )
        } else {
            pass("sensor", figures)
        }
    }

    fn scanner(&self) -> CheckLine {
        let client = match SCANNER_COMMAND.client(self.node) {
            Ok(c) => c,
            Err(e) => return fail("scanner", format!("its command service not reached: {e}")),
        };
        // A model view of a scan set no job has: the modeler leaves it aside.
        let request = ScannerRequest {
            request_id: request_id(),
            scan_set_id: u64::MAX,
            op: ScannerOp::Capture.code(),
            purpose: CloudPurpose::Model.code(),
            view_index: 0,
            view_count: 1,
            face_id: -1,
            reserved: 0,
        };
        let started = Instant::now();
        match client.call(request, Duration::from_secs(60)) {
            Ok(reply) if reply.status.is_ok() && reply.point_count > 0 => pass(
                "scanner",
                format!(
                    "one capture: {} points in {:.1} s (cloud {})",
                    reply.point_count,
                    started.elapsed().as_secs_f64(),
                    reply.cloud_id
                ),
            ),
            Ok(reply) if reply.status.is_ok() => fail(
                "scanner",
                "a capture with no point: check the scanner's field of view and its exposure"
                    .to_owned(),
            ),
            Ok(reply) => fail("scanner", format!("the capture failed: {}", message(&reply.status))),
            Err(e) => {
                fail("scanner", format!("no answer to a capture ({e}): is its driver running?"))
            }
        }
    }

    fn gripper(&self) -> CheckLine {
        let Some(io) = self.io_state() else {
            return fail("gripper", "no I/O state: is the I/O module's driver running?".to_owned());
        };
        if !io.input(IoInput::AirOk) {
            return fail(
                "gripper",
                "no air: the cylinders cannot move: open the air supply".to_owned(),
            );
        }
        if !io.input(IoInput::GripperOpen) {
            return fail(
                "gripper",
                "not open (a part may be in it): not moved; open it at the dock, or check its open sensor".to_owned(),
            );
        }
        let client = match IO_COMMAND.client(self.node) {
            Ok(c) => c,
            Err(e) => {
                return fail(
                    "gripper",
                    format!("the I/O module's command service not reached: {e}"),
                );
            }
        };
        let set = |close: bool| {
            let request = IoRequest::set(
                request_id(),
                &[(IoOutput::GripperClose, close), (IoOutput::GripperOpen, !close)],
            );
            client
                .call(request, Duration::from_secs(10))
                .map_err(|e| e.to_string())
                .and_then(|r| if r.status.is_ok() { Ok(()) } else { Err(message(&r.status)) })
        };
        let before = (io.output(IoOutput::GripperClose), io.output(IoOutput::GripperOpen));
        let moved = |close: bool, input: IoInput| {
            let states = IO_STATE.receiver(self.node, 512).map_err(|e| e.to_string())?;
            set(close)?;
            wait_input(&states, input)
        };
        let closed = moved(true, IoInput::GripperClosed);
        let opened = moved(false, IoInput::GripperOpen);
        // The outputs as they were.
        let request = IoRequest::set(
            request_id(),
            &[(IoOutput::GripperClose, before.0), (IoOutput::GripperOpen, before.1)],
        );
        let _ = client.call(request, Duration::from_secs(10));
        match (closed, opened) {
            (Ok(c), Ok(o)) => pass(
                "gripper",
                format!(
                    "closed in {c:.0} ms, opened in {o:.0} ms (cell time), each end position confirmed"
                ),
            ),
            (Err(e), _) => fail(
                "gripper",
                format!("close: {e}: check the valve's close coil, the air and the closed sensor"),
            ),
            (_, Err(e)) => fail(
                "gripper",
                format!("open: {e}: check the valve's open coil and the open sensor"),
            ),
        }
    }

    fn belt(&self) -> CheckLine {
        let states = match BELT_STATE.receiver(self.node, 64) {
            Ok(r) => r,
            Err(e) => return fail("belt", format!("belt states not subscribed: {e}")),
        };
        let latest = |timeout: Duration| -> Option<BeltState> { latest_within(&states, timeout) };
        let Some(before) = latest(Duration::from_secs(5)) else {
            return fail("belt", "no belt state: is the converter's driver running?".to_owned());
        };
        if let Some(code) = before.fault() {
            return fail(
                "belt",
                format!(
                    "the converter has tripped (fault {code}): reset it (the job resets it on its next start of the belt)"
                ),
            );
        }
        if before.running() {
            return pass(
                "belt",
                format!(
                    "already running at {:.1} Hz{}: not started again",
                    before.frequency_hz,
                    if before.at_speed() { ", at speed" } else { "" }
                ),
            );
        }
        let client = match BELT_COMMAND.client(self.node) {
            Ok(c) => c,
            Err(e) => {
                return fail("belt", format!("the converter's command service not reached: {e}"));
            }
        };
        let send = |op: BeltOp, setpoint_hz: f64| {
            let request =
                BeltRequest { request_id: request_id(), setpoint_hz, op: op.code(), reserved: 0 };
            client
                .call(request, Duration::from_secs(10))
                .map_err(|e| e.to_string())
                .and_then(|r| if r.status.is_ok() { Ok(()) } else { Err(message(&r.status)) })
        };
        let run = send(BeltOp::SetSpeed, BELT_CHECK_HZ)
            .and_then(|()| send(BeltOp::Run, BELT_CHECK_HZ))
            .and_then(|()| {
                let deadline = Instant::now() + Duration::from_secs(20);
                loop {
                    match latest(Duration::from_secs(1)) {
                        Some(s) if s.at_speed() && (s.frequency_hz - BELT_CHECK_HZ).abs() < 1.0 => {
                            let ramp_ns =
                                s.stamp.cell_time_ns.saturating_sub(before.stamp.cell_time_ns);
                            return Ok((s, ramp_ns as f64 * 1e-9));
                        }
                        Some(s) if s.fault().is_some() => {
                            return Err(format!("it tripped: {}", s.describe()));
                        }
                        _ if Instant::now() > deadline => {
                            return Err("not at speed within 20 s".to_owned());
                        }
                        _ => {}
                    }
                }
            });
        let stopped = send(BeltOp::Stop, BELT_CHECK_HZ);
        let restored = send(BeltOp::SetSpeed, before.setpoint_hz);
        match (run, stopped.and(restored)) {
            (Ok((s, ramp_s)), Ok(())) => pass(
                "belt",
                format!(
                    "started at {BELT_CHECK_HZ} Hz: at speed ({:.2} Hz) within {ramp_s:.2} s of \
                     cell time, stopped, set-point back to {:.1} Hz",
                    s.frequency_hz, before.setpoint_hz
                ),
            ),
            (Err(e), _) => fail(
                "belt",
                format!(
                    "started at {BELT_CHECK_HZ} Hz: {e}: check the converter's enable, its reference source and the motor"
                ),
            ),
            (_, Err(e)) => fail("belt", format!("not stopped: {e}: stop it at the converter")),
        }
    }

    fn safety(&self) -> CheckLine {
        let Some(io) = self.io_state() else {
            return fail("safety", "no I/O state: is the I/O module's driver running?".to_owned());
        };
        let mut open = Vec::new();
        for (input, what, remedy) in [
            (
                IoInput::EstopClosed,
                "the emergency-stop chain is open",
                "release every emergency-stop button and reset the safety relay",
            ),
            (IoInput::DoorClosed, "the guard door is open", "close it"),
            (IoInput::AirOk, "no air", "open the air supply"),
        ] {
            if !io.input(input) {
                open.push(format!("{what}: {remedy}"));
            }
        }
        if open.is_empty() {
            pass(
                "safety",
                "the emergency-stop chain closed, the guard door closed, the air there".to_owned(),
            )
        } else {
            fail("safety", open.join("; "))
        }
    }

    fn io_state(&self) -> Option<IoState> {
        let states = IO_STATE.receiver(self.node, 16).ok()?;
        latest_within(&states, Duration::from_secs(5))
    }
}

/// Waits up to 5 s of wall time for `input` to come on in `states`; the cell time from the
/// first state received to it, ms.
fn wait_input(
    states: &sandcell_ipc::port::Receiver<IoState>,
    input: IoInput,
) -> Result<f64, String> {
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut first: Option<u64> = None;
    loop {
        while let Ok(Some(s)) = states.receive() {
            let s = s.payload();
            let t = *first.get_or_insert(s.stamp.cell_time_ns);
            if s.input(input) {
                return Ok(s.stamp.cell_time_ns.saturating_sub(t) as f64 * 1e-6);
            }
        }
        if Instant::now() > deadline {
            return Err(format!("{} not on within 5 s", input.name()));
        }
        let _ = states.wait(Duration::from_millis(20));
    }
}

/// The newest sample of `receiver`, waiting up to `timeout` for one.
fn latest_within<T>(receiver: &sandcell_ipc::port::Receiver<T>, timeout: Duration) -> Option<T>
where
    T: std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend + 'static,
{
    let deadline = Instant::now() + timeout;
    loop {
        if let Ok(Some(s)) = receiver.latest() {
            return Some(s);
        }
        if Instant::now() > deadline {
            return None;
        }
        let _ = receiver.wait(Duration::from_millis(20));
    }
}

fn message(status: &ReplyStatus) -> String {
    status.message.as_str().to_owned()
}

fn request_id() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    (u64::from(std::process::id()) << 32) | NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}
