//! The controller process: a 1 kHz loop woken by each joint state, which reads the newest
//! wrench, runs the executor, and publishes the joint command and a status record for that
//! tick; between ticks it takes the trajectory segments the planner publishes and the
//! supervisor's requests.

use core::time::Duration;
use std::collections::VecDeque;
use std::path::PathBuf;

use clap::Args;
use nalgebra::Point3;
use sandcell_cell::CellGeometry;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    CommandMode, ControlPhase, ControllerOp, ControllerReply, ControllerRequest, ControllerStatus,
    JointCommand, ObjectModel, ReplyCode, ReplyStatus, SegmentKind, SegmentOutcome, ServiceState,
    TrajectoryHeader, drive_flags, sensor_flags,
};
use sandcell_ipc::port::{Request, Spin};
use sandcell_ipc::runtime::{ClockMode, RealtimeConfig, Runtime, RuntimeOptions, mono_now_ns};
use sandcell_ipc::services::{
    CONTROLLER_COMMAND, CONTROLLER_STATUS, JOINT_COMMAND, JOINT_STATE, OBJECT_MODEL, TRAJECTORY,
    WRENCH,
};

use crate::executor::{
    Command, ContactSpec, Ending, Executor, ExecutorParams, Inputs, Kind, Phase, Refused, Report,
    Segment, Waypoint,
};

/// Arguments of `sandcell service controller`.
#[derive(Debug, Args, Clone)]
pub struct ControllerArgs {
    /// The controller's configuration file (defaults for every key not given).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The clock: `realtime` (a joint state older than 3 ms of wall time stops the robot) or
    /// `lockstep` (the simulator waits for every command).
    #[arg(long, default_value = "realtime")]
    pub clock: ClockMode,
    /// Run under normal scheduling (by default the realtime clock asks for SCHED_FIFO and
    /// locked memory, and falls back with a warning when the system refuses).
    #[arg(long)]
    pub no_realtime: bool,
}

/// A controller config file cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// It cannot be read.
    #[error("cannot read the controller config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// It is not a valid controller config.
    #[error("the controller config {path} is invalid: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// Reads a controller config file (defaults for every key not given).
pub fn load_config(path: &std::path::Path) -> Result<ExecutorParams, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
    toml::from_str(&text)
        .map_err(|e| ConfigError::Invalid { path: path.to_owned(), message: e.to_string() })
}

/// Segments kept for execution requests (the newest last).
const KEPT_SEGMENTS: usize = 32;

/// The period of the loop, s.
const DT_S: f64 = 1e-3;

/// The longest wait for a joint state in one round of the loop.
const STATE_WAIT: Duration = Duration::from_millis(3);
/// How much later than [`STATE_WAIT`] a round may wake before it counts as a stall of this
/// process, ns.
const ROUND_SLACK_NS: u64 = 1_000_000;

/// A segment from the wire, with the face it concerns.
struct Received {
    header: TrajectoryHeader,
    waypoints: Vec<Waypoint>,
}

/// How long an execution request waits for a segment the segments' thread has not handed
/// over yet, ns.
const SEGMENT_GRACE_NS: u64 = 1_000_000_000;

/// Takes the planner's segments off shared memory and hands them to the 1 kHz loop, on a
/// thread of its own under normal scheduling: a copy touches every page of the segment's slot
/// (up to 65,536 waypoints, 6.8 MB), and on a host short of memory those first touches held
/// the loop for 13 ms, long enough for the drives' watchdog. Ends when the process stops or
/// the loop is gone.
fn receive_segments(
    domain: &Domain,
    segments: &std::sync::mpsc::SyncSender<Received>,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<()> {
    if let Err(error) = sandcell_ipc::runtime::normal_scheduling() {
        tracing::warn!(%error, "the segments' thread keeps real-time scheduling");
    }
    let node = sandcell_ipc::runtime::create_node("controller-segments", domain)?;
    let trajectories = TRAJECTORY.receiver(&node, 16)?;
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        trajectories.wait(Duration::from_millis(50))?;
        while let Some(sample) = trajectories.receive()? {
            let header = *sample.user_header();
            let waypoints = sample
                .payload()
                .iter()
                .map(|w| Waypoint { t_s: w.t_s, q: w.q, qd: w.qd, qdd: w.qdd })
                .collect();
            if segments.send(Received { header, waypoints }).is_err() {
                return Ok(());
            }
        }
    }
    Ok(())
}

/// How the segments' thread ended.
fn segments_result(thread: std::thread::JoinHandle<anyhow::Result<()>>) -> anyhow::Result<()> {
    match thread.join() {
        Ok(result) => result.map_err(|error| error.context("the segments' thread stopped")),
        Err(_) => Err(anyhow::anyhow!("the segments' thread panicked")),
    }
}

/// Why the segments' thread stopped, for the loop that lost it.
fn segments_stopped(thread: std::thread::JoinHandle<anyhow::Result<()>>) -> anyhow::Error {
    match segments_result(thread) {
        Err(error) => error,
        Ok(()) => anyhow::anyhow!("the segments' thread stopped"),
    }
}

/// Runs the controller until SIGTERM/SIGINT.
pub fn run(args: ControllerArgs) -> anyhow::Result<()> {
    let params = match &args.config {
        Some(path) => load_config(path)?,
        None => ExecutorParams::default(),
    };
    let geometry = CellGeometry::default();
    let mut exec = Executor::new(&geometry, &params)?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let options = RuntimeOptions {
        clock: args.clock,
        realtime: (args.clock == ClockMode::Realtime && !args.no_realtime)
            .then(RealtimeConfig::default),
        ..RuntimeOptions::new("controller", domain)
    };
    let mut rt = Runtime::start(options)?;
    let states = JOINT_STATE.receiver(&rt.node, 16)?;
    let wrenches = WRENCH.receiver(&rt.node, 16)?;
    let (segment_sender, segments) = std::sync::mpsc::sync_channel(KEPT_SEGMENTS);
    let segment_thread = {
        let (domain, stop) = (rt.domain().clone(), rt.shutdown_flag());
        std::thread::Builder::new()
            .name("segments".into())
            .spawn(move || receive_segments(&domain, &segment_sender, &stop))
            .map_err(|e| anyhow::anyhow!("starting the segments' thread: {e}"))?
    };
    let mut deferred = Vec::new();
    let models = OBJECT_MODEL.receiver(&rt.node, 2)?;
    let mut commands = JOINT_COMMAND.sender(&rt.node)?;
    let mut status = CONTROLLER_STATUS.sender(&rt.node)?;
    let server = CONTROLLER_COMMAND.server(&rt.node)?;
    let mut kept: VecDeque<Received> = VecDeque::new();
    let mut model: Option<ObjectModel> = None;
    let mut wrench: Option<([f64; 3], [f64; 3], u64)> = None;
    let mut sensor_fault = false;
    let mut owed: Option<(Request<ControllerRequest, ControllerReply>, u64)> = None;
    let mut last_state: Option<(u64, u64, u64)> = None; // (tick, cell ns, mono ns)
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(0)?;
    // A round that comes later than its wait allows means the host did not run this process:
    // the joint states' silence is then judged from the moment it runs again (the drive
    // stalled with it, on a host that stalls them both, gets its full limit to be heard).
    let mut resumed_ns = 0u64;
    // In lockstep the simulator answers each command within microseconds: look for its state
    // before blocking. Never on the realtime clock, where the simulator may share this CPU.
    let mut spin = match args.clock {
        ClockMode::Lockstep => Spin::lockstep(),
        ClockMode::Realtime => Spin::none(),
    };
    let mut round_ended = mono_now_ns();
    while !rt.shutdown_requested() {
        states.wait_spinning(&mut spin, STATE_WAIT)?;
        let woke = mono_now_ns();
        if woke.saturating_sub(round_ended) > STATE_WAIT.as_nanos() as u64 + ROUND_SLACK_NS {
            resumed_ns = woke;
        }
        while let Some(sample) = wrenches.receive()? {
            let w = sample.payload();
            wrench = Some((w.force, w.torque, w.stamp.cell_time_ns));
            sensor_fault = w.sensor_flags & (sensor_flags::FAULT | sensor_flags::SATURATED) != 0;
        }
        let (mut newest, mut missed) = (None, 0u64);
        while let Some(sample) = states.receive()? {
            if newest.is_some() {
                missed += 1;
            }
            newest = Some(*sample.payload());
        }
        let mut report = None;
        if let Some(state) = newest {
            let started = mono_now_ns();
            rt.clock.observe(state.stamp.cell_time_ns);
            let inputs = Inputs {
                cell_time_ns: state.stamp.cell_time_ns,
                q: state.q,
                qd: state.qd,
                braked: state.drive_flags & drive_flags::BRAKED != 0,
                torque_off: state.drive_flags & drive_flags::SAFE_TORQUE_OFF != 0,
                watchdog: state.drive_flags & drive_flags::WATCHDOG_TRIPPED != 0,
                wrench,
                sensor_fault,
            };
            let (command, ended) = exec.tick(&inputs, DT_S);
            publish(
                &mut commands,
                &mut status,
                &command,
                state.tick,
                state.stamp.cell_time_ns,
                started,
            )?;
            report = ended;
            rt.heartbeat.record_tick(mono_now_ns() - started, missed);
            // How late this process took the state up: its own wake-up, on a host that stalls it.
            rt.heartbeat.record_lateness(started.saturating_sub(state.stamp.publish_mono_ns));
            last_state = Some((state.tick, state.stamp.cell_time_ns, mono_now_ns()));
        } else if let Some((tick, cell_ns, mono_ns)) = last_state {
            // No joint state: in realtime that is a fault after 3 ms of silence this process
            // was running to hear.
            let silent = mono_now_ns().saturating_sub(mono_ns);
            let awake_silent = mono_now_ns().saturating_sub(mono_ns.max(resumed_ns));
            if args.clock == ClockMode::Realtime
                && awake_silent > params.stale_ns
                && exec.stopped() == 0
            {
                let now = cell_ns + silent;
                let (command, ended) = exec.joint_state_missing(now);
                tracing::error!(
                    silent_ms = silent as f64 * 1e-6,
                    awake_ms = awake_silent as f64 * 1e-6,
                    "joint state stale: safe stop"
                );
                publish(&mut commands, &mut status, &command, tick + 1, now, mono_now_ns())?;
                report = ended;
            }
        }
        if let Some(report) = report {
            finish(&server, &mut owed, &report)?;
        }
        // Requests first, then the segments: the planner publishes a segment before it replies,
        // so every segment a request taken here names is published already; the segments'
        // thread may still be copying it, and a request for a segment not yet here waits for
        // it (up to SEGMENT_GRACE) before it is refused.
        let mut requests: Vec<(Request<ControllerRequest, ControllerReply>, u64)> =
            std::mem::take(&mut deferred);
        while let Some(request) = server.receive()? {
            requests.push((request, mono_now_ns()));
        }
        loop {
            match segments.try_recv() {
                Ok(received) => {
                    kept.retain(|r| r.header.segment_id != received.header.segment_id);
                    kept.push_back(received);
                    if kept.len() > KEPT_SEGMENTS {
                        kept.pop_front();
                    }
                }
                Err(std::sync::mpsc::TryRecvError::Empty) => break,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    return Err(segments_stopped(segment_thread));
                }
            }
        }
        if let Some(m) = models.latest()? {
            model = Some(m);
        }
        for (request, taken_ns) in requests {
            let asked = *request.payload();
            let unknown = ControllerOp::from_code(asked.op) == Some(ControllerOp::Execute)
                && !kept.iter().any(|r| r.header.segment_id == asked.segment_id);
            if unknown && mono_now_ns().saturating_sub(taken_ns) < SEGMENT_GRACE_NS {
                deferred.push((request, taken_ns));
                continue;
            }
            let mut reply = ControllerReply {
                request_id: asked.request_id,
                segment_id: asked.segment_id,
                ..ControllerReply::default()
            };
            match ControllerOp::from_code(asked.op) {
                Some(ControllerOp::Execute) => {
                    let started = kept
                        .iter()
                        .find(|r| r.header.segment_id == asked.segment_id)
                        .ok_or_else(|| {
                            format!(
                                "segment {} has not been received (have {:?}): ask the planner for it first",
                                asked.segment_id,
                                kept.iter().map(|r| r.header.segment_id).collect::<Vec<_>>()
                            )
                        })
                        .and_then(|r| segment(r, model.as_ref()))
                        .map_err(|message| (ReplyCode::OutOfOrder, message))
                        .and_then(|s| {
                            exec.execute(s).map_err(|e| {
                                let code = match e {
                                    Refused::Busy(_) => ReplyCode::Busy,
                                    Refused::SafeStopped(_) => ReplyCode::OutOfOrder,
                                    Refused::Empty(_) | Refused::NoContact(_) => {
                                        ReplyCode::InvalidRequest
                                    }
                                };
                                (code, e.to_string())
                            })
                        });
                    match started {
                        Ok(()) => {
                            reply.outcome = SegmentOutcome::Accepted.code();
                            reply.status = ReplyStatus::ok();
                            server.reply(&request, reply)?;
                            tracing::info!(segment = asked.segment_id, "segment started");
                            owed = Some((request, asked.segment_id));
                            continue;
                        }
                        Err((code, message)) => {
                            reply.status = ReplyStatus::error(code, &message);
                            reply.safety_flags = exec.stopped();
                        }
                    }
                }
                Some(ControllerOp::Hold) => {
                    if let Some(report) = exec.hold() {
                        finish(&server, &mut owed, &report)?;
                    }
                    reply.status = ReplyStatus::ok();
                }
                Some(ControllerOp::Reset) => {
                    exec.reset();
                    reply.status = ReplyStatus::ok();
                }
                None => {
                    reply.status = ReplyStatus::error(
                        ReplyCode::InvalidRequest,
                        &format!("unknown controller operation code {}", asked.op),
                    );
                }
            }
            if !reply.status.is_ok() {
                tracing::warn!(request = asked.request_id, error = %reply.status.message, "request refused");
            }
            server.reply(&request, reply)?;
        }
        rt.heartbeat.set_state(if exec.stopped() != 0 {
            ServiceState::Degraded
        } else {
            ServiceState::Ready
        });
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        round_ended = mono_now_ns();
    }
    // The thread sees the stop within its 50 ms wait (or its closed channel) and removes its
    // node.
    drop(segments);
    if let Err(error) = segments_result(segment_thread) {
        tracing::warn!(%error, "at shutdown");
    }
    rt.stop();
    Ok(())
}

/// The executor's segment of a received one; approach, sand and retract follow the face's
/// centre from the newest model.
fn segment(received: &Received, model: Option<&ObjectModel>) -> Result<Segment, String> {
    let header = &received.header;
    let kind = match header.kind() {
        Some(SegmentKind::Transition | SegmentKind::Retract) => Kind::Free,
        Some(SegmentKind::Approach) => Kind::Approach,
        Some(SegmentKind::Sand) => Kind::Sand,
        None => {
            return Err(format!(
                "segment {} has an unknown kind {}",
                header.segment_id, header.kind
            ));
        }
    };
    // The face's centre for everything near the belt (the approach, the contact, the retract
    // that leaves it), so the task coordinates do not jump between those segments; the object's
    // origin for transitions.
    let near_belt = header.kind() != Some(SegmentKind::Transition);
    let reference = if !near_belt || header.target_face < 0 {
        Point3::origin()
    } else {
        let face = model
            .and_then(|m| m.faces().iter().find(|f| f.face_id as i32 == header.target_face))
            .ok_or_else(|| {
                format!(
                    "segment {} sands face {}, which the newest model does not have: publish the model first",
                    header.segment_id, header.target_face
                )
            })?;
        Point3::from(face.centroid)
    };
    let contact = (kind == Kind::Sand).then(|| {
        let c = &header.contact;
        ContactSpec {
            force_n: c.force_n,
            duration_s: c.duration_s,
            feed: c.feed[..(c.feed_count as usize).min(c.feed.len())]
                .iter()
                .map(|p| (p.t_s, p.feed_m))
                .collect(),
        }
    });
    Ok(Segment {
        id: header.segment_id,
        kind,
        reference,
        waypoints: received.waypoints.clone(),
        contact,
    })
}

fn publish(
    commands: &mut sandcell_ipc::port::Sender<JointCommand>,
    status: &mut sandcell_ipc::port::Sender<ControllerStatus>,
    command: &Command,
    tick: u64,
    cell_time_ns: u64,
    started_mono_ns: u64,
) -> anyhow::Result<()> {
    let mut wire = match command.torque {
        Some(tau) => {
            JointCommand { tick, tau, mode: CommandMode::Torque.code(), ..Default::default() }
        }
        None => JointCommand { tick, mode: CommandMode::Brake.code(), ..Default::default() },
    };
    wire.stamp.cell_time_ns = cell_time_ns;
    commands.send(wire)?;
    let clean = |v: f64| if v.is_finite() { v } else { 0.0 };
    let phase = match command.phase {
        Phase::Hold => ControlPhase::Hold,
        Phase::FreeMotion => ControlPhase::FreeMotion,
        Phase::Contact => ControlPhase::Contact,
        Phase::SafeStop => ControlPhase::SafeStop,
    };
    let mut record = ControllerStatus {
        tick,
        segment_id: command.segment,
        z_q: command.z_q.map(clean),
        u: command.torque.unwrap_or_default().map(clean),
        contact_force_n: clean(command.force_n),
        force_setpoint_n: clean(command.force_setpoint_n),
        task_position_m: clean(command.task_m),
        task_setpoint_m: clean(command.task_setpoint_m),
        compute_ns: mono_now_ns().saturating_sub(started_mono_ns),
        phase: phase.code(),
        safety_flags: command.flags,
        ..ControllerStatus::default()
    };
    record.stamp.cell_time_ns = cell_time_ns;
    status.send(record)?;
    Ok(())
}

/// Sends the final reply owed for the segment that ended.
fn finish(
    server: &sandcell_ipc::port::Server<ControllerRequest, ControllerReply>,
    owed: &mut Option<(Request<ControllerRequest, ControllerReply>, u64)>,
    report: &Report,
) -> anyhow::Result<()> {
    let Some((request, segment_id)) = owed.take() else { return Ok(()) };
    let (outcome, flags, status) = match report.ending {
        Ending::Completed => (SegmentOutcome::Completed, 0, ReplyStatus::ok()),
        Ending::Held => (SegmentOutcome::Held, 0, ReplyStatus::ok()),
        Ending::SafeStopped(flags) => (
            SegmentOutcome::SafeStopped,
            flags,
            ReplyStatus::error(ReplyCode::Failed, &format!("safe stop (flags {flags:#x})")),
        ),
        Ending::NoContact => (
            SegmentOutcome::Completed,
            0,
            ReplyStatus::error(
                ReplyCode::Failed,
                "no contact: the approach went past the planned contact pose without touching the belt",
            ),
        ),
    };
    tracing::info!(segment = segment_id, ?outcome, "segment ended");
    server.reply(
        &request,
        ControllerReply {
            request_id: request.payload().request_id,
            segment_id,
            contact_force_mean_n: report.force_mean_n,
            contact_force_std_n: report.force_std_n,
            force_rms_error_n: report.force_rms_error_n,
            duration_s: report.duration_s,
            outcome: outcome.code(),
            safety_flags: flags,
            status,
        },
    )?;
    Ok(())
}
