//! `sandcell service ethercat`: the robot's servo drives over EtherCAT. It serves exactly the
//! robot services the simulator serves (`robot/joint_state` out, `robot/joint_command` in,
//! `robot/command`: brake and release), so nothing else in the cell changes, and reports its
//! bus and drives on `robot/status` and in its heartbeat.
//!
//! One process-data exchange per joint command: in realtime at the configured cycle (1 kHz),
//! the newest command taken before each exchange; in lockstep (the simulator's emulated
//! drives) each exchange's state is published and the command answering it awaited before the
//! next, and the state's cell time is the drives' reference clock, which the simulator runs on
//! cell time.

use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    DeviceOp, DeviceReply, DeviceRequest, DriveStatus, JointCommand, JointState, MessageText,
    ReplyCode, ReplyStatus, ServiceState,
};
use sandcell_ipc::port::{Receiver, Request, Sender, Server};
use sandcell_ipc::runtime::{
    ClockMode, CommandGate, RealtimeConfig, Runtime, RuntimeOptions, Ticker, mono_now_ns,
};
use sandcell_ipc::services::{JOINT_COMMAND, JOINT_STATE, ROBOT_COMMAND, ROBOT_STATUS};

use super::bus::{Bus, Exchanged};
use super::config::EthercatConfig;
use super::cycle::Cycle;

/// Arguments of `sandcell service ethercat`.
#[derive(Debug, Args, Clone)]
pub struct EthercatArgs {
    /// The driver's configuration file (defaults for every key not given).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The network interface of the segment (overrides the config's `interface`).
    #[arg(long)]
    pub interface: Option<String>,
    /// The clock: `realtime` (the drives' cycle on wall time) or `lockstep` (every exchange
    /// waits for the command answering the one before: emulated drives only).
    #[arg(long, default_value = "realtime")]
    pub clock: ClockMode,
    /// Run under normal scheduling (by default the realtime clock asks for SCHED_FIFO and
    /// locked memory, and falls back with a warning when the system refuses).
    #[arg(long)]
    pub no_realtime: bool,
}

impl EthercatArgs {
    /// The configuration these arguments give.
    pub fn config(&self) -> anyhow::Result<EthercatConfig> {
        let mut config = match &self.config {
            Some(path) => EthercatConfig::load(path)?,
            None => EthercatConfig::default(),
        };
        if let Some(interface) = &self.interface {
            config.interface = interface.clone();
        }
        config.validate().map_err(|message| anyhow::anyhow!("ethercat config: {message}"))?;
        if self.clock == ClockMode::Lockstep {
            if !config.distributed_clocks {
                anyhow::bail!(
                    "ethercat config: lockstep needs distributed-clocks = true (the state's cell \
                     time is the drives' reference clock)"
                );
            }
            config.frame_timeout_ms = config.frame_timeout_ms.max(LOCKSTEP_FRAME_TIMEOUT_MS);
        }
        Ok(config)
    }
}

/// The shortest frame timeout in lockstep, ms: a frame there waits on the simulator, whose
/// host may stall it; only one that stays away this long is lost (well within the
/// supervisor's heartbeat deadline, 1 s: the loop beats between exchanges).
const LOCKSTEP_FRAME_TIMEOUT_MS: u64 = 500;
/// How often `robot/status` is published while nothing changes, ns.
const STATUS_PERIOD_NS: u64 = 100_000_000;
/// Exchanges that hold the drives on their brakes on the way out.
const EXIT_CYCLES: usize = 5;
/// While a release waits, how often a SubDevice out of OP is asked back, in exchanges (five
/// times within the release's 500).
const REASK_OP_CYCLES: u64 = 100;

/// Runs the driver until SIGTERM/SIGINT; the drives hold on their brakes on the way out.
pub fn run(args: EthercatArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let options = RuntimeOptions {
        clock: args.clock,
        realtime: (args.clock == ClockMode::Realtime && !args.no_realtime)
            .then(RealtimeConfig::default),
        ..RuntimeOptions::new("ethercat", domain)
    };
    // The runtime first: the bus's own thread then inherits its real-time scheduling.
    let mut rt = Runtime::start(options)?;
    rt.heartbeat.set_state(ServiceState::Starting);
    rt.heartbeat.beat(0)?;
    tracing::info!(interface = %config.interface, clock = args.clock.name(), "starting the EtherCAT segment");
    // The ports before the bus: from OP on the drives' watchdog counts, and the first
    // exchange must follow within it.
    let mut driver = Driver::open(&rt, &config, args.clock)?;
    let mut bus = Bus::start(&config)?;
    tracing::info!(axes = config.axes.len(), "the segment is in OP");
    let result = driver.run(&mut rt, &mut bus);
    driver.hold(&mut bus);
    driver.gate.log_counts();
    rt.stop();
    result
}

/// The driver's ports and state.
struct Driver {
    joint_state: Sender<JointState>,
    commands: Receiver<JointCommand>,
    robot: Server<DeviceRequest, DeviceReply>,
    status: Sender<DriveStatus>,
    gate: CommandGate,
    cycle: Cycle,
    clock: ClockMode,
    cycle_ns: u64,
    /// Releases waiting for the drives.
    releasing: Vec<Request<DeviceRequest, DeviceReply>>,
    /// The exchange number: the joint state's tick.
    tick: u64,
    cell_ns: u64,
    late_cycles: u64,
    max_round_trip_ns: u64,
    last_status_ns: Option<u64>,
    reported: Option<String>,
}

impl Driver {
    fn open(rt: &Runtime, config: &EthercatConfig, clock: ClockMode) -> anyhow::Result<Self> {
        Ok(Self {
            joint_state: JOINT_STATE.sender(&rt.node)?,
            commands: JOINT_COMMAND.receiver(&rt.node, 16)?,
            robot: ROBOT_COMMAND.server(&rt.node)?,
            status: ROBOT_STATUS.sender(&rt.node)?,
            gate: CommandGate::new("joint commands"),
            cycle: Cycle::new(config),
            clock,
            cycle_ns: config.cycle_us * 1000,
            releasing: Vec::new(),
            tick: 0,
            cell_ns: 0,
            late_cycles: 0,
            max_round_trip_ns: 0,
            last_status_ns: None,
            reported: None,
        })
    }

    fn run(&mut self, rt: &mut Runtime, bus: &mut Bus) -> anyhow::Result<()> {
        let mut ticker = Ticker::new(self.cycle_ns);
        let mut ready = false;
        // Realtime: the cycle's deadline, its state's cell time (as the simulator stamps its
        // ticks).
        let mut deadline_ns = 0;
        while !rt.shutdown_requested() {
            let mut missed = 0;
            if self.clock == ClockMode::Realtime {
                let tick = ticker.wait();
                missed = tick.missed;
                rt.heartbeat.record_lateness(tick.late_ns);
                self.late_cycles += tick.missed;
                deadline_ns = tick.deadline_ns + tick.missed * self.cycle_ns;
                self.take_newest_command()?;
            }
            let started = mono_now_ns();
            let (exchanged, observed) = self.exchange(bus)?;
            self.cell_ns = match (self.clock, exchanged.as_ref().ok()) {
                // To the cycle: cell time is whole ticks, and the drives' clock may have been
                // slewed by a few ns since the simulator started it.
                (ClockMode::Lockstep, Some(Exchanged { reference_time_ns: Some(ns), .. })) => {
                    (ns + self.cycle_ns / 2) / self.cycle_ns * self.cycle_ns
                }
                (ClockMode::Lockstep, _) => self.cell_ns + self.cycle_ns,
                (ClockMode::Realtime, _) => deadline_ns,
            };
            let state = JointState {
                tick: self.tick,
                q: observed.q,
                qd: observed.qd,
                tau: observed.tau,
                drive_flags: observed.flags,
                ..JointState::default()
            };
            self.send_state(state)?;
            rt.clock.observe(self.cell_ns);
            if !ready && exchanged.is_ok() {
                rt.heartbeat.set_state(ServiceState::Ready);
                ready = true;
            }
            self.serve(bus)?;
            self.report(rt)?;
            rt.heartbeat.record_tick(mono_now_ns().saturating_sub(started), missed);
            rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
            if self.clock == ClockMode::Lockstep {
                self.wait_for_command(rt, bus)?;
            }
            self.tick += 1;
        }
        Ok(())
    }

    /// One exchange of the cycle's outputs; the cycle takes its result, a SubDevice a release
    /// waits for is asked back to OP, and a release the cycle ends is answered.
    fn exchange(
        &mut self,
        bus: &mut Bus,
    ) -> anyhow::Result<(Result<Exchanged, String>, super::cycle::Observed)> {
        let outputs = self.cycle.outputs();
        let started = mono_now_ns();
        let exchanged = bus.exchange(&outputs);
        let round_trip = mono_now_ns().saturating_sub(started);
        self.max_round_trip_ns = self.max_round_trip_ns.max(round_trip);
        let (observed, outcome) =
            self.cycle.observe(exchanged.as_ref().map_err(String::as_str), bus.expected_wkc);
        // A SubDevice still out of OP while a release waits is asked back again every
        // REASK_OP_CYCLES: the release may have come while the cable was out (its request
        // lost, or no SubDevice yet seen out of OP), and the drives' watchdog dropped them to
        // SAFE-OP meanwhile.
        if exchanged.is_ok()
            && self.cycle.release_cycles().is_some_and(|c| c % REASK_OP_CYCLES == 1)
        {
            for axis in self.cycle.not_in_op() {
                if let Err(error) = bus.request_op(axis) {
                    tracing::warn!(axis, %error, "could not ask the SubDevice back to OP");
                }
            }
        }
        if let Some(outcome) = outcome {
            let status = match &outcome {
                Ok(()) => {
                    tracing::info!("the drives are released");
                    ReplyStatus::ok()
                }
                Err(why) => {
                    tracing::warn!(%why, "the drives could not be released");
                    ReplyStatus::error(ReplyCode::Failed, &format!("not released: {why}"))
                }
            };
            self.answer_releases(status)?;
        }
        Ok((exchanged, observed))
    }

    fn send_state(&mut self, mut state: JointState) -> anyhow::Result<()> {
        state.stamp.cell_time_ns = self.cell_ns;
        self.joint_state.send(state)?;
        Ok(())
    }

    fn answer_releases(&mut self, status: ReplyStatus) -> anyhow::Result<()> {
        for request in self.releasing.drain(..) {
            let request_id = request.payload().request_id;
            self.robot.reply(&request, DeviceReply { request_id, status })?;
        }
        Ok(())
    }

    /// Realtime: the newest joint command of a process of the cell, for the next exchange.
    fn take_newest_command(&mut self) -> anyhow::Result<()> {
        let mut newest = None;
        while let Some(sample) = self.commands.receive()? {
            if self.gate.admit(&self.commands, &sample, mono_now_ns()) {
                newest = Some(*sample.payload());
            }
        }
        if let Some(command) = newest {
            self.cycle.command(&command);
        }
        Ok(())
    }

    /// Lockstep: waits for the command answering this exchange's state, serving the robot's
    /// requests and sending heartbeats meanwhile.
    fn wait_for_command(&mut self, rt: &mut Runtime, bus: &mut Bus) -> anyhow::Result<()> {
        loop {
            while let Some(sample) = self.commands.receive()? {
                let command = *sample.payload();
                if self.gate.admit(&self.commands, &sample, mono_now_ns())
                    && command.tick == self.tick
                {
                    self.cycle.command(&command);
                    return Ok(());
                }
            }
            self.serve(bus)?;
            // A controller that starts after this state was published gets it now.
            self.joint_state.connect_new_receivers()?;
            rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
            if rt.shutdown_requested() {
                return Ok(());
            }
            self.commands.wait(Duration::from_millis(5))?;
        }
    }

    /// Answers the robot's requests: brake at once, release once the drives are back.
    fn serve(&mut self, bus: &mut Bus) -> anyhow::Result<()> {
        while let Some(request) = self.robot.receive()? {
            let asked = *request.payload();
            let status = match DeviceOp::from_code(asked.op) {
                Some(DeviceOp::Brake) => {
                    self.cycle.brake();
                    // A release under way is overtaken.
                    let overtaken = ReplyStatus::error(
                        ReplyCode::Failed,
                        "not released: a brake request came before the drives were back",
                    );
                    self.answer_releases(overtaken)?;
                    tracing::info!("the drives hold on their brakes (requested)");
                    ReplyStatus::ok()
                }
                Some(DeviceOp::Release) => {
                    if !self.cycle.releasing() {
                        // A SubDevice out of OP (its watchdog ran out) is asked back first.
                        for axis in self.cycle.not_in_op() {
                            if let Err(error) = bus.request_op(axis) {
                                tracing::warn!(axis, %error, "could not ask the SubDevice back to OP");
                            }
                        }
                        self.cycle.release();
                    }
                    // One release waits at a time: an earlier one (its caller gave up waiting
                    // and asked again) is answered now, so that requests are not held on to.
                    let superseded = ReplyStatus::error(
                        ReplyCode::Failed,
                        "not released yet: a newer release request takes its place",
                    );
                    self.answer_releases(superseded)?;
                    self.releasing.push(request);
                    continue;
                }
                Some(op) => ReplyStatus::error(
                    ReplyCode::InvalidRequest,
                    &format!("the EtherCAT robot does not support {op}"),
                ),
                None => ReplyStatus::error(
                    ReplyCode::InvalidRequest,
                    &format!("unknown robot operation code {}", asked.op),
                ),
            };
            self.robot.reply(&request, DeviceReply { request_id: asked.request_id, status })?;
        }
        Ok(())
    }

    /// The heartbeat's fault and `robot/status`: at once when a stop begins or ends, else
    /// every 100 ms.
    fn report(&mut self, rt: &mut Runtime) -> anyhow::Result<()> {
        let now = self.cell_ns;
        let fault = self.cycle.fault().or_else(|| self.gate.fault(mono_now_ns()));
        let changed = fault != self.reported;
        if changed {
            rt.heartbeat.set_fault(fault.as_deref());
            rt.heartbeat.beat(now)?;
            self.reported = fault.clone();
        }
        let due =
            self.last_status_ns.is_none_or(|last| now.saturating_sub(last) >= STATUS_PERIOD_NS);
        if !(changed || due) {
            return Ok(());
        }
        let mut status = DriveStatus {
            cycles: self.cycle.counts.cycles,
            late_cycles: self.late_cycles,
            lost_frames: self.cycle.counts.lost_frames,
            wkc_errors: self.cycle.counts.wkc_errors,
            quick_stops: self.cycle.counts.quick_stops,
            max_round_trip_ns: std::mem::take(&mut self.max_round_trip_ns),
            stopped: u32::from(self.cycle.stop().is_some()),
            fault: MessageText::new(fault.as_deref().unwrap_or("")),
            ..DriveStatus::default()
        };
        for (axis, inputs) in self.cycle.inputs().iter().enumerate().take(status.statusword.len()) {
            status.statusword[axis] = inputs.statusword;
            status.error_code[axis] = inputs.error_code;
        }
        for axis in 0..self.cycle.inputs().len().min(32) {
            if !self.cycle.not_in_op().contains(&axis) {
                status.in_op |= 1 << axis;
            }
        }
        status.stamp.cell_time_ns = now;
        self.status.send(status)?;
        self.last_status_ns = Some(now);
        Ok(())
    }

    /// On the way out: a few exchanges that hold the drives on their brakes.
    fn hold(&mut self, bus: &mut Bus) {
        self.cycle.brake();
        for _ in 0..EXIT_CYCLES {
            let outputs = self.cycle.outputs();
            if let Err(error) = bus.exchange(&outputs) {
                tracing::info!(%error, "the segment did not answer on the way out (stopped already?)");
                break;
            }
            std::thread::sleep(Duration::from_nanos(self.cycle_ns));
        }
    }
}
