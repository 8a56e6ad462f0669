//! The simulator process: the world behind the services of a real drive, force sensor,
//! scanner, I/O module and belt converter, in realtime or lockstep mode; and the drills of its
//! surroundings (`sim/command`).

use core::time::Duration;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use clap::Args;
use crossbeam_channel::{Receiver, Sender};
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    BeltRequest, BeltState, CloudFrame, CloudHeader, DeviceOp, DeviceReply, DeviceRequest,
    IoRequest, IoState, JointCommand, ReplyCode, ReplyStatus, ScannerReply, ServiceState, SimLink,
    SimOp, SimRequest, Stamped, Wire, served_devices,
};
use sandcell_ipc::port::{Sender as Publisher, Server, SliceSender, Spin};
use sandcell_ipc::runtime::{
    ClockMode, CommandGate, Runtime, RuntimeOptions, Ticker, create_node, mono_now_ns,
};
use sandcell_ipc::services::{
    BELT_COMMAND, BELT_STATE, IO_COMMAND, IO_STATE, JOINT_COMMAND, JOINT_STATE, ROBOT_COMMAND,
    SCANNER_CLOUD, SCANNER_COMMAND, SENSOR_COMMAND, SIM_COMMAND, WRENCH,
};

use sandcell_ethercat::emulator::Segment;
use sandcell_ethercat::link::RawLink;

use crate::config::SimConfig;
use crate::drives::DriveCoupling;
use crate::object::Object;
use crate::scanner::{Profile, Scanner};
use crate::world::{BrakeCause, Snapshot, TICK_NS, World};

/// Arguments of `sandcell service sim`.
#[derive(Debug, Args, Clone)]
pub struct SimArgs {
    /// The simulator's configuration file (defaults for every key not given).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The object file (overrides the config's `object`).
    #[arg(long)]
    pub object: Option<PathBuf>,
    /// Mount this object file instead of `--object` or the config's: another part put in the
    /// gripper (commissioning; tests of a batch resumed on the wrong part). Also given by
    /// `$SANDCELL_SIM_PART`, which a supervisor hands on to the simulator it starts.
    #[arg(long)]
    pub part: Option<PathBuf>,
    /// The clock mode (overrides the config's `clock`).
    #[arg(long)]
    pub clock: Option<ClockMode>,
    /// The seed (overrides the config's `seed`).
    #[arg(long)]
    pub seed: Option<u64>,
    /// The scanner's resolution profile (overrides the config's).
    #[arg(long, value_parser = parse_profile)]
    pub profile: Option<Profile>,
    /// Stop after this many ticks (benchmarks, tests).
    #[arg(long)]
    pub max_ticks: Option<u64>,
    /// Start with a part held in the closed gripper, the back plate extended and the belt at
    /// its rated speed, as the job leaves the machine before a contact (driving the robot
    /// without the supervisor: controller tests, commissioning). Without it the machine starts
    /// as at power-on: the gripper open at the dock, the plate retracted, the belt stopped.
    #[arg(long)]
    pub machine_ready: bool,
    /// Serve the robot as EtherCAT drives on this network interface (overrides the config's
    /// `ethercat.interface`) instead of over iceoryx2: the cell's EtherCAT driver, or any
    /// EtherCAT MainDevice, drives it there.
    #[arg(long, value_name = "INTERFACE")]
    pub ethercat: Option<String>,
    /// Serve the force sensor also as a Net F/T box: RDT on this UDP address, its
    /// configuration page on `netft.http-port` (overrides the config's `netft.bind`).
    #[arg(long, value_name = "ADDR")]
    pub netft: Option<std::net::SocketAddr>,
    /// Serve the I/O module and the belt's converter also as Modbus TCP servers, laid out by
    /// this cell config's `[devices.io.modbus]` and `[devices.belt.modbus]` maps, each at its
    /// address (overrides the config's `modbus.cell`).
    #[arg(long, value_name = "CELL.toml")]
    pub modbus: Option<PathBuf>,
    /// The devices to serve, comma-separated: robot (always), sensor, scanner, io, belt. A
    /// device left out is served by its hardware driver (the Net F/T driver, the scanner from
    /// files, …).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "robot,sensor,scanner,io,belt",
        value_parser = parse_device
    )]
    pub serve: Vec<SimDevice>,
    /// In realtime, step the ticks this process missed over a stall of its own (the robot
    /// holding the previous command, the watchdog running) instead of slipping cell time by
    /// the stall. Without it the simulator slips whenever it serves the robot, the sensor, the
    /// I/O module and the belt itself (with a hardware device in the cell, real time goes on
    /// and nothing slips).
    #[arg(long)]
    pub no_slip: bool,
}

/// The environment variable that names another part for the simulator to mount (`--part`).
pub const PART_ENV: &str = "SANDCELL_SIM_PART";

/// A device the simulator can serve.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimDevice {
    /// The drives and the fixture.
    Robot,
    /// The force/torque sensor (`sensor/wrench`, `sensor/command`).
    Sensor,
    /// The scanner (`scanner/command`, `scanner/cloud`).
    Scanner,
    /// The I/O module (`io/state`, `io/command`).
    Io,
    /// The belt's converter (`belt/state`, `belt/command`).
    Belt,
}

impl SimDevice {
    /// The [`served_devices`] bit of a device besides the robot.
    fn served_bit(self) -> u32 {
        match self {
            Self::Robot => 0,
            Self::Sensor => served_devices::SENSOR,
            Self::Scanner => served_devices::SCANNER,
            Self::Io => served_devices::IO,
            Self::Belt => served_devices::BELT,
        }
    }
}

fn parse_device(text: &str) -> Result<SimDevice, String> {
    match text {
        "robot" => Ok(SimDevice::Robot),
        "sensor" => Ok(SimDevice::Sensor),
        "scanner" => Ok(SimDevice::Scanner),
        "io" => Ok(SimDevice::Io),
        "belt" => Ok(SimDevice::Belt),
        _ => Err(format!("unknown device {text:?}: use robot, sensor, scanner, io, belt")),
    }
}

fn parse_profile(text: &str) -> Result<Profile, String> {
    match text {
        "standard" => Ok(Profile::Standard),
        "fine" => Ok(Profile::Fine),
        _ => Err(format!(
            "unknown scanner profile {text:?}: use standard (640×480) or fine (1920×1200)"
        )),
    }
}

impl SimArgs {
    /// The configuration these arguments give.
    pub fn config(&self) -> anyhow::Result<SimConfig> {
        let mut config = match &self.config {
            Some(path) => SimConfig::load(path)?,
            None => SimConfig::default(),
        };
        if let Some(object) = &self.object {
            config.object = object.clone();
        }
        let part = std::env::var_os(PART_ENV).filter(|p| !p.is_empty()).map(PathBuf::from);
        if let Some(part) = self.part.clone().or(part) {
            config.object = part;
        }
        if let Some(clock) = self.clock {
            config.clock = clock;
        }
        if let Some(seed) = self.seed {
            config.seed = seed;
        }
        if let Some(profile) = self.profile {
            config.scanner.profile = profile;
        }
        if let Some(interface) = &self.ethercat {
            config.ethercat.interface = interface.clone();
        }
        if let Some(bind) = self.netft {
            config.netft.bind = bind.to_string();
        }
        if let Some(cell) = &self.modbus {
            config.modbus.cell = cell.clone();
        }
        config.validate().map_err(|message| anyhow::anyhow!("sim config: {message}"))?;
        Ok(config)
    }
}

/// A scan's request for the world's state at this instant, answered by the tick loop.
type SnapshotRequest = Sender<Snapshot>;

/// Runs the simulator until SIGTERM/SIGINT (or `--max-ticks`).
pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    let object = Object::load(&config.object)?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut options = RuntimeOptions::new("sim", domain.clone());
    options.clock = config.clock;
    if config.clock == ClockMode::Realtime {
        options.realtime = Some(config.realtime);
    }
    let mut rt = Runtime::start(options)?;
    tracing::info!(
        object = %object.name,
        faces = object.faces.len(),
        sandable = object.sandable_faces().count(),
        clock = config.clock.name(),
        seed = config.seed,
        "simulating"
    );

    let (snapshot_tx, snapshot_rx) = crossbeam_channel::bounded::<SnapshotRequest>(4);
    let start_scanner: ScannerFactory = {
        let shutdown = rt.shutdown_flag();
        let scanner = Scanner::new(
            config.geometry.scanner.clone(),
            config.geometry.bodies.floor_plate.clone(),
            config.scanner.clone(),
        );
        let (object, seed) = (object.clone(), config.seed);
        Box::new(move || {
            let stop = Arc::new(AtomicBool::new(false));
            let (domain, object, scanner, snapshots) =
                (domain.clone(), object.clone(), scanner.clone(), snapshot_tx.clone());
            let (thread_stop, shutdown) = (stop.clone(), shutdown.clone());
            let handle = std::thread::Builder::new()
                .name("scanner".into())
                .spawn(move || {
                    // Captures ray-cast on every core for up to a second: at the tick loop's
                    // SCHED_FIFO they would hold it off the CPU for as long.
                    if let Err(error) = sandcell_ipc::runtime::normal_scheduling() {
                        tracing::warn!(%error, "the scanner thread keeps real-time scheduling");
                    }
                    let stopped =
                        || thread_stop.load(Ordering::Relaxed) || shutdown.load(Ordering::Relaxed);
                    scanner_loop(&domain, &object, &scanner, seed, &snapshots, &stopped)
                })
                .context("starting the scanner thread")?;
            Ok(ScannerThread { stop, handle })
        })
    };
    let mask = args.serve.iter().fold(0, |mask, device| mask | device.served_bit());
    let netft = match config.netft.address().map_err(|m| anyhow::anyhow!("sim config: {m}"))? {
        Some(bind) => {
            let http = std::net::SocketAddr::new(bind.ip(), config.netft.http_port);
            let calibration = sandcell_netft::calibration::Calibration {
                serial: "SIM-0001".into(),
                name: "sandcell simulator".into(),
                rdt_rate_hz: Some(1000),
                ..sandcell_netft::calibration::Calibration::default()
            };
            let server = sandcell_netft::server::RdtServer::bind(bind, http, calibration)
                .with_context(|| {
                    format!("serving the sensor as a Net F/T on {bind} (netft.bind, --netft)")
                })?;
            tracing::info!(rdt = %bind, http = %server.http_addr(), "the sensor as a Net F/T");
            Some(server)
        }
        None => None,
    };
    let modbus = match &config.modbus.cell {
        cell if cell.as_os_str().is_empty() => None,
        cell => Some(crate::modbus::ModbusDevices::serve(cell)?),
    };
    let mut served = Served {
        wrench: None,
        netft,
        modbus,
        sensor: None,
        scanner: None,
        io: None,
        belt: None,
        follow_io: None,
        follow_belt: None,
        start_scanner,
    };
    served.set(&rt.node, mask)?;

    let mut world = if args.machine_ready {
        World::new(config.clone(), object)
    } else {
        World::at_power_on(config.clone(), object)
    };
    let result = if config.ethercat.interface.is_empty() {
        tick_loop(&mut rt, &mut world, &mut served, &snapshot_rx, args.max_ticks, !args.no_slip)
    } else {
        ethercat_loop(&mut rt, &mut world, &mut served, &snapshot_rx, args.max_ticks)
    };
    rt.shutdown_flag().store(true, Ordering::Relaxed);
    drop(snapshot_rx);
    served.set(&rt.node, 0)?;
    rt.stop();
    result
}

/// Starts the scanner's thread.
type ScannerFactory = Box<dyn Fn() -> anyhow::Result<ScannerThread>>;

/// The scanner's thread and its stop flag.
struct ScannerThread {
    stop: Arc<AtomicBool>,
    handle: std::thread::JoinHandle<anyhow::Result<()>>,
}

/// A state the simulator publishes every 10 ms of cell time and at once when it changes.
struct StatePort<T: Wire + Stamped + core::fmt::Debug> {
    sender: Publisher<T>,
    last: Option<T>,
    last_ns: u64,
}

/// Every 10 ms of cell time at least.
const STATE_PERIOD_NS: u64 = 10_000_000;

impl<T: Wire + Stamped + core::fmt::Debug> StatePort<T> {
    fn new(sender: Publisher<T>) -> Self {
        Self { sender, last: None, last_ns: 0 }
    }

    /// Publishes `state` (stamped at `cell_time_ns`) when `changed(last, state)` or the period
    /// is up.
    fn offer(
        &mut self,
        mut state: T,
        cell_time_ns: u64,
        changed: impl Fn(&T, &T) -> bool,
    ) -> anyhow::Result<()> {
        let due = self.last.is_none_or(|last| changed(&last, &state))
            || cell_time_ns.saturating_sub(self.last_ns) >= STATE_PERIOD_NS;
        if due {
            state.stamp_mut().cell_time_ns = cell_time_ns;
            self.sender.send(state)?;
            self.last = Some(state);
            self.last_ns = cell_time_ns;
        }
        Ok(())
    }
}

/// The devices the simulator serves besides the robot, changed at run time by the
/// supervisor's device swap ([`DeviceOp::Serve`]).
struct Served {
    wrench: Option<Publisher<sandcell_ipc::msg::WrenchSample>>,
    /// The sensor as a Net F/T box on UDP (`[netft] bind`), for the cell's Net F/T driver.
    netft: Option<sandcell_netft::server::RdtServer>,
    /// The I/O module and the converter as Modbus TCP servers (`[modbus] cell`), for the
    /// cell's Modbus driver.
    modbus: Option<crate::modbus::ModbusDevices>,
    sensor: Option<Server<DeviceRequest, DeviceReply>>,
    scanner: Option<ScannerThread>,
    io: Option<(StatePort<IoState>, Server<IoRequest, DeviceReply>)>,
    belt: Option<(StatePort<BeltState>, Server<BeltRequest, DeviceReply>)>,
    /// The states of the I/O module and the converter another driver serves from real
    /// devices: the simulated machine follows them (the valves drive its cylinders, the belt
    /// runs at the converter's frequency). Not for a device the simulator serves on Modbus
    /// itself: there its own server is the device.
    follow_io: Option<sandcell_ipc::port::Receiver<IoState>>,
    follow_belt: Option<sandcell_ipc::port::Receiver<BeltState>>,
    start_scanner: ScannerFactory,
}

impl Served {
    /// True when the simulator serves every device with a clock of its own (the robot, the
    /// sensor, the I/O module and the belt): no hardware in the cell runs on while it stalls.
    fn is_everything(&self) -> bool {
        self.sensor.is_some() && self.io.is_some() && self.belt.is_some()
    }

    /// Serves exactly the devices of `mask`: opens the ports of a device taken on, closes
    /// those of a device given up (its driver takes them over).
    fn set(&mut self, node: &sandcell_ipc::port::CellNode, mask: u32) -> anyhow::Result<()> {
        let sensor = mask & served_devices::SENSOR != 0;
        if sensor && self.sensor.is_none() {
            self.wrench = Some(WRENCH.sender(node)?);
            self.sensor = Some(SENSOR_COMMAND.server(node)?);
        } else if !sensor {
            self.wrench = None;
            self.sensor = None;
        }
        let io = mask & served_devices::IO != 0;
        let (modbus_io, modbus_belt) =
            self.modbus.as_ref().map_or((false, false), |m| (m.serves_io(), m.serves_belt()));
        for (device, over_iceoryx2, on_modbus) in
            [("io", io, modbus_io), ("belt", mask & served_devices::BELT != 0, modbus_belt)]
        {
            if over_iceoryx2 && on_modbus {
                anyhow::bail!(
                    "the {device} device is served as a Modbus server (modbus.cell, --modbus): \
                     its driver is the cell's Modbus driver, not the simulator (take {device} out \
                     of --serve)"
                );
            }
        }
        if io && self.io.is_none() {
            self.follow_io = None;
            self.io = Some((StatePort::new(IO_STATE.sender(node)?), IO_COMMAND.server(node)?));
        } else if !io {
            self.io = None;
            if self.follow_io.is_none() && !modbus_io {
                self.follow_io = Some(IO_STATE.receiver(node, 4)?);
            }
        }
        let belt = mask & served_devices::BELT != 0;
        if belt && self.belt.is_none() {
            self.follow_belt = None;
            let port = StatePort::new(BELT_STATE.sender(node)?);
            self.belt = Some((port, BELT_COMMAND.server(node)?));
        } else if !belt {
            self.belt = None;
            if self.follow_belt.is_none() && !modbus_belt {
                self.follow_belt = Some(BELT_STATE.receiver(node, 4)?);
            }
        }
        let scanner = mask & served_devices::SCANNER != 0;
        if scanner && self.scanner.is_none() {
            self.scanner = Some((self.start_scanner)()?);
        } else if !scanner && let Some(thread) = self.scanner.take() {
            thread.stop.store(true, Ordering::Relaxed);
            match thread.handle.join() {
                Ok(Ok(())) => {}
                Ok(Err(error)) => tracing::error!(%error, "scanner stopped with an error"),
                Err(_) => tracing::error!("scanner thread panicked"),
            }
        }
        tracing::info!(sensor, scanner, io, belt, "serving the robot");
        Ok(())
    }
}

fn tick_loop(
    rt: &mut Runtime,
    world: &mut World,
    served: &mut Served,
    snapshots: &Receiver<SnapshotRequest>,
    max_ticks: Option<u64>,
    may_slip: bool,
) -> anyhow::Result<()> {
    let mut joint_state = JOINT_STATE.sender(&rt.node)?;
    let commands = JOINT_COMMAND.receiver(&rt.node, 16)?;
    let robot = ROBOT_COMMAND.server(&rt.node)?;
    let drills = SIM_COMMAND.server(&rt.node)?;
    let mode = world.config().clock;
    let lockstep_wait = match world.config().lockstep_wait_ms {
        0 => None,
        ms => Some(Duration::from_millis(ms)),
    };
    let mut ticker = Ticker::new(1_000_000);
    // The controller answers a state within microseconds: look for its command before
    // blocking (lockstep only; `wait_for_command` is lockstep's).
    let mut spin = Spin::lockstep();
    let mut gate = CommandGate::new("joint commands");
    let mut reported: Option<String> = None;
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(0)?;

    // Realtime: cell time is CLOCK_MONOTONIC less the time slipped over this process's own
    // stalls.
    let mut slipped_ns = 0u64;
    let mut previous_body_ns = 0u64;
    while !rt.shutdown_requested() && max_ticks.is_none_or(|max| world.tick() < max) {
        let mut started = mono_now_ns();
        let mut missed = 0;
        let cell_time = |world: &World, slipped_ns: u64| match mode {
            ClockMode::Lockstep => world.cell_time_ns(),
            ClockMode::Realtime => mono_now_ns() - slipped_ns,
        };
        match mode {
            ClockMode::Lockstep => {
                publish(world, &mut joint_state, served, cell_time(world, 0))?;
                let answer = wait_for_command(
                    rt,
                    world,
                    Streams {
                        joint_state: &joint_state,
                        commands: &commands,
                        robot: &robot,
                        drills: &drills,
                    },
                    &mut gate,
                    served,
                    snapshots,
                    lockstep_wait,
                    &mut spin,
                )?;
                if let Some(command) = answer {
                    world.apply_command(&command);
                }
                world.step();
            }
            ClockMode::Realtime => {
                let tick = ticker.wait();
                // The tick's work, without the sleep before it.
                started = mono_now_ns();
                missed = tick.missed;
                rt.heartbeat.record_lateness(tick.late_ns);
                let mut newest = None;
                while let Some(sample) = commands.receive()? {
                    if gate.admit(&commands, &sample, mono_now_ns()) {
                        newest = Some(*sample.payload());
                    }
                }
                if let Some(command) = newest {
                    world.apply_command(&command);
                }
                // A stall of this process stalled the hardware it stands for as well (when it
                // stands for all of it): cell time slips by the ticks missed, and the next tick
                // follows the last one as if nothing had stopped. Otherwise every tick's state
                // and wrench, stamped with the tick's own time: a real drive and sensor have
                // still sampled at 1 kHz, and a consumer sees each sample (late).
                let slip = may_slip && tick.missed > 0 && served.is_everything();
                let steps = if slip { 1 } else { 1 + tick.missed };
                let first = tick.deadline_ns - slipped_ns;
                if slip {
                    let slipped = tick.missed * ticker.period_ns();
                    slipped_ns += slipped;
                    rt.heartbeat.record_slip(slipped);
                    // Whose stall: a tick whose own work ran past the next deadline, or the
                    // host's (the process was not run).
                    tracing::info!(
                        late_us = tick.late_ns / 1_000,
                        previous_tick_us = previous_body_ns / 1_000,
                        "cell time slipped by {} ms",
                        tick.missed
                    );
                }
                for i in 0..steps {
                    world.step();
                    publish(world, &mut joint_state, served, first + i * ticker.period_ns())?;
                }
                let now = cell_time(world, slipped_ns);
                serve(world, &rt.node, Some(&robot), &drills, served, snapshots, now)?;
            }
        }
        rt.clock.observe(cell_time(world, slipped_ns));
        previous_body_ns = mono_now_ns() - started;
        rt.heartbeat.record_tick(previous_body_ns, missed);
        let fault = gate.fault(mono_now_ns());
        if fault != reported {
            rt.heartbeat.set_fault(fault.as_deref());
            reported = fault;
        }
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
    }
    gate.log_counts();
    if spin.contended() > 0 {
        tracing::info!(
            times = spin.contended(),
            "lockstep hand-off: other work shared the CPU, the spin backed off"
        );
    }
    Ok(())
}

/// The robot as EtherCAT drives on a network interface: the world ticks under the drives'
/// torques. In lockstep every process-data exchange is one tick (the MainDevice's cycle is
/// the clock) and returns the state its own command led to; in realtime the world follows
/// wall time at 1 kHz with the drives' latest outputs, and a thread of its own answers the
/// frames. In lockstep the segment runs on cell time (the drives' reference clock reads it,
/// and since no cell time passes between exchanges their watchdog never runs out); in
/// realtime on host time, and a MainDevice that stops exchanging trips the drives' sync
/// manager watchdog. Device requests, drills and scans are served as over iceoryx2.
fn ethercat_loop(
    rt: &mut Runtime,
    world: &mut World,
    served: &mut Served,
    snapshots: &Receiver<SnapshotRequest>,
    max_ticks: Option<u64>,
) -> anyhow::Result<()> {
    let config = world.config().ethercat.clone();
    let link = RawLink::open(&config.interface)
        .context("serving the robot as EtherCAT drives (ethercat.interface, --ethercat)")?;
    let drills = SIM_COMMAND.server(&rt.node)?;
    let segment = Arc::new(Mutex::new(Segment::new(config.drives, config.distributed_clocks)));
    let started = std::time::Instant::now();
    let host_ns = move || started.elapsed().as_nanos() as u64;
    let mut coupling = DriveCoupling::default();
    DriveCoupling::feedback(world, lock(&segment).drives_mut());
    let mode = world.config().clock;
    tracing::info!(interface = %config.interface, clock = mode.name(), "serving the robot as EtherCAT drives");
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(0)?;
    let stop = Arc::new(AtomicBool::new(false));
    let mut link = Some(link);
    // Realtime: the frames are answered on a thread of their own; the world ticks here.
    let answering = match (mode, link.take()) {
        (ClockMode::Realtime, Some(link)) => {
            let (segment, stop) = (segment.clone(), stop.clone());
            let thread = std::thread::Builder::new()
                .name("ethercat".into())
                .spawn(move || answer_frames(&link, &segment, &stop, &host_ns))
                .context("starting the EtherCAT thread")?;
            Some(thread)
        }
        (_, taken) => {
            link = taken;
            None
        }
    };
    let mut ticker = Ticker::new(1_000_000);
    let (mut buffer, mut dropped) = (vec![0u8; FRAME_BUFFER], 0u64);
    let mut run = || -> anyhow::Result<()> {
        while !rt.shutdown_requested() && max_ticks.is_none_or(|max| world.tick() < max) {
            let started = mono_now_ns();
            let (mut ticked, mut missed) = (0u64, 0);
            if let Some(link) = &link {
                let mut published = Ok(());
                let mut segment = lock(&segment);
                // The segment's time is cell time: a frame is processed at the end of the tick
                // it may step, and the drives' reference clock, their watchdog and the state
                // an exchange returns all tell that time. Between two exchanges no cell time
                // passes, so in lockstep the drives' watchdog never runs out.
                let frame_ns = world.cell_time_ns() + TICK_NS;
                segment.answer(
                    link,
                    &mut buffer,
                    Duration::from_millis(5),
                    &|| frame_ns,
                    &mut dropped,
                    &mut |drives| {
                        coupling.tick(world, drives);
                        ticked += 1;
                        if published.is_ok() {
                            published = publish_surroundings(world, served, world.cell_time_ns());
                        }
                    },
                )?;
                published?;
                segment.poll(frame_ns);
            } else {
                let tick = ticker.wait();
                missed = tick.missed;
                rt.heartbeat.record_lateness(tick.late_ns);
                for i in 0..=tick.missed {
                    coupling.tick(world, lock(&segment).drives_mut());
                    publish_surroundings(world, served, tick.deadline_ns + i * ticker.period_ns())?;
                }
                ticked = 1;
            }
            let now = match mode {
                ClockMode::Lockstep => world.cell_time_ns(),
                ClockMode::Realtime => mono_now_ns(),
            };
            serve(world, &rt.node, None, &drills, served, snapshots, now)?;
            rt.clock.observe(now);
            if ticked > 0 {
                rt.heartbeat.record_tick(mono_now_ns() - started, missed);
            }
            rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        }
        Ok(())
    };
    let result = run();
    stop.store(true, Ordering::Relaxed);
    if let Some(thread) = answering {
        dropped += thread.join().unwrap_or(0);
    }
    if dropped > 0 {
        tracing::warn!(dropped, "frames that were not well-formed EtherCAT frames were dropped");
    }
    result
}

/// Room for one Ethernet frame.
const FRAME_BUFFER: usize = 1536;

/// The segment, however a panicking holder left it (its state stays consistent per frame).
fn lock(segment: &Mutex<Segment>) -> std::sync::MutexGuard<'_, Segment> {
    segment.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Realtime: answers frames until `stop`, checking the watchdogs between them; the frames
/// dropped.
fn answer_frames(
    link: &RawLink,
    segment: &Mutex<Segment>,
    stop: &AtomicBool,
    host_ns: &dyn Fn() -> u64,
) -> u64 {
    let (mut buffer, mut dropped) = (vec![0u8; FRAME_BUFFER], 0u64);
    while !stop.load(Ordering::Relaxed) {
        // Waiting for a frame holds no lock; only its processing does.
        let len = match link.receive(&mut buffer, Duration::from_millis(2)) {
            Ok(Some(len)) => len,
            Ok(None) => {
                lock(segment).poll(host_ns());
                continue;
            }
            Err(error) => {
                tracing::error!(%error, interface = link.interface(), "the EtherCAT link failed");
                return dropped;
            }
        };
        let frame = &mut buffer[..len];
        let processed = lock(segment).process(frame, host_ns(), &mut |_| {});
        match processed {
            Ok(_) => {
                if let Err(error) = link.send(frame) {
                    tracing::warn!(%error, "an EtherCAT frame could not be sent back");
                }
            }
            Err(error) => {
                dropped += 1;
                tracing::debug!(%error, "frame dropped");
            }
        }
        lock(segment).poll(host_ns());
    }
    dropped
}

fn publish(
    world: &mut World,
    joint_state: &mut sandcell_ipc::port::Sender<sandcell_ipc::msg::JointState>,
    served: &mut Served,
    cell_time_ns: u64,
) -> anyhow::Result<()> {
    let mut state = world.joint_state();
    state.stamp.cell_time_ns = cell_time_ns;
    // The wrench and the devices first: a controller woken by the joint state then finds the
    // same tick's wrench (a controller that took the previous tick's would close its force
    // loop with a tick of delay, and in lockstep its run would depend on the scheduler), and
    // a supervisor told of a stop finds the I/O state that caused it.
    publish_surroundings(world, served, cell_time_ns)?;
    joint_state.send(state)?;
    Ok(())
}

/// Everything of a tick but the joint state: the wrench and the devices' states.
fn publish_surroundings(
    world: &mut World,
    served: &mut Served,
    cell_time_ns: u64,
) -> anyhow::Result<()> {
    let mut sample = world.wrench();
    sample.stamp.cell_time_ns = cell_time_ns;
    if let Some(wrench) = &mut served.wrench {
        wrench.send(sample)?;
    }
    if let Some(netft) = &mut served.netft {
        // The box streams the raw reading: the driver biases it (its own bias, not the
        // simulator's, which only a sensor served over iceoryx2 takes).
        let bias = world.sensor_bias();
        let value = [sample.force, sample.torque].concat();
        netft.offer(core::array::from_fn(|k| value[k] + bias[k]), 0);
    }
    publish_devices(world, served, cell_time_ns)
}

/// The I/O module's and the converter's state, when it changed or its period is up.
fn publish_devices(world: &World, served: &mut Served, cell_time_ns: u64) -> anyhow::Result<()> {
    if let Some((port, _)) = &mut served.io {
        port.offer(world.io_state(), cell_time_ns, |a, b| {
            (a.inputs, a.outputs, a.link) != (b.inputs, b.outputs, b.link)
        })?;
    }
    if let Some((port, _)) = &mut served.belt {
        port.offer(world.belt_state(), cell_time_ns, |a, b| {
            (a.flags, a.fault_code, a.setpoint_hz.to_bits())
                != (b.flags, b.fault_code, b.setpoint_hz.to_bits())
        })?;
    }
    Ok(())
}

/// The ports a lockstep tick waits on.
struct Streams<'a> {
    joint_state: &'a sandcell_ipc::port::Sender<sandcell_ipc::msg::JointState>,
    commands: &'a sandcell_ipc::port::Receiver<JointCommand>,
    robot: &'a Server<DeviceRequest, DeviceReply>,
    drills: &'a Server<SimRequest, DeviceReply>,
}

/// Lockstep: waits for the command answering the current tick (at most `limit` of wall time,
/// if given) from a process of the cell, serving device requests and scans and sending
/// heartbeats meanwhile.
#[allow(clippy::too_many_arguments)]
fn wait_for_command(
    rt: &mut Runtime,
    world: &mut World,
    streams: Streams<'_>,
    gate: &mut CommandGate,
    served: &mut Served,
    snapshots: &Receiver<SnapshotRequest>,
    limit: Option<Duration>,
    spin: &mut Spin,
) -> anyhow::Result<Option<JointCommand>> {
    let deadline = limit.map(|limit| std::time::Instant::now() + limit);
    loop {
        while let Some(sample) = streams.commands.receive()? {
            let command = *sample.payload();
            if gate.admit(streams.commands, &sample, mono_now_ns()) && command.tick == world.tick()
            {
                return Ok(Some(command));
            }
        }
        let now = world.cell_time_ns();
        serve(world, &rt.node, Some(streams.robot), streams.drills, served, snapshots, now)?;
        // A controller that starts after this tick's state was published gets it now.
        streams.joint_state.connect_new_receivers()?;
        if let Some(wrench) = &served.wrench {
            wrench.connect_new_receivers()?;
        }
        if let Some((port, _)) = &served.io {
            port.sender.connect_new_receivers()?;
        }
        if let Some((port, _)) = &served.belt {
            port.sender.connect_new_receivers()?;
        }
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        let now = std::time::Instant::now();
        if deadline.is_some_and(|d| now >= d) || rt.shutdown_requested() {
            return Ok(None);
        }
        let left =
            deadline.map_or(Duration::from_millis(5), |d| (d - now).min(Duration::from_millis(5)));
        streams.commands.wait_spinning(spin, left)?;
    }
}

/// Answers device requests (a serve request changes the devices served before its reply),
/// drills and scan snapshots, at cell time `now`. An output request's reply follows the state
/// that shows it.
#[allow(clippy::too_many_arguments)]
fn serve(
    world: &mut World,
    node: &sandcell_ipc::port::CellNode,
    robot: Option<&Server<DeviceRequest, DeviceReply>>,
    drills: &Server<SimRequest, DeviceReply>,
    served: &mut Served,
    snapshots: &Receiver<SnapshotRequest>,
    now: u64,
) -> anyhow::Result<()> {
    while let Some(robot) = robot
        && let Some(request) = robot.receive()?
    {
        let asked = *request.payload();
        let status = if DeviceOp::from_code(asked.op) == Some(DeviceOp::Serve) {
            match served.set(node, asked.arg) {
                Ok(()) => ReplyStatus::ok(),
                Err(error) => ReplyStatus::error(ReplyCode::Failed, &format!("{error:#}")),
            }
        } else {
            handle_device(world, "robot", &asked)
        };
        robot.reply(&request, DeviceReply { request_id: asked.request_id, status })?;
    }
    if let Some(sensor) = &served.sensor {
        while let Some(request) = sensor.receive()? {
            let asked = *request.payload();
            let status = handle_device(world, "force sensor", &asked);
            sensor.reply(&request, DeviceReply { request_id: asked.request_id, status })?;
        }
    }
    if let Some((port, server)) = &mut served.io {
        while let Some(request) = server.receive()? {
            let asked = *request.payload();
            let status = status_of("I/O module", world.io_request(&asked));
            // Published at once: a caller that reads the state after the reply sees its outputs.
            port.offer(world.io_state(), now, |a, b| a.outputs != b.outputs)?;
            server.reply(&request, DeviceReply { request_id: asked.request_id, status })?;
        }
    }
    if let Some((port, server)) = &mut served.belt {
        while let Some(request) = server.receive()? {
            let asked = *request.payload();
            let status = status_of("belt converter", world.belt_request(&asked));
            port.offer(world.belt_state(), now, |a, b| {
                (a.flags, a.setpoint_hz.to_bits()) != (b.flags, b.setpoint_hz.to_bits())
            })?;
            server.reply(&request, DeviceReply { request_id: asked.request_id, status })?;
        }
    }
    if let Some(states) = &served.follow_io {
        let mut newest = None;
        while let Some(sample) = states.receive()? {
            newest = Some(*sample.payload());
        }
        // Outputs read back while the module answers; nothing is known of them otherwise.
        if let Some(io) = newest.filter(|io| io.link() == Some(sandcell_ipc::msg::IoLink::Ok)) {
            world.follow_io_outputs(io.outputs);
        }
    }
    if let Some(states) = &served.follow_belt {
        let mut newest = None;
        while let Some(sample) = states.receive()? {
            newest = Some(*sample.payload());
        }
        if let Some(belt) = newest.filter(|b| !b.no_reply()) {
            world.follow_belt(belt.frequency_hz);
        }
    }
    if let Some(modbus) = &served.modbus {
        modbus.exchange(world);
    }
    for (link, ms) in world.take_link_cuts() {
        let duration = Duration::from_millis(u64::from(ms));
        match link {
            SimLink::Netft => {
                if let Some(netft) = &mut served.netft {
                    netft.silence(duration);
                }
            }
            SimLink::ModbusIo | SimLink::ModbusBelt => {
                if let Some(modbus) = &served.modbus {
                    modbus.cut(link == SimLink::ModbusIo, duration);
                }
            }
        }
    }
    while let Some(request) = drills.receive()? {
        let asked = *request.payload();
        let status =
            status_of("simulator", drill_served(served, &asked).and_then(|()| world.drill(&asked)));
        drills.reply(&request, DeviceReply { request_id: asked.request_id, status })?;
    }
    while let Ok(reply_to) = snapshots.try_recv() {
        // The scanner may have given up waiting; a closed channel is not an error here.
        let _ = reply_to.send(world.snapshot());
    }
    Ok(())
}

/// A link cut is a drill of a link the simulator serves.
fn drill_served(served: &Served, request: &SimRequest) -> Result<(), String> {
    if SimOp::from_code(request.op) != Some(SimOp::CutLink) {
        return Ok(());
    }
    let modbus = served.modbus.as_ref();
    let (serves, how) = match SimLink::from_code(request.input) {
        Some(SimLink::Netft) => (served.netft.is_some(), "a Net F/T box (netft.bind, --netft)"),
        Some(SimLink::ModbusIo) => (
            modbus.is_some_and(|m| m.serves_io()),
            "the I/O module on Modbus (modbus.cell, --modbus)",
        ),
        Some(SimLink::ModbusBelt) => (
            modbus.is_some_and(|m| m.serves_belt()),
            "the converter on Modbus (modbus.cell, --modbus)",
        ),
        // The devices' check names a link code that is none.
        None => return Ok(()),
    };
    if serves {
        Ok(())
    } else {
        Err(format!("no such link to cut: the simulator does not serve {how}"))
    }
}

/// A device's answer: done, or refused with the reason (logged).
fn status_of(device: &str, outcome: Result<(), String>) -> ReplyStatus {
    match outcome {
        Ok(()) => ReplyStatus::ok(),
        Err(message) => {
            tracing::warn!(device, %message, "request refused");
            ReplyStatus::error(ReplyCode::InvalidRequest, &message)
        }
    }
}

fn handle_device(world: &mut World, device: &str, request: &DeviceRequest) -> ReplyStatus {
    let op = DeviceOp::from_code(request.op);
    match (device, op) {
        ("robot", Some(DeviceOp::Brake)) => world.brake(BrakeCause::Request),
        ("robot", Some(DeviceOp::Release)) => {
            if let Err(message) = world.release() {
                return ReplyStatus::error(ReplyCode::Failed, &message);
            }
        }
        ("force sensor", Some(DeviceOp::Bias)) => world.bias_sensor(),
        (_, Some(op)) => {
            return ReplyStatus::error(
                ReplyCode::InvalidRequest,
                &format!("the {device} does not support {op}"),
            );
        }
        (_, None) => {
            return ReplyStatus::error(
                ReplyCode::InvalidRequest,
                &format!("unknown {device} operation code {}", request.op),
            );
        }
    }
    tracing::info!(device, op = ?op, arg = request.arg, "device request done");
    ReplyStatus::ok()
}

/// The scanner's own thread: answers capture requests by rendering a snapshot of the world.
fn scanner_loop(
    domain: &Domain,
    object: &Object,
    scanner: &Scanner,
    seed: u64,
    snapshots: &Sender<SnapshotRequest>,
    stopped: &dyn Fn() -> bool,
) -> anyhow::Result<()> {
    let node = create_node("sim-scanner", domain)?;
    let server = SCANNER_COMMAND.server(&node)?;
    let mut clouds: SliceSender<CloudHeader, sandcell_ipc::msg::Point> =
        SCANNER_CLOUD.sender(&node)?;
    let mut captures = 0u64;
    while !stopped() {
        server.wait(Duration::from_millis(100))?;
        // A reader started again gets the last captures (the history).
        clouds.connect_new_receivers()?;
        while let Some(request) = server.receive()? {
            let asked = *request.payload();
            let mut reply =
                ScannerReply { request_id: asked.request_id, ..ScannerReply::default() };
            match asked.capture_purpose() {
                Err(message) => {
                    reply.status = ReplyStatus::error(ReplyCode::InvalidRequest, &message)
                }
                Ok(purpose) => {
                    let (tx, rx) = crossbeam_channel::bounded(1);
                    let snapshot = snapshots
                        .send(tx)
                        .ok()
                        .and_then(|()| rx.recv_timeout(Duration::from_secs(5)).ok());
                    match snapshot {
                        None => {
                            reply.status = ReplyStatus::error(
                                ReplyCode::Failed,
                                "the simulator's tick loop did not answer within 5 s",
                            )
                        }
                        Some(snapshot) => {
                            captures += 1;
                            let (points, stats) = scanner.capture(
                                object,
                                snapshot.held,
                                &snapshot.coat,
                                &snapshot.pose,
                                seed,
                                captures,
                            );
                            let mut header = CloudHeader {
                                cloud_id: captures,
                                scan_set_id: asked.scan_set_id,
                                request_id: asked.request_id,
                                q_at_capture: snapshot.q,
                                scanner_origin: scanner.origin().coords.into(),
                                view_index: asked.view_index,
                                view_count: asked.view_count,
                                purpose: purpose.code(),
                                frame: CloudFrame::World.code(),
                                face_id: asked.face_id,
                                ..CloudHeader::default()
                            };
                            header.stamp.cell_time_ns = snapshot.cell_time_ns;
                            match clouds.send_from_slice(header, &points) {
                                Ok(_) => {
                                    reply.cloud_id = captures;
                                    reply.point_count = points.len() as u64;
                                    reply.status = ReplyStatus::ok();
                                    tracing::info!(
                                        cloud = captures,
                                        view = asked.view_index,
                                        points = points.len(),
                                        object_points = stats.object_points,
                                        overexposed = stats.overexposed,
                                        "captured"
                                    );
                                }
                                Err(error) => {
                                    reply.status =
                                        ReplyStatus::error(ReplyCode::Failed, &error.to_string())
                                }
                            }
                        }
                    }
                }
            }
            server.reply(&request, reply)?;
        }
    }
    Ok(())
}
