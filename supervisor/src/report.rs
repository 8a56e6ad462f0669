//! The reporter: every line a user sees of a batch, made from the job's events in one place.
//!
//! The job emits an [`Event`] for each thing a person watching the cell wants to know; the
//! reporter writes it as a line of text (faces named by where they point, the batch's progress
//! with an estimate of the time left) or, for scripts and CI (`sandcell run --json`), as one
//! JSON object per line with the same fields. Nothing else of the supervisor prints.
//!
//! Output is never a reason to stop the job: a write that fails (a closed pipe, a terminal
//! gone) is noted once in the log and the reporter stays silent from then on.

use std::io::Write;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::journal::{ObjectReport, format_report};

/// A face as the user sees it: its id in the model and where it points.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaceRef {
    /// The face's id in the object model.
    pub id: u32,
    /// Where it points in the object frame (`top`, `side, 60°`, …; `?` without a model).
    pub direction: String,
}

impl std::fmt::Display for FaceRef {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "face {} ({})", self.id, self.direction)
    }
}

/// A face the planner cannot reach, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UnreachableFace {
    /// The face.
    pub face: FaceRef,
    /// The planner's reason.
    pub reason: String,
}

/// The batch's progress when a face begins.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Progress {
    /// Share of the batch's faces done, 0–1.
    pub done_fraction: f64,
    /// Estimated wall time left, s; none until a face has been done in this run.
    pub left_s: Option<f64>,
}

/// One thing the job has to say. Object, view and face position indices are 0-based (as in
/// the journal); the text shows them 1-based.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// The process set is starting.
    CellStarted {
        /// The cell's domain.
        domain: String,
        /// Services in the process set.
        services: usize,
        /// `lockstep` or `realtime`.
        clock: String,
        /// Objects in the batch.
        objects: u32,
        /// The folder of the services' logs.
        logs: String,
    },
    /// An unfinished batch of the journal goes on.
    BatchResumed {
        /// The object it goes on with.
        object: u32,
    },
    /// Services the job waits for.
    WaitingFor {
        /// Their names.
        services: Vec<String>,
    },
    /// Every service is ready after a wait.
    AllReady,
    /// The job waits for a device that does not answer its driver (the I/O module, the
    /// converter).
    DeviceWaiting {
        /// Which and why, in words.
        why: String,
    },
    /// The device the job waited for answers again.
    DeviceBack {
        /// Its driver's service.
        device: String,
    },
    /// The job paused.
    Paused {
        /// The step it will go on with.
        before: String,
    },
    /// Work on an object begins.
    ObjectStarted {
        /// The object.
        object: u32,
        /// Objects in the batch.
        objects: u32,
    },
    /// A view of the scan set was captured.
    ScanView {
        /// The view.
        view: u32,
        /// Views in the set.
        views: u32,
    },
    /// The modeler built the object's model.
    Modeled {
        /// The model's id.
        model_id: u64,
        /// Faces it has (the grasped bottom included).
        faces: u32,
        /// Worst per-view registration RMS, mm.
        registration_rms_mm: f64,
    },
    /// The object was planned.
    Planned {
        /// The object.
        object: u32,
        /// The faces to sand, in order.
        order: Vec<FaceRef>,
        /// Faces the journal has done already.
        done_before: usize,
        /// Faces the cell cannot reach.
        unreachable: Vec<UnreachableFace>,
    },
    /// No face of the object can be reached: it is skipped.
    ObjectSkipped {
        /// The object.
        object: u32,
        /// Why.
        reason: String,
    },
    /// A face is scanned before it is sanded.
    FaceScanned {
        /// The face.
        face: FaceRef,
        /// Its position in the object's order.
        position: u32,
        /// Faces in the order.
        faces: u32,
    },
    /// An attempt at a face begins.
    FaceAttempt {
        /// The face.
        face: FaceRef,
        /// The attempt, 1-based.
        attempt: u32,
        /// Attempts allowed.
        max_attempts: u32,
    },
    /// A face's contact phase ended.
    Sanded {
        /// The face.
        face: FaceRef,
        /// Mean contact force, N.
        force_mean_n: f64,
        /// Its standard deviation, N.
        force_std_n: f64,
        /// RMS of f − f_d, N.
        force_rms_error_n: f64,
        /// Cell time of the contact phase, s.
        duration_s: f64,
    },
    /// A face was judged.
    Inspected {
        /// The face.
        face: FaceRef,
        /// The attempt.
        attempt: u32,
        /// It passed.
        passed: bool,
        /// The face is done (passed, or failed on its last attempt: rework).
        face_done: bool,
        /// Surface displacement along the normal, mm.
        displacement_mm: f64,
        /// Overexposed share after sanding, %.
        overexposed_pct: f64,
        /// Why it failed; empty if it passed.
        reasons: String,
    },
    /// Every face of an object is done.
    ObjectDone {
        /// The object.
        object: u32,
        /// Cell time spent on it, s.
        cell_s: f64,
        /// Wall time spent on it, s.
        wall_s: f64,
    },
    /// A service the job needed failed; the job recovers as it says.
    ServiceLost {
        /// The job state.
        state: String,
        /// The service.
        service: String,
        /// What happened and the recovery.
        what: String,
    },
    /// A service failed where the job does not need it: the job goes on.
    ServiceFailed {
        /// The job state.
        state: String,
        /// The service.
        service: String,
        /// What happened.
        why: String,
    },
    /// A service's process ended with a failure.
    ProcessEnded {
        /// The service.
        service: String,
        /// Its exit status.
        status: String,
    },
    /// A service is being stopped.
    ProcessStopping {
        /// The service.
        service: String,
        /// Why.
        reason: String,
    },
    /// A service will be started again.
    RestartScheduled {
        /// The service.
        service: String,
        /// Backoff, ms.
        after_ms: u64,
        /// Restarts within the budget's window, this one included.
        in_window: u32,
    },
    /// A service's restart budget is used up.
    GaveUp {
        /// The service.
        service: String,
        /// Why.
        reason: String,
    },
    /// What dead nodes of a service left was removed.
    DeadNodesRemoved {
        /// The service.
        service: String,
        /// How many nodes.
        nodes: usize,
    },
    /// The controller stopped the robot.
    SafeStop {
        /// The job state.
        state: String,
        /// Why.
        why: String,
    },
    /// The controller stopped the robot because a command or a state came late (the host did
    /// not run the cell in time), with nothing else wrong: recovered as a safe stop, counted
    /// against the object's budget of host stalls.
    HostStall {
        /// The job state.
        state: String,
        /// Why, as the controller said.
        why: String,
        /// Host stalls on the object so far, and how many the config allows.
        count: u32,
        budget: u32,
    },
    /// What the host did to the cell's timing over the batch, once it ends.
    Host {
        /// Times the simulator slipped cell time over its own stalls, and the time left out.
        slips: u64,
        slipped_ms: f64,
        /// Each limit the host broke: which loop, by how much.
        broken: Vec<String>,
    },
    /// A safe stop was recovered.
    Recovered {
        /// The state the job goes on from.
        resume: String,
    },
    /// The planner restarted and lost its plan: the object is planned again.
    Replanning,
    /// The force sensor's service restarted: it is biased again.
    Rebiasing,
    /// An operator's command was carried out.
    Operator {
        /// What was done.
        message: String,
    },
    /// A device is handed to another backend.
    Swapping {
        /// The device.
        device: String,
        /// Its backend so far.
        from: String,
        /// Its new backend.
        to: String,
    },
    /// SIGTERM or SIGINT: the job stops and keeps the journal for a resume.
    Stopping,
    /// A face could not be judged (its before-scan is lost): it is scanned and sanded again.
    Unjudged {
        /// The face.
        face: FaceRef,
        /// The inspector's reason.
        why: String,
    },
    /// The part in the gripper is not the one the journal was sanding: the job pauses.
    WrongPart {
        /// Why, with what was found.
        reason: String,
    },
    /// The journal cannot be written (a full disk): the job pauses at its next step.
    JournalBlocked {
        /// Why, and what to do.
        reason: String,
    },
    /// At the end, records the journal still could not take, as its lines.
    JournalUnwritten {
        /// The journal file.
        journal: String,
        /// The records, one JSON line each, to append to it.
        lines: Vec<String>,
    },
    /// The gripper closed on the part at the dock.
    PartTaken {
        /// The object.
        object: u32,
    },
    /// The gripper opened at the dock, the part left there.
    PartLeft {
        /// The object.
        object: u32,
    },
    /// The belt runs at its set-point.
    BeltAtSpeed {
        /// The frequency, Hz.
        frequency_hz: f64,
        /// Cell time from the start command (or the first look) to at speed, s.
        after_s: f64,
    },
    /// The belt was told to stop.
    BeltStopped,
    /// The job paused by itself: what it waited for did not come (a part at the dock, the
    /// gripper, the belt), or the guard door opened at rest.
    Held {
        /// Why, and what to do.
        reason: String,
    },
    /// The safety circuit stopped the cell (emergency stop, door opened while the robot
    /// worked, air lost): the drives are braked until the cause is gone, reset and resumed.
    SafetyStop {
        /// The state it stopped in.
        state: String,
        /// Why.
        reason: String,
    },
    /// A safety stop's cause is gone, reset and resumed; the job recovers.
    SafetyCleared {
        /// What stopped the cell.
        reason: String,
    },
    /// The belt's converter faulted while the object touched it: the robot retracts, and the
    /// fault is reset on recovery.
    BeltFault {
        /// The converter's fault code.
        code: u32,
        /// The state it faulted in.
        state: String,
    },
    /// The cell faulted.
    Fault {
        /// Why.
        reason: String,
    },
    /// The batch report, one line per object.
    Report {
        /// The objects.
        objects: Vec<ObjectReport>,
    },
    /// The batch ended (done, or stopped in a state to resume from).
    BatchEnded {
        /// The job's last state.
        state: String,
        /// Every object is done.
        done: bool,
        /// The journal file.
        journal: String,
    },
}

impl Event {
    /// The event as a person reads it (one line or more; none for events that only scripts
    /// need).
    pub fn text(&self) -> Option<String> {
        let text = match self {
            Event::CellStarted { domain, services, clock, objects, logs } => {
                format!(
                    "cell {domain:?}: {services} services, {clock} clock, {objects} objects; logs in {logs}"
                )
            }
            Event::BatchResumed { object } => {
                format!("resuming the batch of the journal at object {}", object + 1)
            }
            Event::WaitingFor { services } => {
                format!("waiting for {} to be ready", services.join(", "))
            }
            Event::AllReady => "every service is ready".to_owned(),
            Event::DeviceWaiting { why } => format!("waiting: {why}"),
            Event::DeviceBack { device } => format!("{device}: its device answers again"),
            Event::PartTaken { object } => {
                format!("  part {} taken at the dock: the gripper closed on it", object + 1)
            }
            Event::PartLeft { object } => {
                format!("  part {} left at the dock: the gripper is open", object + 1)
            }
            Event::BeltAtSpeed { frequency_hz, after_s } => {
                format!("  belt at speed: {frequency_hz:.1} Hz after {after_s:.1} s")
            }
            Event::BeltStopped => "  belt stopped".to_owned(),
            Event::Held { reason } => {
                format!("paused: {reason}; then `sandcell cell resume`")
            }
            Event::SafetyStop { state, reason } => format!(
                "SAFETY STOP in {state}: {reason}; the drives are braked until the cause is                  gone, reset (the panel's reset button or `sandcell cell reset`) and                  `sandcell cell resume`"
            ),
            Event::SafetyCleared { reason } => {
                format!("safety stop cleared ({reason}): reset and resumed, recovering")
            }
            Event::BeltFault { code, state } => format!(
                "{state}: the belt's converter faulted (code {code}): the robot retracts; the                  fault is reset on recovery"
            ),
            Event::Paused { before } => format!("paused before {before}"),
            Event::ObjectStarted { object, objects } => {
                format!("object {}/{objects}: homing", object + 1)
            }
            Event::ScanView { view, views } => format!("  scan view {}/{views}", view + 1),
            Event::Modeled { model_id, faces, registration_rms_mm } => format!(
                "  model {model_id}: {faces} faces, registration RMS {registration_rms_mm:.3} mm"
            ),
            Event::Planned { order, done_before, unreachable, .. } => {
                let mut text = format!("  plan: {} faces to sand", order.len());
                if *done_before > 0 {
                    text.push_str(&format!(" ({done_before} done before)"));
                }
                if !unreachable.is_empty() {
                    text.push_str(&format!(", {} not reachable in this cell", unreachable.len()));
                }
                let ids: Vec<String> = order.iter().map(|f| f.id.to_string()).collect();
                text.push_str(&format!("; order {}", ids.join(", ")));
                for u in unreachable {
                    text.push_str(&format!("\n    not reachable: {}: {}", u.face, u.reason));
                }
                text
            }
            Event::ObjectSkipped { object, reason } => {
                format!("object {} skipped: {reason}", object + 1)
            }
            Event::FaceScanned { face, position, faces } => {
                format!("  {face}, {} of {faces}: scanning before sanding", position + 1)
            }
            Event::FaceAttempt { face, attempt, max_attempts } => {
                format!("  {face}: attempt {attempt} of {max_attempts}")
            }
            Event::Sanded { force_mean_n, force_std_n, force_rms_error_n, duration_s, .. } => {
                format!(
                    "    sanded: {force_mean_n:.2} ± {force_std_n:.2} N (RMS error \
                     {force_rms_error_n:.2} N) for {duration_s:.1} s"
                )
            }
            Event::Inspected { passed, displacement_mm, overexposed_pct, reasons, .. } => format!(
                "    inspected: {} (displacement {displacement_mm:+.3} mm, overexposed \
                 {overexposed_pct:.1} %){}",
                if *passed { "passed" } else { "failed" },
                if reasons.is_empty() { String::new() } else { format!(": {reasons}") }
            ),
            Event::ObjectDone { object, cell_s, wall_s } => {
                format!(
                    "object {} done: {cell_s:.1} s cell time, {wall_s:.1} s wall time",
                    object + 1
                )
            }
            Event::ServiceLost { state, service, what } => format!("{state}: {service} {what}"),
            Event::ServiceFailed { state, service, why } => {
                format!("  {service} {why}; the job goes on ({state})")
            }
            Event::ProcessEnded { service, status } => format!("  {service} ended: {status}"),
            Event::ProcessStopping { service, reason } => format!("  stopping {service}: {reason}"),
            Event::RestartScheduled { service, after_ms, in_window } => format!(
                "  restarting {service} in {after_ms} ms (restart {in_window} in the window)"
            ),
            Event::GaveUp { service, reason } => format!("  {service} given up: {reason}"),
            Event::DeadNodesRemoved { service, nodes } => {
                format!("  removed what {nodes} dead node(s) left ({service})")
            }
            Event::SafeStop { state, why } => format!("{state}: safe stop: {why}"),
            Event::HostStall { state, why, count, budget } => format!(
                "{state}: host stall {count} of {budget} on this object (recovered as a safe \
                 stop): {why}"
            ),
            Event::Host { slips: 0, broken, .. } if broken.is_empty() => return None,
            Event::Host { slips, slipped_ms, broken } => {
                let mut lines = Vec::new();
                if *slips > 0 {
                    lines.push(format!(
                        "host: cell time slipped {slips} times, {slipped_ms:.0} ms in all (the \
                         simulator's own stalls)"
                    ));
                }
                lines.extend(broken.iter().map(|b| format!("host: {b}")));
                lines.join("\n")
            }
            Event::Recovered { resume } => format!("recovered: going on from {resume}"),
            Event::Replanning => "  the planner restarted: planning again".to_owned(),
            Event::Rebiasing => "  the force sensor restarted: biasing it again".to_owned(),
            Event::Operator { message } => format!("operator: {message}"),
            Event::Swapping { device, from, to } => {
                format!("  swapping the {device}: {from} → {to}")
            }
            Event::Stopping => {
                "stopping on request; the journal keeps the batch for a resume".to_owned()
            }
            Event::Unjudged { face, why } => {
                format!("    {face} not judged ({why}): scanned and sanded again")
            }
            Event::WrongPart { reason } => format!(
                "paused at the dock, the part left on it: {reason}; put the right part on the \
                 dock and `sandcell cell resume` (it is taken and scanned again), or `sandcell \
                 cell resume --as-new-part` to sand the part on the dock as a new part"
            ),
            Event::JournalBlocked { reason } => {
                format!("the journal cannot be written, pausing at the next step: {reason}")
            }
            Event::JournalUnwritten { journal, lines } => format!(
                "the journal {journal} could not take these {} records; append them to it to \
                 resume the batch from them:\n{}",
                lines.len(),
                lines.join("\n")
            ),
            Event::Fault { reason } => format!("fault: {reason}"),
            Event::Report { objects } if objects.is_empty() => return None,
            Event::Report { objects } => format!("\n{}", format_report(objects).trim_end()),
            Event::BatchEnded { done: true, journal, .. } => {
                format!("batch done; journal {journal}")
            }
            // The error that ends `sandcell run` says it.
            Event::BatchEnded { .. } => return None,
        };
        Some(text)
    }
}

/// Estimates the batch's progress from the events it sees: the wall time of the faces done in
/// this run and of each object's steps before its first face (homing, scanning, modeling,
/// planning).
#[derive(Debug, Default)]
struct Estimate {
    objects: u32,
    object: u32,
    object_started: Option<Instant>,
    /// Wall time from each object's start to its plan, s.
    overheads_s: Vec<f64>,
    /// Faces to sand per object (as planned, those done before a resume included).
    faces_per_object: Vec<usize>,
    /// Faces of the current object in its order, and how many of them are done.
    faces_in_order: usize,
    faces_done_here: usize,
    face_started: Option<Instant>,
    /// Wall time of each face done in this run, s.
    faces_s: Vec<f64>,
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

impl Estimate {
    fn observe(&mut self, event: &Event, now: Instant) {
        match event {
            Event::ObjectStarted { object, objects } => {
                self.objects = *objects;
                self.object = *object;
                self.object_started = Some(now);
                self.faces_in_order = 0;
                self.faces_done_here = 0;
                self.face_started = None;
            }
            Event::Planned { order, done_before, .. } => {
                if let Some(start) = self.object_started.take() {
                    self.overheads_s.push((now - start).as_secs_f64());
                }
                self.faces_in_order = order.len();
                self.faces_done_here = 0;
                self.faces_per_object.push(order.len() + done_before);
            }
            Event::FaceScanned { .. } | Event::FaceAttempt { .. } => {
                self.face_started.get_or_insert(now);
            }
            Event::Inspected { face_done: true, .. } => {
                if let Some(start) = self.face_started.take() {
                    self.faces_s.push((now - start).as_secs_f64());
                }
                self.faces_done_here += 1;
            }
            _ => {}
        }
    }

    /// The progress now; none before the first plan.
    fn progress(&self, now: Instant) -> Option<Progress> {
        let per_object = self.faces_per_object.iter().sum::<usize>() as f64
            / self.faces_per_object.len().max(1) as f64;
        if self.faces_per_object.is_empty() || self.objects == 0 {
            return None;
        }
        let done_before = *self.faces_per_object.last()? - self.faces_in_order;
        let done =
            f64::from(self.object) * per_object + (done_before + self.faces_done_here) as f64;
        let total = f64::from(self.objects) * per_object;
        let left_s = mean(&self.faces_s).map(|face_s| {
            let faces_left = self.faces_in_order.saturating_sub(self.faces_done_here) as f64;
            let objects_after = f64::from(self.objects.saturating_sub(self.object + 1));
            let overhead_s = mean(&self.overheads_s).unwrap_or(0.0);
            let into_face = self.face_started.map_or(0.0, |t| (now - t).as_secs_f64());
            (faces_left * face_s - into_face.min(face_s)
                + objects_after * (overhead_s + per_object * face_s))
                .max(0.0)
        });
        Some(Progress { done_fraction: (done / total.max(1.0)).clamp(0.0, 1.0), left_s })
    }
}

/// "4 min 10 s", "1 h 05 min", "42 s".
fn human_duration(s: f64) -> String {
    let s = s.round() as u64;
    match s {
        0..60 => format!("{s} s"),
        60..3600 => format!("{} min {:02} s", s / 60, s % 60),
        _ => format!("{} h {:02} min", s / 3600, (s % 3600) / 60),
    }
}

/// Writes the job's events as text or JSON lines.
pub struct Reporter {
    json: bool,
    out: Box<dyn Write>,
    /// A write failed: noted in the log once, nothing written since.
    broken: bool,
    started: Instant,
    estimate: Estimate,
}

impl std::fmt::Debug for Reporter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Reporter").field("json", &self.json).field("broken", &self.broken).finish()
    }
}

impl Reporter {
    /// A reporter on standard output.
    pub fn stdout(json: bool) -> Self {
        Self::to(json, Box::new(std::io::stdout()))
    }

    /// A reporter on any writer (tests).
    pub fn to(json: bool, out: Box<dyn Write>) -> Self {
        Self { json, out, broken: false, started: Instant::now(), estimate: Estimate::default() }
    }

    /// Reports `event`.
    pub fn emit(&mut self, event: Event) {
        let now = Instant::now();
        self.estimate.observe(&event, now);
        let progress = match event {
            Event::FaceAttempt { .. } => self.estimate.progress(now),
            _ => None,
        };
        let line = if self.json {
            let mut value = serde_json::to_value(&event).unwrap_or_default();
            if let Some(object) = value.as_object_mut() {
                object.insert("wall_s".into(), (now - self.started).as_secs_f64().into());
                if let Some(progress) = progress {
                    object.insert(
                        "progress".into(),
                        serde_json::to_value(progress).unwrap_or_default(),
                    );
                }
            }
            Some(value.to_string())
        } else {
            event.text().map(|mut text| {
                if let Some(p) = progress {
                    text.push_str(&format!(" · batch {:.0} % done", p.done_fraction * 100.0));
                    if let Some(left_s) = p.left_s {
                        text.push_str(&format!(", about {} left", human_duration(left_s)));
                    }
                }
                text
            })
        };
        if let Some(line) = line {
            self.write_line(&line);
        }
    }

    fn write_line(&mut self, line: &str) {
        if self.broken {
            return;
        }
        let written = writeln!(self.out, "{line}").and_then(|()| self.out.flush());
        if let Err(error) = written {
            self.broken = true;
            tracing::warn!(
                %error,
                "the console output failed; the batch goes on, its steps are in the journal and \
                 this log"
            );
        }
    }

    /// How long ago the reporter was made.
    pub fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;
    use std::rc::Rc;

    use super::*;

    #[derive(Clone, Default)]
    struct Shared(Rc<RefCell<Vec<u8>>>);
    impl Write for Shared {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.borrow_mut().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    struct Closed;
    impl Write for Closed {
        fn write(&mut self, _: &[u8]) -> std::io::Result<usize> {
            Err(std::io::Error::from(std::io::ErrorKind::BrokenPipe))
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn face(id: u32, direction: &str) -> FaceRef {
        FaceRef { id, direction: direction.into() }
    }

    fn object_events() -> Vec<Event> {
        let order = vec![face(7, "top"), face(3, "side, 60°")];
        vec![
            Event::ObjectStarted { object: 0, objects: 2 },
            Event::Planned {
                object: 0,
                order: order.clone(),
                done_before: 0,
                unreachable: vec![UnreachableFace {
                    face: face(4, "overhang, 0° / 15° down"),
                    reason: "θ1 would need −0.26 rad, limit −0.17".into(),
                }],
            },
            Event::FaceScanned { face: order[0].clone(), position: 0, faces: 2 },
            Event::FaceAttempt { face: order[0].clone(), attempt: 1, max_attempts: 3 },
            Event::Inspected {
                face: order[0].clone(),
                attempt: 1,
                passed: true,
                face_done: true,
                displacement_mm: -0.2,
                overexposed_pct: 0.0,
                reasons: String::new(),
            },
            Event::FaceAttempt { face: order[1].clone(), attempt: 1, max_attempts: 3 },
        ]
    }

    #[test]
    fn text_names_faces_and_shows_progress_and_time_left() {
        let out = Shared::default();
        let mut reporter = Reporter::to(false, Box::new(out.clone()));
        for event in object_events() {
            reporter.emit(event);
        }
        let text = String::from_utf8(out.0.borrow().clone()).unwrap();
        assert!(text.contains("plan: 2 faces to sand, 1 not reachable in this cell; order 7, 3"));
        assert!(
            text.contains(
                "not reachable: face 4 (overhang, 0° / 15° down): θ1 would need −0.26 rad"
            )
        );
        assert!(text.contains("face 7 (top), 1 of 2: scanning before sanding"), "{text}");
        // The first attempt: no face done yet, no estimate.
        assert!(text.contains("face 7 (top): attempt 1 of 3 · batch 0 % done\n"), "{text}");
        // One face of four done; the rest estimated from it.
        assert!(text.contains("face 3 (side, 60°): attempt 1 of 3 · batch 25 % done, about"));
    }

    #[test]
    fn json_has_one_object_per_event_with_progress() {
        let out = Shared::default();
        let mut reporter = Reporter::to(true, Box::new(out.clone()));
        for event in object_events() {
            reporter.emit(event);
        }
        let text = String::from_utf8(out.0.borrow().clone()).unwrap();
        let lines: Vec<serde_json::Value> =
            text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(lines.len(), object_events().len());
        assert_eq!(lines[1]["event"], "planned");
        assert_eq!(lines[1]["unreachable"][0]["face"]["direction"], "overhang, 0° / 15° down");
        assert_eq!(lines[5]["event"], "face_attempt");
        assert_eq!(lines[5]["face"]["id"], 3);
        assert_eq!(lines[5]["progress"]["done_fraction"], 0.25);
        assert!(lines[5]["progress"]["left_s"].as_f64().unwrap() >= 0.0);
        assert!(lines.iter().all(|l| l["wall_s"].is_number()));
    }

    #[test]
    fn a_closed_output_is_noted_once_and_never_panics() {
        let mut reporter = Reporter::to(false, Box::new(Closed));
        for event in object_events() {
            reporter.emit(event);
        }
        assert!(reporter.broken);
    }

    #[test]
    fn durations_read_as_people_say_them() {
        assert_eq!(human_duration(42.2), "42 s");
        assert_eq!(human_duration(250.0), "4 min 10 s");
        assert_eq!(human_duration(3900.0), "1 h 05 min");
    }
}
