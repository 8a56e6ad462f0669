//! The job: the state machine's steps carried out by requests to the services, with failure
//! detection and recovery, the journal, the cell state and the operator's commands.
//!
//! Every request waits in short slices; between them the job publishes the cell state, answers
//! operator commands, and checks the service it waits on: a service that died, hung or was
//! restarted loses the request, and the job recovers as [`crate::machine::recovery`] says.

use std::collections::BTreeMap;
use std::fmt::Debug;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::prelude::ZeroCopySend;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    CellState, CloudPurpose, ControllerOp, ControllerReply, ControllerRequest, Device, DeviceOp,
    DeviceReply, DeviceRequest, Health, InspectorReply, InspectorRequest, JobState as State,
    JointState, MAX_SERVICES, MessageText, ModelerOp, ModelerReply, ModelerRequest, PlannerOp,
    PlannerReply, PlannerRequest, ReplyCode, ReplyStatus, ScannerOp, ScannerReply, ScannerRequest,
    SegmentOutcome, ServiceHealth, ShortText, SupervisorOp, SupervisorReply, SupervisorRequest,
    Verdict, WrenchSample, fail_reasons, safety_flags, served_devices,
};
use sandcell_ipc::port::{CallError, CellNode, Client, Pending, Receiver, Sender, Server};
use sandcell_ipc::runtime::{create_node, install_shutdown_flag};
use sandcell_ipc::services::{
    CELL_STATE, CONTROLLER_COMMAND, INSPECTOR_COMMAND, JOINT_STATE, MODELER_COMMAND,
    PLANNER_COMMAND, ROBOT_COMMAND, SCANNER_COMMAND, SENSOR_COMMAND, SUPERVISOR_COMMAND, WRENCH,
};

use crate::config::{Backend, CellConfig, Clock, DeviceSettings};
use crate::journal::{Journal, Record, format_report, report};
use crate::machine::{Event, FaceEnd, Job, Recovery, Role, in_contact, recovery, robot_moves};
use crate::process::{ProcessEvent, ProcessManager, ProcessSpec};

/// How `sandcell run` was asked to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The cell config file.
    pub config: PathBuf,
    /// Override the config's clock with realtime.
    pub realtime: bool,
    /// Start a new batch even if the journal holds an unfinished one.
    pub new_batch: bool,
    /// Pause before the first step (commissioning: check or swap devices, then resume).
    pub paused: bool,
    /// The `sandcell` executable the builtin services run from.
    pub exe: PathBuf,
}

/// Safe stops in a row (on a face: before its inspection) before the cell faults.
const MAX_SAFE_STOPS_IN_A_ROW: u32 = 3;
/// How often the cell state is published while nothing changes.
const STATE_PERIOD: Duration = Duration::from_millis(500);
/// Slice of every wait.
const SLICE: Duration = Duration::from_millis(20);

/// Runs a batch: starts the processes, resumes or begins the batch, and ends with the report.
pub fn run(options: &RunOptions) -> anyhow::Result<()> {
    let mut config = CellConfig::load(&options.config)?;
    if options.realtime {
        config.clock = Clock::Realtime;
    }
    let domain = config.domain()?;
    let state_dir = config.state_dir();
    std::fs::create_dir_all(&state_dir).map_err(|e| {
        anyhow::anyhow!("cannot create the state folder {}: {e}", state_dir.display())
    })?;
    let state_dir = std::fs::canonicalize(&state_dir).unwrap_or(state_dir);
    // The console shows the job's progress; the supervisor's log goes next to the services'.
    let log = state_dir.join("logs").join("supervisor.log");
    sandcell_ipc::runtime::init_logging_to_file("supervisor", &log)
        .map_err(|e| anyhow::anyhow!("cannot open the supervisor's log {}: {e}", log.display()))?;
    let (journal, progress) = Journal::open(&state_dir.join("journal.jsonl"))?;
    let shutdown = install_shutdown_flag()?;
    let specs = process_specs(&config, &domain, &options.exe, &state_dir)?;
    println!(
        "cell {:?}: {} services, {} clock, {} objects; logs in {}",
        domain.name(),
        specs.len(),
        config.clock.name(),
        config.batch.objects,
        state_dir.join("logs").display()
    );
    let manager = ProcessManager::start(&domain, specs)?;
    let node = create_node("supervisor", &domain)?;
    let mut cell = Cell::new(&config, &options.config, &node, manager, journal, shutdown)?;
    cell.pause_pending = options.paused;
    let resumed = progress.unfinished() && !options.new_batch;
    let outcome = cell.run_batch(if resumed { Some(progress.records) } else { None });
    let records = cell.batch_records.clone();
    cell.shut_down();
    let lines = report(&records);
    if !lines.is_empty() {
        println!("\n{}", format_report(&lines));
    }
    match outcome {
        Ok(State::BatchDone) => {
            println!("batch done; journal {}", state_dir.join("journal.jsonl").display());
            Ok(())
        }
        Ok(state) => anyhow::bail!(
            "the batch ended in state {}: run again to resume it (journal {})",
            state.name(),
            state_dir.join("journal.jsonl").display()
        ),
        Err(e) => Err(e),
    }
}

/// The process set of a checked cell config: one spec per service. The simulator serves the
/// devices whose backend is `sim`; each hardware driver gets its device's settings (the Net F/T
/// driver as a config file written to `<state-dir>/devices/`).
fn process_specs(
    config: &CellConfig,
    domain: &Domain,
    exe: &Path,
    state_dir: &Path,
) -> anyhow::Result<Vec<ProcessSpec>> {
    let mut driver_args: BTreeMap<&str, Vec<String>> = BTreeMap::new();
    let mut simulated = vec!["robot"];
    for (device, device_config) in config.devices.all() {
        if device_config.backend == Backend::Sim && device != "robot" {
            simulated.push(device);
        }
        let configured = [
            (Backend::Netft, device_config.netft.is_some()),
            (Backend::Files, device_config.files.is_some()),
        ];
        for (backend, given) in configured {
            if !(given || device_config.backend == backend) {
                continue;
            }
            let settings =
                config.device_settings(device, device_config, backend).map_err(|message| {
                    anyhow::anyhow!("devices.{device}.{}: {message}", backend.name())
                })?;
            match settings {
                DeviceSettings::Sim => {}
                DeviceSettings::Netft(text) => {
                    let dir = state_dir.join("devices");
                    let file = dir.join(format!("{device}-netft.toml"));
                    std::fs::create_dir_all(&dir)
                        .and_then(|()| std::fs::write(&file, text))
                        .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", file.display()))?;
                    driver_args
                        .insert("netft", vec!["--config".into(), file.display().to_string()]);
                }
                DeviceSettings::Files(folder) => {
                    driver_args.insert(
                        "scanner-files",
                        vec!["--folder".into(), folder.display().to_string()],
                    );
                }
            }
        }
    }
    driver_args.insert("sim", vec!["--serve".into(), simulated.join(",")]);
    let logs = config.state_dir().join("logs");
    let mut env = vec![(sandcell_ipc::domain::DOMAIN_ENV.to_owned(), domain.name().to_owned())];
    if let Some(root) = domain.root() {
        env.push((sandcell_ipc::domain::IPC_ROOT_ENV.to_owned(), root.display().to_string()));
    }
    Ok(config
        .services
        .iter()
        .map(|(name, service)| {
            let (program, mut args) = match (&service.builtin, &service.command) {
                (Some(builtin), _) => {
                    let mut args = vec!["service".to_owned(), builtin.clone()];
                    if matches!(builtin.as_str(), "sim" | "controller") {
                        args.extend(["--clock".to_owned(), config.clock.name().to_owned()]);
                    }
                    args.extend(driver_args.get(builtin.as_str()).into_iter().flatten().cloned());
                    if builtin == "sim"
                        && let Some(object) = &config.batch.object_file
                    {
                        args.extend([
                            "--object".to_owned(),
                            config.resolve(object).display().to_string(),
                        ]);
                    }
                    (exe.to_owned(), args)
                }
                (None, Some(command)) => {
                    let program = if command.components().count() > 1 {
                        config.resolve(command)
                    } else {
                        command.clone()
                    };
                    (program, Vec::new())
                }
                (None, None) => unreachable!("checked by CellConfig::check"),
            };
            if let Some(file) = &service.config {
                args.extend(["--config".to_owned(), config.resolve(file).display().to_string()]);
            }
            args.extend(service.args.iter().cloned());
            let mut env = env.clone();
            env.extend(service.env.iter().map(|(k, v)| (k.clone(), v.clone())));
            ProcessSpec {
                name: name.clone(),
                program,
                args,
                env,
                log: logs.join(format!("{name}.log")),
                // A driver whose device another backend serves waits for a swap.
                standby: standby_driver(config, service),
                settings: service.clone(),
            }
        })
        .collect())
}

/// True for a hardware driver whose device is served by another backend now.
fn standby_driver(config: &CellConfig, service: &crate::config::ServiceConfig) -> bool {
    match service.role() {
        Some("netft") => config.devices.sensor.backend != Backend::Netft,
        Some("scanner-files") => config.devices.scanner.backend != Backend::Files,
        _ => false,
    }
}

/// Why a step did not finish.
#[derive(Debug)]
enum Interrupt {
    /// A service died, hung or restarted while the step needed it.
    Lost { service: String, role: Role, why: String },
    /// A service's restart budget is used up, or something else the job cannot recover from.
    Fatal(String),
    /// The robot was stopped by the controller's safety checks.
    SafeStopped(String),
    /// A service refused or failed the request; the message says why.
    Refused { service: String, status: String },
    /// The operator aborted the batch.
    Aborted,
    /// SIGTERM/SIGINT: stop, keep the journal for a resume.
    Shutdown,
}

type StepResult<T> = Result<T, Interrupt>;

/// Per-object working data.
#[derive(Debug, Default)]
struct ObjectWork {
    scan_set_id: u64,
    model_id: u64,
    /// Faces to sand, in the planned order.
    order: Vec<u32>,
    /// Segment ids of the current face: transition, approach, sand, retract.
    segments: Vec<u64>,
    /// The cloud scanned before sanding, per face.
    before: BTreeMap<u32, u64>,
    /// Generation of the planner the plan is held by.
    planner_generation: u64,
    started_wall: Option<Instant>,
    cell_s: f64,
    /// Safe stops in a row (see [`MAX_SAFE_STOPS_IN_A_ROW`]).
    safe_stops: u32,
}

struct Cell {
    config: CellConfig,
    config_path: PathBuf,
    manager: ProcessManager,
    journal: Journal,
    batch_records: Vec<Record>,
    job: Job,
    shutdown: Arc<AtomicBool>,
    roles: BTreeMap<&'static str, String>,
    scanner: Rc<Client<ScannerRequest, ScannerReply>>,
    modeler: Rc<Client<ModelerRequest, ModelerReply>>,
    planner: Rc<Client<PlannerRequest, PlannerReply>>,
    controller: Rc<Client<ControllerRequest, ControllerReply>>,
    inspector: Rc<Client<InspectorRequest, InspectorReply>>,
    robot: Rc<Client<DeviceRequest, DeviceReply>>,
    sensor: Rc<Client<DeviceRequest, DeviceReply>>,
    commands: Server<SupervisorRequest, SupervisorReply>,
    states: Sender<CellState>,
    joints: Receiver<JointState>,
    wrenches: Receiver<WrenchSample>,
    last_joint: Option<JointState>,
    last_cell_ns: Option<u64>,
    next_request: u64,
    work: ObjectWork,
    /// Per service: the generation seen at the last look, and the one whose failure the job
    /// has acted on.
    seen_generation: BTreeMap<String, u64>,
    handled_failure: BTreeMap<String, u64>,
    last_published: Option<(Instant, CellState)>,
    pause_pending: bool,
    abort_pending: bool,
    /// Generation of the sensor's service when it was last biased.
    biased_generation: u64,
}

fn now_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

impl Cell {
    fn new(
        config: &CellConfig,
        config_path: &Path,
        node: &CellNode,
        manager: ProcessManager,
        journal: Journal,
        shutdown: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        let mut roles = BTreeMap::new();
        for role in crate::config::BUILTINS.iter().copied() {
            if let Some(name) = config.service_with_role(role) {
                roles.insert(role, name.to_owned());
            }
        }
        let views = sandcell_cell::SCAN_TURNS as u32 + 1;
        Ok(Self {
            job: Job::new(config.batch.objects, views, config.quality.max_attempts),
            config: config.clone(),
            config_path: config_path.to_owned(),
            manager,
            journal,
            batch_records: Vec::new(),
            shutdown,
            roles,
            scanner: Rc::new(SCANNER_COMMAND.client(node)?),
            modeler: Rc::new(MODELER_COMMAND.client(node)?),
            planner: Rc::new(PLANNER_COMMAND.client(node)?),
            controller: Rc::new(CONTROLLER_COMMAND.client(node)?),
            inspector: Rc::new(INSPECTOR_COMMAND.client(node)?),
            robot: Rc::new(ROBOT_COMMAND.client(node)?),
            sensor: Rc::new(SENSOR_COMMAND.client(node)?),
            commands: SUPERVISOR_COMMAND.server(node)?,
            states: CELL_STATE.sender(node)?,
            joints: JOINT_STATE.receiver(node, 4)?,
            wrenches: WRENCH.receiver(node, 4)?,
            last_joint: None,
            last_cell_ns: None,
            next_request: 1,
            work: ObjectWork::default(),
            seen_generation: BTreeMap::new(),
            handled_failure: BTreeMap::new(),
            last_published: None,
            pause_pending: false,
            abort_pending: false,
            biased_generation: 0,
        })
    }

    /// The service that plays `role` for the job (a device's service by its backend).
    fn service_of(&self, role: Role) -> String {
        let key = match role {
            Role::Robot => self.config.devices.robot.backend.driver(),
            Role::Sensor => self.config.devices.sensor.backend.driver(),
            Role::Scanner => self.config.devices.scanner.backend.driver(),
            Role::Modeler => "modeler",
            Role::Planner => "planner",
            Role::Controller => "controller",
            Role::Inspector => "inspector",
        };
        self.roles.get(key).cloned().unwrap_or_else(|| key.to_owned())
    }

    /// The roles a service plays (the simulator plays the three devices it serves).
    fn roles_of(&self, service: &str) -> Vec<Role> {
        Role::ALL.into_iter().filter(|r| self.service_of(*r) == service).collect()
    }

    fn record(&mut self, record: Record) -> StepResult<()> {
        self.journal.append(&record).map_err(|e| Interrupt::Fatal(e.to_string()))?;
        self.batch_records.push(record);
        Ok(())
    }

    fn request_id(&mut self) -> u64 {
        self.next_request += 1;
        self.next_request
    }

    // -----------------------------------------------------------------------------------------
    // The batch

    fn run_batch(&mut self, resumed: Option<Vec<Record>>) -> anyhow::Result<State> {
        let objects = self.config.batch.objects;
        let views = sandcell_cell::SCAN_TURNS as u32 + 1;
        match resumed {
            Some(records) => {
                let progress = crate::journal::Progress { records: records.clone() };
                let object = progress.next_object(objects);
                self.batch_records = records;
                self.job =
                    Job::resumed_at(objects, views, self.config.quality.max_attempts, object);
                self.record(Record::Resumed { object, unix_s: now_unix_s() })
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
                println!("resuming the batch of the journal at object {}", object + 1);
            }
            None => {
                let config = self.config_path.display().to_string();
                self.record(Record::BatchStarted { objects, config, unix_s: now_unix_s() })
                    .map_err(|e| anyhow::anyhow!("{e:?}"))?;
            }
        }
        if let Err(interrupt) = self.wait_all_ready() {
            return self.end_on(interrupt);
        }
        if self.job.cursor().object >= objects {
            self.finish("done", "")?;
            return Ok(State::BatchDone);
        }
        self.apply(Event::Start)?;
        loop {
            let state = self.job.state();
            if self.job.is_finished() {
                return Ok(state);
            }
            if self.abort_pending {
                self.abort_pending = false;
                self.hold_robot();
                self.apply(Event::Abort)?;
                self.finish("aborted", "the operator aborted the batch")?;
                continue;
            }
            if self.pause_pending && crate::machine::is_working(state) {
                self.pause_pending = false;
                self.apply(Event::Pause)?;
                println!("paused before {}", state.name());
                continue;
            }
            let result = match state {
                State::Paused => self.pause_slice().map(|()| None),
                State::SafeStop => self.recover().map(|()| Some(Event::Recovered)),
                _ => self.step(state).map(Some),
            };
            match result {
                Ok(Some(event)) => {
                    // A step done ends a run of safe stops; on a face, only its inspection
                    // does (a face that stops every time it is sanded must not loop forever).
                    let on_face = matches!(
                        state,
                        State::Transition | State::Approach | State::Sanding | State::Retract
                    );
                    if event != Event::Recovered && !on_face {
                        self.work.safe_stops = 0;
                    }
                    self.apply(event)?;
                }
                Ok(None) => {}
                Err(interrupt) => {
                    if let Some(end) = self.handle(interrupt)? {
                        return Ok(end);
                    }
                }
            }
        }
    }

    fn apply(&mut self, event: Event) -> anyhow::Result<State> {
        let from = self.job.state();
        let to = self.job.apply(event).map_err(|e| anyhow::anyhow!("job state machine: {e}"))?;
        if from != to {
            tracing::info!(from = from.name(), to = to.name(), "job");
        }
        self.publish_state(true);
        Ok(to)
    }

    /// Acts on an interrupted step; `Some(state)` ends the batch.
    fn handle(&mut self, interrupt: Interrupt) -> anyhow::Result<Option<State>> {
        let state = self.job.state();
        match interrupt {
            Interrupt::Lost { service, role, why } => {
                let recovery = recovery(state, role);
                let what = format!("{why}; recovery: {recovery:?}");
                println!("{}: {service} {what}", state.name());
                self.incident(&service, &what)?;
                match recovery {
                    Recovery::Continue | Recovery::Retry => {}
                    Recovery::RedoFrom(then) => {
                        self.apply(Event::SafeStop { reason: what, then })?;
                        self.job.rewind_to(then);
                    }
                    Recovery::SafeStopThen(then) => {
                        self.brake_robot();
                        self.apply(Event::SafeStop { reason: what, then })?;
                    }
                }
                Ok(None)
            }
            Interrupt::SafeStopped(why) => {
                self.work.safe_stops += 1;
                self.incident(&self.service_of(Role::Controller), &why)?;
                if self.work.safe_stops > MAX_SAFE_STOPS_IN_A_ROW {
                    let reason =
                        format!("{} safe stops on one face, the last: {why}", self.work.safe_stops);
                    return self.fault(&reason).map(Some);
                }
                println!("{}: safe stop: {why}", state.name());
                let then = if robot_moves(state) && !in_contact(state) && state != State::Transition
                {
                    state
                } else {
                    State::Transition
                };
                self.apply(Event::SafeStop { reason: why, then })?;
                Ok(None)
            }
            Interrupt::Refused { service, status } => {
                let reason = format!("{service} refused in state {}: {status}", state.name());
                self.fault(&reason).map(Some)
            }
            Interrupt::Fatal(reason) => self.fault(&reason).map(Some),
            Interrupt::Aborted => {
                self.abort_pending = true;
                Ok(None)
            }
            Interrupt::Shutdown => {
                self.hold_robot();
                println!("stopping on request; the journal keeps the batch for a resume");
                Ok(Some(state))
            }
        }
    }

    fn end_on(&mut self, interrupt: Interrupt) -> anyhow::Result<State> {
        match self.handle(interrupt)? {
            Some(state) => Ok(state),
            None => self.fault("the cell did not come up"),
        }
    }

    fn fault(&mut self, reason: &str) -> anyhow::Result<State> {
        println!("fault: {reason}");
        self.hold_robot();
        self.apply(Event::Fault(reason.to_owned()))?;
        self.finish("fault", reason)?;
        Ok(State::Fault)
    }

    fn incident(&mut self, service: &str, what: &str) -> anyhow::Result<()> {
        self.record_incident(service, what).map_err(|e| anyhow::anyhow!("{e:?}"))
    }

    fn record_incident(&mut self, service: &str, what: &str) -> StepResult<()> {
        self.record(Record::Incident {
            state: self.job.state().name().to_owned(),
            service: service.to_owned(),
            what: what.to_owned(),
        })
    }

    fn finish(&mut self, how: &str, reason: &str) -> anyhow::Result<()> {
        self.record(Record::BatchEnded { how: how.to_owned(), reason: reason.to_owned() })
            .map_err(|e| anyhow::anyhow!("{e:?}"))
    }

    fn shut_down(self) {
        self.manager.shutdown();
    }

    // -----------------------------------------------------------------------------------------
    // Steps

    fn step(&mut self, state: State) -> StepResult<Event> {
        self.observe_cell_time();
        match state {
            State::Idle => Ok(Event::Start),
            State::Homing => self.home(),
            State::Scanning => self.scan_view(),
            State::Modeling => self.build_model(),
            State::Planning => self.plan(),
            State::Transition => self.transition(),
            State::Approach => self.execute_segment(1).map(|_| Event::SegmentDone),
            State::Sanding => self.sand(),
            State::Retract => self.execute_segment(3).map(|_| Event::SegmentDone),
            State::Inspecting => self.inspect(),
            State::ObjectDone => self.object_done(),
            other => Err(Interrupt::Fatal(format!("no step for state {}", other.name()))),
        }
    }

    fn home(&mut self) -> StepResult<Event> {
        let object = self.job.cursor().object;
        if self.work.started_wall.is_none() {
            println!("object {}/{}: homing", object + 1, self.job.cursor().objects);
            self.work = ObjectWork { started_wall: Some(Instant::now()), ..ObjectWork::default() };
            self.record(Record::ObjectStarted { object })?;
        }
        self.work.before.clear();
        self.device(Role::Robot, DeviceOp::MountObject, object)?;
        self.device(Role::Robot, DeviceOp::Release, 0)?;
        self.bias_sensor()?;
        self.controller_reset()?;
        self.move_to_scan_view(0)?;
        Ok(Event::Homed)
    }

    fn scan_view(&mut self) -> StepResult<Event> {
        let c = self.job.cursor();
        if c.view == 0 {
            self.work.scan_set_id += 1;
            self.modeler_call(ModelerOp::BeginScanSet, Duration::from_secs(10))?;
        }
        self.move_to_scan_view(c.view as usize)?;
        self.capture(CloudPurpose::Model, c.view, c.views, -1)?;
        println!("  scan view {}/{}", c.view + 1, c.views);
        Ok(Event::ViewCaptured)
    }

    /// Scan sets are numbered per object and attempt: object · 1000 + n.
    fn scan_set_id(&self) -> u64 {
        u64::from(self.job.cursor().object) * 1000 + self.work.scan_set_id
    }

    /// A modeler request on the current scan set.
    fn modeler_call(&mut self, op: ModelerOp, timeout: Duration) -> StepResult<ModelerReply> {
        let request = ModelerRequest {
            request_id: self.request_id(),
            scan_set_id: self.scan_set_id(),
            op: op.code(),
            view_count: self.job.cursor().views,
        };
        let reply = self.call(Role::Modeler, &Rc::clone(&self.modeler), request, timeout)?;
        self.check_ok("modeler", &reply.status)?;
        Ok(reply)
    }

    fn build_model(&mut self) -> StepResult<Event> {
        let reply = self.modeler_call(ModelerOp::Build, Duration::from_secs(300))?;
        self.work.model_id = reply.model_id;
        println!(
            "  model {}: {} faces, registration RMS {:.3} mm",
            reply.model_id,
            reply.face_count,
            reply.registration_rms_m * 1e3
        );
        Ok(Event::ModelBuilt)
    }

    fn plan(&mut self) -> StepResult<Event> {
        let reply = self.plan_model()?;
        let object = self.job.cursor().object;
        let progress = crate::journal::Progress { records: self.batch_records.clone() };
        let done = progress.faces_done(object);
        let order: Vec<u32> = reply.order[..reply.face_count as usize]
            .iter()
            .copied()
            .filter(|f| !done.contains(f))
            .collect();
        self.work.order = order.clone();
        println!(
            "  plan: {} faces to sand{}, order {:?}",
            order.len(),
            if done.is_empty() { String::new() } else { format!(" ({} done before)", done.len()) },
            order
        );
        self.record(Record::Planned {
            object,
            model_id: self.work.model_id,
            order: order.clone(),
        })?;
        // A face cut short before a resume goes on with the attempts the journal judged.
        self.job.set_judged(order.iter().map(|f| progress.attempts(object, *f)).collect());
        let faces = order.len() as u32;
        Ok(Event::Planned { faces })
    }

    fn plan_model(&mut self) -> StepResult<PlannerReply> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let q = self.measured_q()?;
            let request_id = self.request_id();
            let generation = self.generation(Role::Planner);
            let reply = self.call(
                Role::Planner,
                &Rc::clone(&self.planner),
                PlannerRequest {
                    request_id,
                    model_id: self.work.model_id,
                    q_start: q,
                    op: PlannerOp::Plan.code(),
                    face_id: -1,
                },
                Duration::from_secs(120),
            )?;
            let missing = reply.status.code() == Some(ReplyCode::OutOfOrder)
                && reply.status.message.as_str().contains("has not been received");
            if missing && Instant::now() < deadline {
                self.pause_slice()?;
                continue;
            }
            if missing {
                // The planner lost the model (it and the modeler restarted): model again.
                return Err(Interrupt::Lost {
                    service: self.service_of(Role::Modeler),
                    role: Role::Modeler,
                    why: format!("the planner does not have model {}", self.work.model_id),
                });
            }
            self.check_ok("planner", &reply.status)?;
            self.work.planner_generation = generation;
            return Ok(reply);
        }
    }

    fn current_face(&self) -> u32 {
        self.work.order[self.job.cursor().face_position as usize]
    }

    fn transition(&mut self) -> StepResult<Event> {
        let face = self.current_face();
        let c = self.job.cursor();
        if !self.work.before.contains_key(&face) {
            println!(
                "  face {face} ({}/{}): scanning before sanding",
                c.face_position + 1,
                c.faces
            );
            self.go_to_scan_station(face)?;
            let (cloud_id, _) = self.capture(CloudPurpose::Inspect, 0, 1, face as i32)?;
            self.work.before.insert(face, cloud_id);
        }
        println!("  face {face}: attempt {} of {}", c.attempt, c.max_attempts);
        self.bias_sensor_if_restarted()?;
        let reply = self.planner_call(PlannerOp::Segments, face as i32)?;
        if reply.segment_count != 4 {
            return Err(Interrupt::Fatal(format!(
                "the planner published {} segments for face {face}, not 4",
                reply.segment_count
            )));
        }
        self.work.segments = (0..4).map(|k| reply.first_segment_id + k).collect();
        self.execute_segment(0)?;
        Ok(Event::SegmentDone)
    }

    fn sand(&mut self) -> StepResult<Event> {
        let reply = self.execute_segment(2)?;
        let c = self.job.cursor();
        let face = self.current_face();
        println!(
            "    sanded: {:.2} ± {:.2} N (RMS error {:.2} N) for {:.1} s",
            reply.contact_force_mean_n,
            reply.contact_force_std_n,
            reply.force_rms_error_n,
            reply.duration_s
        );
        self.record(Record::Sanded {
            object: c.object,
            face,
            attempt: c.attempt,
            force_mean_n: reply.contact_force_mean_n,
            force_std_n: reply.contact_force_std_n,
            force_rms_error_n: reply.force_rms_error_n,
            duration_s: reply.duration_s,
        })?;
        Ok(Event::SegmentDone)
    }

    fn inspect(&mut self) -> StepResult<Event> {
        let face = self.current_face();
        let c = self.job.cursor();
        self.go_to_scan_station(face)?;
        let (after, _) = self.capture(CloudPurpose::Inspect, 0, 1, face as i32)?;
        let before = self.work.before.get(&face).copied().unwrap_or(0);
        let request_id = self.request_id();
        let q = self.config.quality;
        let request = InspectorRequest {
            request_id,
            model_id: self.work.model_id,
            before_cloud_id: before,
            after_cloud_id: after,
            max_overexposed_fraction: q.max_overexposed_fraction,
            min_displacement_m: q.min_displacement_mm * 1e-3,
            face_id: face,
            attempt: c.attempt,
        };
        let reply = self.call(
            Role::Inspector,
            &Rc::clone(&self.inspector),
            request,
            Duration::from_secs(60),
        )?;
        self.check_ok("inspector", &reply.status)?;
        let result = reply.result;
        let passed = result.verdict() == Some(Verdict::Pass);
        let reasons = describe_reasons(result.fail_reasons);
        println!(
            "    inspected: {} (displacement {:+.3} mm, overexposed {:.1} %){}",
            if passed { "passed" } else { "failed" },
            result.displacement_m * 1e3,
            result.overexposed_fraction * 100.0,
            if reasons.is_empty() { String::new() } else { format!(": {reasons}") }
        );
        self.record(Record::Inspected {
            object: c.object,
            face,
            attempt: c.attempt,
            passed,
            displacement_mm: result.displacement_m * 1e3,
            overexposed_fraction: result.overexposed_fraction,
            reasons,
        })?;
        match self.job.face_end(passed) {
            FaceEnd::Passed | FaceEnd::Rework => {
                self.record(Record::FaceDone {
                    object: c.object,
                    face,
                    attempts: c.attempt,
                    passed,
                })?;
            }
            FaceEnd::Again => {}
        }
        Ok(Event::Inspected { passed })
    }

    fn object_done(&mut self) -> StepResult<Event> {
        let object = self.job.cursor().object;
        self.observe_cell_time();
        let wall_s = self.work.started_wall.map_or(0.0, |t| t.elapsed().as_secs_f64());
        let cell_s = self.work.cell_s;
        self.record(Record::ObjectDone { object, cell_s, wall_s })?;
        println!("object {} done: {cell_s:.1} s cell time, {wall_s:.1} s wall time", object + 1);
        self.work = ObjectWork::default();
        if object + 1 >= self.job.cursor().objects {
            self.record(Record::BatchEnded { how: "done".into(), reason: String::new() })?;
        }
        Ok(Event::NextObject)
    }

    /// In a safe stop: wait for every service, clear the controller's stop, release the drives.
    fn recover(&mut self) -> StepResult<()> {
        self.wait_all_ready()?;
        self.wait_contact_released()?;
        self.controller_reset()?;
        self.device(Role::Robot, DeviceOp::Release, 0)?;
        println!("recovered: going on from {}", self.job.resume_state().map_or("?", |s| s.name()));
        Ok(())
    }

    /// Waits (at most 10 s) until the force sensor reads less than the contact threshold: the
    /// braked drives back the object off the belt; a controller reset before that would stop
    /// again on the same force.
    fn wait_contact_released(&mut self) -> StepResult<()> {
        const RELEASED_N: f64 = 10.0;
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let force = match self.wrenches.latest() {
                Ok(Some(w)) => {
                    (w.force[0].powi(2) + w.force[1].powi(2) + w.force[2].powi(2)).sqrt()
                }
                _ => 0.0,
            };
            if force < RELEASED_N {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(Interrupt::Fatal(format!(
                    "the force sensor still reads {force:.1} N 10 s after the safe stop: the \
                     object does not leave the belt; free it by hand and reset"
                )));
            }
            self.pause_slice()?;
        }
    }

    // -----------------------------------------------------------------------------------------
    // Motion

    fn move_to_scan_view(&mut self, view: usize) -> StepResult<()> {
        let target = sandcell_cell::CellGeometry::default().scan_views(sandcell_cell::SCAN_TURNS)
            [view.min(sandcell_cell::SCAN_TURNS)];
        let q = self.measured_q()?;
        let distance = q.iter().zip(&target).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        if distance < 1e-4 {
            return Ok(());
        }
        let reply = self.planner_call(PlannerOp::ScanView, view as i32)?;
        for k in 0..u64::from(reply.segment_count) {
            self.execute(reply.first_segment_id + k)?;
        }
        Ok(())
    }

    fn go_to_scan_station(&mut self, face: u32) -> StepResult<()> {
        let reply = self.planner_call(PlannerOp::ToScanStation, face as i32)?;
        for k in 0..u64::from(reply.segment_count) {
            self.execute(reply.first_segment_id + k)?;
        }
        Ok(())
    }

    /// A planner request from the measured pose; re-plans first if the planner restarted
    /// since the plan was made (it lost the plan), also when the restart is noticed only by
    /// the new planner's answer (it died between the plan and this request).
    fn planner_call(&mut self, op: PlannerOp, face_id: i32) -> StepResult<PlannerReply> {
        let needs_plan = !matches!(op, PlannerOp::ScanView | PlannerOp::Plan);
        let mut replanned = false;
        loop {
            if needs_plan && self.generation(Role::Planner) != self.work.planner_generation {
                println!("  the planner restarted: planning again");
                self.plan_model()?;
                replanned = true;
            }
            let q = self.measured_q()?;
            let request_id = self.request_id();
            let request = PlannerRequest {
                request_id,
                model_id: if needs_plan { self.work.model_id } else { 0 },
                q_start: q,
                op: op.code(),
                face_id,
            };
            let reply = self.call(
                Role::Planner,
                &Rc::clone(&self.planner),
                request,
                Duration::from_secs(120),
            )?;
            let lost_plan = needs_plan
                && reply.status.code() == Some(ReplyCode::OutOfOrder)
                && self.generation(Role::Planner) != self.work.planner_generation;
            if lost_plan && !replanned {
                continue;
            }
            self.check_ok("planner", &reply.status)?;
            return Ok(reply);
        }
    }

    fn execute_segment(&mut self, k: usize) -> StepResult<ControllerReply> {
        let Some(&segment) = self.work.segments.get(k) else {
            return Err(Interrupt::Fatal(format!("segment {k} of the face was not planned")));
        };
        self.execute(segment)
    }

    /// Executes one published segment to its end.
    fn execute(&mut self, segment_id: u64) -> StepResult<ControllerReply> {
        let request_id = self.request_id();
        let request = ControllerRequest {
            request_id,
            segment_id,
            op: ControllerOp::Execute.code(),
            reserved: 0,
        };
        let client = Rc::clone(&self.controller);
        let (pending, generation) =
            self.send(Role::Controller, &client, request, Duration::from_secs(10))?;
        let accepted =
            self.wait(Role::Controller, generation, &client, &pending, Duration::from_secs(10))?;
        if !accepted.status.is_ok() && accepted.safety_flags != 0 {
            // Stopped again since the reset (the cause is not gone): a safe stop, counted.
            return Err(Interrupt::SafeStopped(format!(
                "the controller refused segment {segment_id}, it is in a safe stop: {}",
                safety_flags::describe(accepted.safety_flags)
            )));
        }
        self.check_ok("controller", &accepted.status)?;
        let done =
            self.wait(Role::Controller, generation, &client, &pending, Duration::from_secs(3600))?;
        match SegmentOutcome::from_code(done.outcome) {
            Some(SegmentOutcome::Completed) => {
                self.check_ok("controller", &done.status)?;
                Ok(done)
            }
            Some(SegmentOutcome::SafeStopped) => Err(Interrupt::SafeStopped(format!(
                "the controller stopped segment {segment_id}: {}",
                safety_flags::describe(done.safety_flags)
            ))),
            other => Err(Interrupt::Fatal(format!(
                "segment {segment_id} ended {:?}",
                other.map(|o| o.name())
            ))),
        }
    }

    fn capture(
        &mut self,
        purpose: CloudPurpose,
        view: u32,
        views: u32,
        face: i32,
    ) -> StepResult<(u64, u64)> {
        let request_id = self.request_id();
        let request = ScannerRequest {
            request_id,
            scan_set_id: self.scan_set_id(),
            op: ScannerOp::Capture.code(),
            purpose: purpose.code(),
            view_index: view,
            view_count: views,
            face_id: face,
            reserved: 0,
        };
        let reply =
            self.call(Role::Scanner, &Rc::clone(&self.scanner), request, Duration::from_secs(60))?;
        self.check_ok("scanner", &reply.status)?;
        Ok((reply.cloud_id, reply.point_count))
    }

    fn device(&mut self, role: Role, op: DeviceOp, arg: u32) -> StepResult<()> {
        let request_id = self.request_id();
        let client = match role {
            Role::Sensor => Rc::clone(&self.sensor),
            _ => Rc::clone(&self.robot),
        };
        let reply = self.call(
            role,
            &client,
            DeviceRequest { request_id, op: op.code(), arg },
            Duration::from_secs(10),
        )?;
        self.check_ok(&self.service_of(role), &reply.status)
    }

    fn bias_sensor(&mut self) -> StepResult<()> {
        let generation = self.generation(Role::Sensor);
        self.device(Role::Sensor, DeviceOp::Bias, 0)?;
        self.biased_generation = generation;
        Ok(())
    }

    fn bias_sensor_if_restarted(&mut self) -> StepResult<()> {
        if self.generation(Role::Sensor) != self.biased_generation {
            println!("  the force sensor restarted: biasing it again");
            self.bias_sensor()?;
        }
        Ok(())
    }

    fn controller_reset(&mut self) -> StepResult<()> {
        let request_id = self.request_id();
        let request = ControllerRequest {
            request_id,
            segment_id: 0,
            op: ControllerOp::Reset.code(),
            reserved: 0,
        };
        let reply = self.call(
            Role::Controller,
            &Rc::clone(&self.controller),
            request,
            Duration::from_secs(10),
        )?;
        self.check_ok("controller", &reply.status)
    }

    /// Best effort: the controller holds (used before a fault, an abort, a shutdown).
    fn hold_robot(&mut self) {
        let request_id = self.request_id();
        let request = ControllerRequest {
            request_id,
            segment_id: 0,
            op: ControllerOp::Hold.code(),
            reserved: 0,
        };
        if let Ok(pending) = self.controller.request(request) {
            let _ = self.controller.wait_reply(&pending, Duration::from_millis(500));
        }
    }

    /// Best effort: the drives brake (a safe stop).
    fn brake_robot(&mut self) {
        let request_id = self.request_id();
        let request = DeviceRequest { request_id, op: DeviceOp::Brake.code(), arg: 0 };
        if let Ok(pending) = self.robot.request(request) {
            let _ = self.robot.wait_reply(&pending, Duration::from_millis(500));
        }
    }

    fn measured_q(&mut self) -> StepResult<[f64; 4]> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Ok(Some(state)) = self.joints.latest() {
                self.last_joint = Some(state);
                return Ok(state.q);
            }
            if let Some(state) = self.last_joint
                && self.config.clock == Clock::Lockstep
            {
                // Lockstep: the simulator publishes only when commanded; the last is current.
                return Ok(state.q);
            }
            if Instant::now() > deadline {
                return Err(Interrupt::Lost {
                    service: self.service_of(Role::Robot),
                    role: Role::Robot,
                    why: "no joint state for 10 s".to_owned(),
                });
            }
            self.pause_slice()?;
        }
    }

    /// Adds the cell time passed since the last look to the object's.
    fn observe_cell_time(&mut self) {
        if let Ok(Some(state)) = self.joints.latest() {
            self.last_joint = Some(state);
        }
        if let Some(state) = self.last_joint {
            let now = state.stamp.cell_time_ns;
            if let Some(last) = self.last_cell_ns
                && now > last
            {
                self.work.cell_s += (now - last) as f64 * 1e-9;
            }
            self.last_cell_ns = Some(now);
        }
    }

    // -----------------------------------------------------------------------------------------
    // Requests

    fn generation(&self, role: Role) -> u64 {
        self.manager.status(&self.service_of(role)).map_or(0, |s| s.generation)
    }

    // -----------------------------------------------------------------------------------------
    // Waiting: every wait runs in slices, and between them the job looks after the cell.

    /// Sends `request` to the service of `role` once it is ready, and waits for its reply.
    fn call<Req, Rep>(
        &mut self,
        role: Role,
        client: &Client<Req, Rep>,
        request: Req,
        timeout: Duration,
    ) -> StepResult<Rep>
    where
        Req: Debug + Copy + ZeroCopySend + 'static,
        Rep: Debug + Copy + ZeroCopySend + 'static,
    {
        let (pending, generation) = self.send(role, client, request, timeout)?;
        self.wait(role, generation, client, &pending, timeout)
    }

    /// Sends `request` once the service of `role` is ready, again until a server takes it;
    /// the request and the generation of the service that took it.
    fn send<Req, Rep>(
        &mut self,
        role: Role,
        client: &Client<Req, Rep>,
        request: Req,
        timeout: Duration,
    ) -> StepResult<(Pending<Req, Rep>, u64)>
    where
        Req: Debug + Copy + ZeroCopySend + 'static,
        Rep: Debug + Copy + ZeroCopySend + 'static,
    {
        self.wait_ready(role)?;
        let generation = self.generation(role);
        let deadline = Instant::now() + timeout;
        loop {
            let pending = client.request(request).map_err(|e| self.lost(role, &e.to_string()))?;
            if pending.reached_a_server() {
                return Ok((pending, generation));
            }
            if Instant::now() > deadline {
                return Err(
                    self.lost(role, &format!("no server took the request within {timeout:?}"))
                );
            }
            self.pause_slice()?;
        }
    }

    fn wait<Req, Rep>(
        &mut self,
        role: Role,
        generation: u64,
        client: &Client<Req, Rep>,
        pending: &Pending<Req, Rep>,
        timeout: Duration,
    ) -> StepResult<Rep>
    where
        Req: Debug + Copy + ZeroCopySend + 'static,
        Rep: Debug + Copy + ZeroCopySend + 'static,
    {
        let deadline = Instant::now() + timeout;
        loop {
            match client.wait_reply(pending, SLICE) {
                Ok(reply) => return Ok(reply),
                Err(CallError::Timeout { .. }) => {}
                Err(error) => return Err(self.lost(role, &error.to_string())),
            }
            if self.generation(role) != generation {
                return Err(self.lost(role, "it restarted before it replied"));
            }
            self.between()?;
            if Instant::now() > deadline {
                return Err(self.lost(role, &format!("no reply within {timeout:?}")));
            }
        }
    }

    fn lost(&self, role: Role, why: &str) -> Interrupt {
        Interrupt::Lost { service: self.service_of(role), role, why: why.to_owned() }
    }

    /// Waits until the service of `role` is ready.
    fn wait_ready(&mut self, role: Role) -> StepResult<()> {
        let name = self.service_of(role);
        loop {
            match self.manager.status(&name) {
                None => return Err(Interrupt::Fatal(format!("the cell has no service {name:?}"))),
                Some(s) if matches!(s.health, Health::Healthy | Health::Degraded) => return Ok(()),
                Some(s) if s.health == Health::Failed => {
                    return Err(Interrupt::Fatal(format!("{name} failed: {}", s.reason)));
                }
                Some(_) => self.pause_slice()?,
            }
        }
    }

    /// Waits until every service is ready.
    fn wait_all_ready(&mut self) -> StepResult<()> {
        let mut announced = false;
        loop {
            let statuses = self.manager.statuses();
            if let Some(failed) = statuses.iter().find(|s| s.health == Health::Failed) {
                return Err(Interrupt::Fatal(format!("{} failed: {}", failed.name, failed.reason)));
            }
            let ready = |s: &&crate::process::ServiceStatus| {
                !s.enabled || matches!(s.health, Health::Healthy | Health::Degraded)
            };
            if statuses.iter().all(|s| ready(&s)) {
                if announced {
                    println!("every service is ready");
                }
                return Ok(());
            }
            if !announced {
                announced = true;
                let waiting: Vec<&str> =
                    statuses.iter().filter(|s| !ready(s)).map(|s| s.name.as_str()).collect();
                println!("waiting for {} to be ready", waiting.join(", "));
            }
            self.pause_slice()?;
        }
    }

    /// One slice of idling: sleeps until a command arrives or the slice ends, then looks after
    /// the cell.
    fn pause_slice(&mut self) -> StepResult<()> {
        if let Err(error) = self.commands.wait(SLICE) {
            tracing::warn!(%error, "supervisor command wait failed");
            std::thread::sleep(SLICE);
        }
        self.between()
    }

    /// Between two slices of a wait: shutdown, operator commands, failed services, the cell
    /// state.
    fn between(&mut self) -> StepResult<()> {
        if self.shutdown.load(Ordering::Relaxed) {
            return Err(Interrupt::Shutdown);
        }
        self.serve_commands();
        for event in self.manager.events() {
            match event {
                ProcessEvent::Exited { service, status, failure: true } => {
                    println!("  {service} ended: {status}");
                }
                ProcessEvent::Stopping { service, reason } => {
                    println!("  stopping {service}: {reason}")
                }
                ProcessEvent::RestartScheduled { service, after, in_window } => println!(
                    "  restarting {service} in {} ms (restart {in_window} in the window)",
                    after.as_millis()
                ),
                ProcessEvent::GaveUp { service, reason } => {
                    println!("  {service} given up: {reason}")
                }
                ProcessEvent::Cleaned { service, nodes } => {
                    println!("  removed what {} dead node(s) left ({service})", nodes.len())
                }
                _ => {}
            }
        }
        self.publish_state(false);
        if self.abort_pending {
            return Err(Interrupt::Aborted);
        }
        let state = self.job.state();
        for status in self.manager.statuses() {
            if status.health == Health::Failed {
                return Err(Interrupt::Fatal(format!("{} failed: {}", status.name, status.reason)));
            }
            // The generation that failed: the current one while it is dead or hung, the one
            // before if it was restarted between two looks. Each failure is acted on once.
            let seen = self.seen_generation.insert(status.name.clone(), status.generation);
            let failed = if matches!(status.health, Health::Dead | Health::Hung) {
                status.generation
            } else {
                match seen {
                    Some(g) if g != status.generation && g > 0 => g,
                    _ => continue,
                }
            };
            if self.handled_failure.insert(status.name.clone(), failed) == Some(failed) {
                continue;
            }
            let Some(role) = self.roles_of(&status.name).first().copied() else { continue };
            let why = if status.reason.is_empty() {
                format!("is {}", status.health.name())
            } else {
                format!("is {}: {}", status.health.name(), status.reason)
            };
            if recovery(state, role) != Recovery::Continue {
                return Err(Interrupt::Lost { service: status.name.clone(), role, why });
            }
            println!("  {} {why}; the job goes on ({})", status.name, state.name());
            self.record_incident(&status.name, &format!("{why}; recovery: Continue"))?;
        }
        Ok(())
    }

    fn publish_state(&mut self, force: bool) {
        let due = self.last_published.as_ref().is_none_or(|(at, _)| at.elapsed() >= STATE_PERIOD);
        if !(force || due) {
            return;
        }
        let c = self.job.cursor();
        let face_state = matches!(
            self.job.state(),
            State::Transition
                | State::Approach
                | State::Sanding
                | State::Retract
                | State::Inspecting
        );
        let mut state = CellState {
            state: self.job.state().code(),
            view_index: c.view,
            view_count: c.views,
            object_index: c.object,
            object_count: c.objects,
            face_id: if face_state {
                self.work.order.get(c.face_position as usize).map_or(-1, |f| *f as i32)
            } else {
                -1
            },
            face_position: c.face_position,
            face_count: c.faces,
            attempt: c.attempt,
            fault: MessageText::new(self.job.reason()),
            ..CellState::default()
        };
        let statuses = self.manager.statuses();
        state.service_count = statuses.len().min(MAX_SERVICES) as u32;
        for (slot, s) in state.services.iter_mut().zip(&statuses) {
            *slot = ServiceHealth {
                name: ShortText::new(&s.name),
                heartbeat_age_ms: s
                    .heartbeat_age
                    .map_or(u32::MAX, |a| a.as_millis().min(u128::from(u32::MAX - 1)) as u32),
                pid: s.pid,
                health: s.health.code(),
                restarts: s.restarts,
            };
        }
        if let Err(error) = self.states.send(state) {
            tracing::warn!(%error, "cell state not published");
        }
        self.last_published = Some((Instant::now(), state));
    }

    fn serve_commands(&mut self) {
        loop {
            let request = match self.commands.receive() {
                Ok(Some(request)) => request,
                Ok(None) => return,
                Err(error) => {
                    tracing::warn!(%error, "supervisor command receive failed");
                    return;
                }
            };
            let asked = *request.payload();
            let status = match self.command(&asked) {
                Ok(message) => {
                    println!("operator: {message}");
                    ReplyStatus { message: MessageText::new(&message), ..ReplyStatus::ok() }
                }
                Err((code, message)) => ReplyStatus::error(code, &message),
            };
            let reply = SupervisorReply {
                request_id: asked.request_id,
                state: self.job.state().code(),
                status,
                reserved: 0,
            };
            if let Err(error) = self.commands.reply(&request, reply) {
                tracing::warn!(%error, "supervisor reply not sent");
            }
        }
    }

    fn command(&mut self, asked: &SupervisorRequest) -> Result<String, (ReplyCode, String)> {
        let state = self.job.state();
        let out_of_order = |m: String| Err((ReplyCode::OutOfOrder, m));
        match SupervisorOp::from_code(asked.op) {
            Some(SupervisorOp::Pause) if crate::machine::is_working(state) => {
                self.pause_pending = true;
                Ok(format!("pausing after the current step ({})", state.name()))
            }
            Some(SupervisorOp::Pause) => {
                out_of_order(format!("nothing to pause in state {}", state.name()))
            }
            Some(SupervisorOp::Resume) if state == State::Paused => {
                let to =
                    self.apply(Event::Resume).map_err(|e| (ReplyCode::Failed, e.to_string()))?;
                Ok(format!("resumed at {}", to.name()))
            }
            Some(SupervisorOp::Resume) => {
                out_of_order(format!("not paused (state {})", state.name()))
            }
            Some(SupervisorOp::Abort) if self.job.is_finished() => {
                out_of_order(format!("the batch has ended ({})", state.name()))
            }
            Some(SupervisorOp::Abort) => {
                self.abort_pending = true;
                Ok(format!("aborting in state {}", state.name()))
            }
            Some(SupervisorOp::Swap) => {
                let device = Device::from_code(asked.device).ok_or((
                    ReplyCode::InvalidRequest,
                    format!("unknown device code {}: use robot, sensor or scanner", asked.device),
                ))?;
                let name = asked.backend.as_str();
                let backend = Backend::from_name(name).ok_or((
                    ReplyCode::InvalidRequest,
                    format!("unknown backend {name:?}: use sim, netft or files"),
                ))?;
                swap_allowed(state, self.job.resume_state())
                    .map_err(|m| (ReplyCode::OutOfOrder, m))?;
                self.swap(device, backend)
            }
            None => Err((
                ReplyCode::InvalidRequest,
                format!("unknown supervisor operation code {}", asked.op),
            )),
        }
    }

    /// The backend serving `device` now.
    fn backend_of(&self, device: Device) -> Backend {
        match device {
            Device::Robot => self.config.devices.robot.backend,
            Device::Sensor => self.config.devices.sensor.backend,
            Device::Scanner => self.config.devices.scanner.backend,
        }
    }

    /// Serves `device` by `backend` from now on (until the supervisor stops): the old driver
    /// stopped, the simulator told what it serves, the new driver started and ready. A swap
    /// that fails half-way is undone. Runs between two steps, never in contact (checked by
    /// the caller).
    fn swap(&mut self, device: Device, backend: Backend) -> Result<String, (ReplyCode, String)> {
        let failed = |m: String| (ReplyCode::Failed, m);
        let current = self.backend_of(device);
        if backend == current {
            return Ok(format!("the {} is served by {} already", device.name(), backend.name()));
        }
        let hardware = match device {
            Device::Robot => None,
            Device::Sensor => Some(Backend::Netft),
            Device::Scanner => Some(Backend::Files),
        };
        if backend != Backend::Sim && Some(backend) != hardware {
            let other = hardware.map_or(String::new(), |b| format!(" or {}", b.name()));
            return Err((
                ReplyCode::InvalidRequest,
                format!("{} cannot serve the {}: use sim{other}", backend.name(), device.name()),
            ));
        }
        if backend == Backend::Netft && self.config.clock == Clock::Lockstep {
            return Err(failed(
                "a Net F/T streams in real time: run the cell with clock = \"realtime\" to swap to it"
                    .into(),
            ));
        }
        let Some(sim) = self.config.service_with_role("sim").map(str::to_owned) else {
            return Err(failed("the cell has no simulator to hand the device to or from".into()));
        };
        let driver_of = |b: Backend| self.config.service_with_role(b.driver()).map(str::to_owned);
        let new_driver = match backend {
            Backend::Sim => None,
            _ => Some(driver_of(backend).ok_or_else(|| {
                failed(format!(
                    "no service runs the {} driver: add [services.{}] with builtin = \"{}\" to \
                     the cell config (it waits until a swap needs it)",
                    backend.name(),
                    device.name(),
                    backend.driver()
                ))
            })?),
        };
        if backend != Backend::Sim {
            let config = match device {
                Device::Sensor => &self.config.devices.sensor,
                _ => &self.config.devices.scanner,
            };
            self.config.device_settings(device.name(), config, backend).map_err(|m| {
                failed(format!("devices.{}.{}: {m}", device.name(), backend.name()))
            })?;
        }
        let old_driver = match current {
            Backend::Sim => None,
            _ => driver_of(current),
        };
        let sim_mask = |sensor: Backend, scanner: Backend| {
            let mut mask = 0;
            if sensor == Backend::Sim {
                mask |= served_devices::SENSOR;
            }
            if scanner == Backend::Sim {
                mask |= served_devices::SCANNER;
            }
            mask
        };
        let (mut sensor, mut scanner) =
            (self.config.devices.sensor.backend, self.config.devices.scanner.backend);
        let old_mask = sim_mask(sensor, scanner);
        match device {
            Device::Sensor => sensor = backend,
            _ => scanner = backend,
        }
        let new_mask = sim_mask(sensor, scanner);

        println!("  swapping the {}: {} → {}", device.name(), current.name(), backend.name());
        if let Some(old) = &old_driver {
            self.manager
                .disable(old, &format!("the {} is swapped to {}", device.name(), backend.name()));
            self.wait_process(old, Duration::from_secs(30), |s| s.pid == 0)
                .map_err(|m| failed(format!("{old} did not stop: {m}")))?;
        }
        self.sim_serves(&sim, new_mask).map_err(failed)?;
        if let Some(new) = &new_driver {
            self.manager.enable(new);
            let ready = self.wait_process(new, Duration::from_secs(30), |s| {
                matches!(s.health, Health::Healthy | Health::Degraded)
            });
            if let Err(why) = ready {
                self.manager.disable(new, "its swap failed");
                let _ = self.wait_process(new, Duration::from_secs(30), |s| s.pid == 0);
                let undone = self.sim_serves(&sim, old_mask);
                if let Some(old) = &old_driver {
                    self.manager.enable(old);
                }
                return Err(failed(format!(
                    "{new} did not become ready ({why}); the {} stays on {}{}",
                    device.name(),
                    current.name(),
                    undone.err().map_or(String::new(), |e| format!(" (undoing: {e})"))
                )));
            }
            if let Some(status) = self.manager.status(new) {
                // Its start is the swap, not a failure to recover from.
                self.seen_generation.insert(new.clone(), status.generation);
                self.handled_failure.insert(new.clone(), status.generation);
            }
        }
        match device {
            Device::Sensor => {
                self.config.devices.sensor.backend = backend;
                // Another sensor: its bias is taken again before the next contact.
                self.biased_generation = 0;
            }
            _ => self.config.devices.scanner.backend = backend,
        }
        let what = format!(
            "the {} is served by {} instead of {} (a run-time swap; the cell config is unchanged)",
            device.name(),
            backend.name(),
            current.name()
        );
        let service = new_driver.unwrap_or(sim);
        self.incident(&service, &what).map_err(|e| failed(e.to_string()))?;
        Ok(format!("the {} is now served by {}", device.name(), backend.name()))
    }

    /// Tells the simulator which devices besides the robot it serves, now and after a restart.
    fn sim_serves(&mut self, sim: &str, mask: u32) -> Result<(), String> {
        let mut devices = vec!["robot"];
        if mask & served_devices::SENSOR != 0 {
            devices.push("sensor");
        }
        if mask & served_devices::SCANNER != 0 {
            devices.push("scanner");
        }
        self.manager.set_arg(sim, "--serve", &devices.join(","));
        let request_id = self.request_id();
        let request = DeviceRequest { request_id, op: DeviceOp::Serve.code(), arg: mask };
        let reply = self
            .robot
            .call(request, Duration::from_secs(10))
            .map_err(|e| format!("the simulator did not answer: {e}"))?;
        if reply.status.is_ok() {
            Ok(())
        } else {
            Err(format!("the simulator refused: {}", reply.status.message.as_str()))
        }
    }

    /// Waits until a service's status satisfies `done`, publishing the cell state meanwhile.
    fn wait_process(
        &mut self,
        service: &str,
        timeout: Duration,
        done: impl Fn(&crate::process::ServiceStatus) -> bool,
    ) -> Result<(), String> {
        let deadline = Instant::now() + timeout;
        loop {
            let status = self
                .manager
                .status(service)
                .ok_or_else(|| format!("no service {service} in the cell"))?;
            if done(&status) {
                return Ok(());
            }
            if status.health == Health::Failed {
                return Err(status.reason);
            }
            if Instant::now() > deadline {
                return Err(format!("still {} after {timeout:?}", status.health.name()));
            }
            self.publish_state(false);
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn check_ok(&self, service: &str, status: &ReplyStatus) -> StepResult<()> {
        if status.is_ok() {
            Ok(())
        } else {
            Err(Interrupt::Refused {
                service: service.to_owned(),
                status: format!(
                    "{}: {}",
                    status.code().map_or("unknown", |c| c.name()),
                    status.message.as_str()
                ),
            })
        }
    }
}

fn describe_reasons(bits: u32) -> String {
    let mut out = Vec::new();
    if bits & fail_reasons::OVEREXPOSED != 0 {
        out.push("coat left (overexposed)");
    }
    if bits & fail_reasons::NOT_MOVED != 0 {
        out.push("surface not moved enough");
    }
    if bits & fail_reasons::LOW_COVERAGE != 0 {
        out.push("too little of the face seen");
    }
    out.join(", ")
}

/// Whether a device may be swapped in `state` (`resume`: where a paused job goes on); the
/// refusal says why and what to do.
pub fn swap_allowed(state: State, resume: Option<State>) -> Result<(), String> {
    if in_contact(state) || (state == State::Paused && resume.is_some_and(in_contact)) {
        return Err(format!(
            "the robot is at or in contact with the belt (state {}): swap a device when it is \
             not, for example while paused at the scan station",
            if state == State::Paused {
                resume.map_or("paused", |s| s.name())
            } else {
                state.name()
            }
        ));
    }
    if robot_moves(state) {
        return Err(format!("the robot is moving (state {}): pause first", state.name()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_swap_is_refused_in_contact_and_while_moving_and_allowed_at_rest() {
        for state in State::ALL {
            let verdict = swap_allowed(*state, None);
            if in_contact(*state) {
                assert!(verdict.unwrap_err().contains("contact"), "{state:?}");
            } else if robot_moves(*state) {
                assert!(verdict.unwrap_err().contains("pause first"), "{state:?}");
            } else {
                assert!(verdict.is_ok(), "{state:?}");
            }
        }
        assert!(swap_allowed(State::Paused, Some(State::Sanding)).unwrap_err().contains("sanding"));
        assert!(swap_allowed(State::Paused, Some(State::Inspecting)).is_ok());
    }
}
