//! The job driver: the state machine's steps carried out by requests to the services, with
//! failure detection and recovery, the journal, the cell state and the operator's commands.
//!
//! One concern a file, all on one [`Cell`]:
//! - this file: the batch loop, the state machine's events, what an interruption leads to;
//! - [`steps`]: what the cell does in each state (home, scan, model, plan, per face the
//!   transition, sanding, inspection, object done, recovery from a safe stop);
//! - [`calls`]: how it asks the services: requests sent once a service is ready, replies
//!   waited for in short slices, and between the slices the watch on every service (a death,
//!   a hang or a restart loses the request, and the job recovers as
//!   [`crate::machine::recovery`] says);
//! - [`operator`]: what an operator sees and may do: the cell state, the commands, the
//!   device swap;
//! - [`devices`]: the machine's own devices (the gripper at the dock, the back plate, the
//!   belt) and the safety circuit watched between the slices of every wait ([`safety`]: what
//!   a safety stop is).
//!
//! What the user reads is not made here: the job emits [`report::Event`]s to the reporter.

mod calls;
mod devices;
mod operator;
mod safety;
mod steps;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use sandcell_ipc::msg::safety_flags;
use sandcell_ipc::msg::{
    BeltRequest, BeltState, CellState, ControllerReply, ControllerRequest, DeviceReply,
    DeviceRequest, InspectorReply, InspectorRequest, IoRequest, IoState, JobState as State,
    JointState, ModelerReply, ModelerRequest, ObjectModel, PlannerReply, PlannerRequest,
    ScannerReply, ScannerRequest, SupervisorReply, SupervisorRequest, WrenchSample,
};
use sandcell_ipc::port::{CellNode, Client, Receiver, Sender, Server};
use sandcell_ipc::services::{
    BELT_COMMAND, BELT_STATE, CELL_STATE, CONTROLLER_COMMAND, INSPECTOR_COMMAND, IO_COMMAND,
    IO_STATE, JOINT_STATE, MODELER_COMMAND, OBJECT_MODEL, PLANNER_COMMAND, ROBOT_COMMAND,
    SCANNER_COMMAND, SENSOR_COMMAND, SUPERVISOR_COMMAND, WRENCH,
};

use crate::config::{CellConfig, CellDigest};
use crate::journal::{Journal, Record};
use crate::machine::{Event, Job, Recovery, Role, recovery, robot_moves};
use crate::process::{LoopTiming, ProcessManager};
use crate::report::{self, FaceRef, Reporter};
use crate::wall::now_unix_s;

/// Safe stops in a row (on a face: before its inspection) before the cell faults.
const MAX_SAFE_STOPS_IN_A_ROW: u32 = 3;
/// How often the cell state is published while nothing changes.
const STATE_PERIOD: Duration = Duration::from_millis(500);
/// Slice of every wait.
const SLICE: Duration = Duration::from_millis(20);

/// Why a step did not finish.
#[derive(Debug)]
enum Interrupt {
    /// A service died, hung or restarted while the step needed it; `failed` is the
    /// generation of its process that failed, if the loss is a failure of the process.
    Lost { service: String, role: Role, why: String, failed: Option<u64> },
    /// A service's restart budget is used up, or something else the job cannot recover from.
    Fatal(String),
    /// The robot was stopped by the controller's safety checks: why, and the controller's
    /// `safety_flags`.
    SafeStopped { why: String, flags: u32 },
    /// A service refused or failed the request; the message says why.
    Refused { service: String, status: String },
    /// The operator aborted the batch.
    Aborted,
    /// SIGTERM/SIGINT: stop, keep the journal for a resume.
    Shutdown,
    /// The part in the gripper is not the one the journal was sanding; the message says so.
    WrongPart(String),
    /// The safety circuit stops the cell (emergency stop, door opened at work, air lost).
    Safety(safety::SafetyCause),
    /// What the step waits for did not come (a part at the dock, the gripper, the belt), or
    /// the door opened at rest: the job pauses with the reason and does the step again on
    /// `resume`.
    Held(String),
    /// The belt's converter faulted (its code) while the object touched the belt.
    BeltFault(u32),
    /// A step that needs the part found the gripper not holding it (a simulator restarted at
    /// power-on, a gripper opened by hand): a safe stop, then the part is taken again at the
    /// dock and scanned.
    PartLost(String),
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
    /// The cloud scanned after sanding, per face: (attempt, cloud).
    after: BTreeMap<u32, (u32, u64)>,
    /// Generation of the planner the plan is held by.
    planner_generation: u64,
    started_wall: Option<Instant>,
    cell_s: f64,
    /// Safe stops in a row (see [`MAX_SAFE_STOPS_IN_A_ROW`]).
    safe_stops: u32,
    /// Safe stops of the object that the host alone caused (see
    /// `batch.host-stalls-per-object`).
    host_stalls: u32,
    /// The object's model, for naming its faces.
    model: Option<Box<ObjectModel>>,
}

/// The cell as the job drives it: the process set, the service ports, the journal and the
/// reporter.
pub(crate) struct Cell {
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
    models: Receiver<ObjectModel>,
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
    /// Records of the batch not yet in the journal (its disk was full), oldest first.
    journal_backlog: Vec<Record>,
    /// Why the journal cannot be written now; the job pauses at its next step while it is set.
    journal_blocked: Option<String>,
    /// Why the job paused for the part in the gripper (not the one the journal was sanding);
    /// the operator puts the right part back or takes this one as new.
    wrong_part: Option<String>,
    /// Generation of the sensor's service when it was last biased.
    biased_generation: u64,
    io: Rc<Client<IoRequest, DeviceReply>>,
    belt: Rc<Client<BeltRequest, DeviceReply>>,
    io_states: Receiver<IoState>,
    belt_states: Receiver<BeltState>,
    last_io: Option<IoState>,
    last_belt: Option<BeltState>,
    /// Buttons pressed since the current wait began, and since the safety watch's last look;
    /// safety inputs dropped since its last look.
    io_pressed: u32,
    watch_pressed: u32,
    io_dropped: u32,
    /// A safety stop under way.
    safety: Option<safety::SafetyLatch>,
    /// Why the job paused by itself (what a step waited for did not come).
    held: Option<String>,
    /// A converter fault met in contact, reset on recovery.
    belt_fault: Option<u32>,
    /// What the job waits for while a device's driver has no reply from it.
    device_waiting: Option<String>,
    /// Cell time the belt was told to run, until it is at speed.
    belt_started_ns: Option<u64>,
    /// A segment is being executed (the robot moves).
    moving: bool,
    reporter: Reporter,
}

impl Cell {
    pub(crate) fn new(
        config: &CellConfig,
        config_path: &Path,
        node: &CellNode,
        manager: ProcessManager,
        journal: Journal,
        shutdown: Arc<AtomicBool>,
        reporter: Reporter,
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
            models: OBJECT_MODEL.receiver(node, 2)?,
            last_joint: None,
            last_cell_ns: None,
            next_request: 1,
            work: ObjectWork::default(),
            seen_generation: BTreeMap::new(),
            handled_failure: BTreeMap::new(),
            last_published: None,
            pause_pending: false,
            abort_pending: false,
            journal_backlog: Vec::new(),
            journal_blocked: None,
            wrong_part: None,
            biased_generation: 0,
            io: Rc::new(IO_COMMAND.client(node)?),
            belt: Rc::new(BELT_COMMAND.client(node)?),
            io_states: IO_STATE.receiver(node, 512)?,
            belt_states: BELT_STATE.receiver(node, 16)?,
            last_io: None,
            last_belt: None,
            io_pressed: 0,
            watch_pressed: 0,
            io_dropped: 0,
            safety: None,
            held: None,
            belt_fault: None,
            device_waiting: None,
            belt_started_ns: None,
            moving: false,
            reporter,
        })
    }

    /// Pauses before the first step (commissioning: check or swap devices, then resume).
    pub(crate) fn pause_before_first_step(&mut self) {
        self.pause_pending = true;
    }

    /// Hands `event` to the reporter.
    fn emit(&mut self, event: report::Event) {
        self.reporter.emit(event);
    }

    /// `face` as the user sees it, named by the current model.
    fn face_ref(&self, face: u32) -> FaceRef {
        let direction = self
            .work
            .model
            .as_ref()
            .and_then(|m| m.face(face))
            .map_or_else(|| "?".to_owned(), |f| f.direction().to_string());
        FaceRef { id: face, direction }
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
            Role::Io => self.config.devices.io.backend.driver(),
            Role::Belt => self.config.devices.belt.backend.driver(),
        };
        self.roles.get(key).cloned().unwrap_or_else(|| key.to_owned())
    }

    /// The roles a service plays (the simulator plays the three devices it serves).
    fn roles_of(&self, service: &str) -> Vec<Role> {
        Role::ALL.into_iter().filter(|r| self.service_of(*r) == service).collect()
    }

    /// Journals `record`. One that cannot be written (a full disk) is kept, with every later
    /// one, in order, and the job pauses at its next step with the reason: the step goes on (what
    /// it did is known, only not yet on disk), and `resume` writes them first.
    fn record(&mut self, record: Record) {
        self.batch_records.push(record.clone());
        self.journal_backlog.push(record);
        self.flush_journal();
    }

    /// Writes the records not yet in the journal; true when none is left.
    fn flush_journal(&mut self) -> bool {
        while let Some(record) = self.journal_backlog.first() {
            if let Err(error) = self.journal.append(record) {
                let reason = format!(
                    "{error}: {} record(s) of the batch wait to be journalled; free space on its \
                     disk, then `sandcell cell resume`",
                    self.journal_backlog.len()
                );
                if self.journal_blocked.is_none() {
                    tracing::error!(%error, "the journal cannot be written: pausing");
                    self.emit(report::Event::JournalBlocked { reason: reason.clone() });
                    self.pause_pending = true;
                }
                self.journal_blocked = Some(reason);
                self.publish_state(true);
                return false;
            }
            self.journal_backlog.remove(0);
        }
        if self.journal_blocked.take().is_some() {
            tracing::info!("the journal is written again");
        }
        true
    }

    fn request_id(&mut self) -> u64 {
        self.next_request += 1;
        self.next_request
    }

    // -----------------------------------------------------------------------------------------
    // The batch

    /// Runs the batch: a new one begun in the cell of `digest`, or the journal's `resumed`.
    pub(crate) fn run_batch(
        &mut self,
        resumed: Option<Vec<Record>>,
        digest: CellDigest,
    ) -> anyhow::Result<State> {
        let objects = self.config.batch.objects;
        let views = sandcell_cell::SCAN_TURNS as u32 + 1;
        match resumed {
            Some(records) => {
                let progress = crate::journal::Progress { records: records.clone() };
                let object = progress.next_object(objects);
                self.batch_records = records;
                self.job =
                    Job::resumed_at(objects, views, self.config.quality.max_attempts, object);
                self.record(Record::Resumed { object, unix_s: now_unix_s() });
                self.emit(report::Event::BatchResumed { object });
            }
            None => {
                let config = self.config_path.display().to_string();
                self.record(Record::BatchStarted {
                    objects,
                    config,
                    unix_s: now_unix_s(),
                    digest: Some(digest),
                });
            }
        }
        if let Err(interrupt) = self.wait_all_ready() {
            return self.end_on(interrupt);
        }
        if self.job.cursor().object >= objects {
            self.finish("done", "");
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
                self.finish("aborted", "the operator aborted the batch");
                continue;
            }
            if self.pause_pending && crate::machine::is_working(state) {
                self.pause_pending = false;
                self.apply(Event::Pause)?;
                self.emit(report::Event::Paused { before: state.name().to_owned() });
                continue;
            }
            let result = match state {
                State::Paused => self.pause_slice().map(|()| None),
                State::SafeStop => self.recover().map(|done| done.then_some(Event::Recovered)),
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
        // A controller stopped by the safety circuit (the drives lost their torque): the
        // safety stop it is.
        let interrupt = match interrupt {
            Interrupt::SafeStopped { why, flags } if self.safety.is_none() => {
                match self.safety_cause_now() {
                    Some(cause) => Interrupt::Safety(cause),
                    // The drives said so before the I/O state came: an emergency stop all the
                    // same.
                    None if flags & safety_flags::SAFE_TORQUE_OFF != 0 => {
                        Interrupt::Safety(safety::SafetyCause::EmergencyStop)
                    }
                    None => Interrupt::SafeStopped { why, flags },
                }
            }
            other => other,
        };
        match interrupt {
            Interrupt::Lost { service, role, why, failed } => {
                let recovery = recovery(state, role);
                let what = format!("{why}; recovery: {recovery:?}");
                // One failure, one incident: the request that lost the service and the
                // watch on every service may both see it.
                let first = failed
                    .is_none_or(|g| self.handled_failure.insert(service.clone(), g) != Some(g));
                if first {
                    self.emit(report::Event::ServiceLost {
                        state: state.name().to_owned(),
                        service: service.clone(),
                        what: what.clone(),
                    });
                    self.incident(&service, &what);
                }
                match recovery {
                    Recovery::Continue => {}
                    // The step is done again from the measured pose: a segment it was running
                    // (a move to the scan station while the inspector hung, say) is ended
                    // first, or the controller would refuse the new one as busy. Retried
                    // steps are never in contact.
                    Recovery::Retry => {
                        if robot_moves(state) {
                            self.hold_robot();
                        }
                    }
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
            Interrupt::Safety(cause) => {
                self.hold_robot();
                self.brake_robot();
                let reason = format!("{} in {}", cause.describe(), state.name());
                self.incident("safety", &reason);
                self.emit(report::Event::SafetyStop {
                    state: state.name().to_owned(),
                    reason: cause.describe().to_owned(),
                });
                self.latch_safety(cause);
                let then = self.goes_on_from(state);
                self.apply(Event::SafeStop { reason, then })?;
                Ok(None)
            }
            Interrupt::BeltFault(code) => {
                self.emit(report::Event::BeltFault { code, state: state.name().to_owned() });
                let reason = format!(
                    "the belt's converter faulted (code {code}) in {}: retracted",
                    state.name()
                );
                self.incident(&self.service_of(Role::Belt), &reason);
                self.retract_after_belt_fault(code);
                self.brake_robot();
                self.emit(report::Event::SafeStop {
                    state: state.name().to_owned(),
                    why: reason.clone(),
                });
                self.apply(Event::SafeStop { reason, then: State::Transition })?;
                Ok(None)
            }
            Interrupt::PartLost(reason) => {
                self.hold_robot();
                self.brake_robot();
                self.incident("supervisor", &reason);
                self.emit(report::Event::SafeStop {
                    state: state.name().to_owned(),
                    why: reason.clone(),
                });
                self.apply(Event::SafeStop { reason, then: State::Homing })?;
                Ok(None)
            }
            Interrupt::Held(reason) => {
                self.hold_robot();
                self.incident("supervisor", &format!("paused: {reason}"));
                self.emit(report::Event::Held { reason: reason.clone() });
                self.held = Some(reason);
                self.apply(Event::Pause)?;
                Ok(None)
            }
            // Nothing wrong but lateness (the drives' watchdog, a stale state or wrench): the
            // host did not run the cell in time. Recovered the same way, counted against the
            // object's own budget.
            Interrupt::SafeStopped { why, flags } if safety_flags::host_stall_only(flags) => {
                self.work.host_stalls += 1;
                let what = format!("{}{why}", crate::journal::HOST_STALL_PREFIX);
                self.incident(&self.service_of(Role::Controller), &what);
                let budget = self.config.batch.host_stalls_per_object;
                if self.work.host_stalls > budget {
                    let reason = format!(
                        "{} host stalls on this object, more than batch.host-stalls-per-object \
                         = {budget}; the last: {why}; `sandcell probe rt` measures this host",
                        self.work.host_stalls
                    );
                    return self.fault(&reason).map(Some);
                }
                self.emit(report::Event::HostStall {
                    state: state.name().to_owned(),
                    why: why.clone(),
                    count: self.work.host_stalls,
                    budget,
                });
                let then = self.goes_on_from(state);
                self.apply(Event::SafeStop { reason: what, then })?;
                Ok(None)
            }
            Interrupt::SafeStopped { why, .. } => {
                self.work.safe_stops += 1;
                self.incident(&self.service_of(Role::Controller), &why);
                if self.work.safe_stops > MAX_SAFE_STOPS_IN_A_ROW {
                    let reason =
                        format!("{} safe stops on one face, the last: {why}", self.work.safe_stops);
                    return self.fault(&reason).map(Some);
                }
                self.emit(report::Event::SafeStop {
                    state: state.name().to_owned(),
                    why: why.clone(),
                });
                let then = self.goes_on_from(state);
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
                self.emit(report::Event::Stopping);
                Ok(Some(state))
            }
            // Paused at the dock, the part left there and the robot held: on `resume` the part
            // on the dock (the right one put back) is taken and scanned again; `resume
            // --as-new-part` takes it and sands it from the start.
            Interrupt::WrongPart(reason) => {
                self.hold_robot();
                self.incident("supervisor", &reason);
                self.apply(Event::Pause)?;
                self.job.resume_from(State::Homing);
                self.emit(report::Event::WrongPart { reason: reason.clone() });
                self.wrong_part = Some(reason);
                self.publish_state(true);
                Ok(None)
            }
        }
    }

    /// Where a job stopped in `state` goes on once recovered: a face from its transition, any
    /// other step from itself, a paused or stopped job from where it was going on.
    fn goes_on_from(&self, state: State) -> State {
        match state {
            State::Paused | State::SafeStop => self.job.resume_state().unwrap_or(State::Homing),
            State::Transition | State::Approach | State::Sanding | State::Retract => {
                State::Transition
            }
            state if crate::machine::is_working(state) => state,
            _ => State::Homing,
        }
    }

    fn end_on(&mut self, interrupt: Interrupt) -> anyhow::Result<State> {
        match self.handle(interrupt)? {
            Some(state) => Ok(state),
            None => self.fault("the cell did not come up"),
        }
    }

    fn fault(&mut self, reason: &str) -> anyhow::Result<State> {
        self.emit(report::Event::Fault { reason: reason.to_owned() });
        self.hold_robot();
        self.apply(Event::Fault(reason.to_owned()))?;
        self.finish("fault", reason);
        Ok(State::Fault)
    }

    fn incident(&mut self, service: &str, what: &str) {
        self.record(Record::Incident {
            state: self.job.state().name().to_owned(),
            service: service.to_owned(),
            what: what.to_owned(),
        });
    }

    fn finish(&mut self, how: &str, reason: &str) {
        self.record(Record::BatchEnded { how: how.to_owned(), reason: reason.to_owned() });
    }

    /// Puts the machine to rest and stops the process set; the batch's records and the
    /// reporter, for the report. Records the journal still could not take are handed to the
    /// user, so that none is lost.
    pub(crate) fn shut_down(mut self) -> (Vec<Record>, Reporter) {
        self.machine_to_rest();
        self.emit_host_timing();
        if !self.flush_journal() {
            let lines: Vec<String> =
                self.journal_backlog.iter().filter_map(|r| serde_json::to_string(r).ok()).collect();
            let journal = self.journal.path().display().to_string();
            // In the supervisor's log too: a batch outlives its terminal, and the console may
            // be gone.
            for line in &lines {
                tracing::error!(%journal, record = %line, "a record the journal could not take");
            }
            self.emit(report::Event::JournalUnwritten { journal, lines });
        }
        self.manager.shutdown();
        (self.batch_records, self.reporter)
    }

    /// What the host did to the loops' deadlines over the run: the simulator's slips, and each
    /// loop that woke later than a limit of the cell (those it slipped over aside). In lockstep
    /// no limit is on the wall clock: a late wake-up there only slows the run.
    fn emit_host_timing(&mut self) {
        use sandcell_ipc::clock::limits;
        let statuses = self.manager.statuses();
        let total = LoopTiming::total(&statuses);
        let lockstep = self.config.clock == crate::config::Clock::Lockstep;
        let mut broken = Vec::new();
        for s in &statuses {
            let t = s.timing;
            if lockstep || t.slips > 0 || t.max_late_ns <= limits::TICK_NS {
                continue;
            }
            let ms = |ns: u64| ns / 1_000_000;
            let limit = if t.max_late_ns > limits::DRIVE_WATCHDOG_NS {
                format!("past the drives' {} ms watchdog", ms(limits::DRIVE_WATCHDOG_NS))
            } else if t.max_late_ns > limits::STATE_STALE_NS {
                format!(
                    "past the controller's {} ms limit for a joint state",
                    ms(limits::STATE_STALE_NS)
                )
            } else {
                format!("past the {} ms tick", ms(limits::TICK_NS))
            };
            broken.push(format!(
                "{} woke up to {:.1} ms late, {limit}; {} of {} ticks late",
                s.name,
                t.max_late_ns as f64 * 1e-6,
                t.deadline_misses,
                t.ticks
            ));
        }
        self.emit(report::Event::Host {
            slips: total.slips,
            slipped_ms: total.slipped_ns as f64 * 1e-6,
            broken,
        });
    }

    // -----------------------------------------------------------------------------------------
    // Steps
}
