//! What the cell does in each state of the job: home, scan, model, plan, and per face the
//! scan before, the transition, the approach, the sanding, the retract and the inspection;
//! the object done; the recovery from a safe stop.

use std::rc::Rc;
use std::time::{Duration, Instant};

use sandcell_ipc::msg::{
    CloudPurpose, DeviceOp, InspectorRequest, IoInput, JobState as State, ModelerOp, PlannerOp,
    PlannerReply, PlannerRequest, ReplyCode, Verdict, fail_reasons,
};

use super::{Cell, Interrupt, ObjectWork, StepResult};
use crate::journal::{FaceGeometry, Record};
use crate::machine::{Event, FaceEnd, Role};
use crate::report;

impl Cell {
    /// The step of `state`: the event it ends with.
    pub(super) fn step(&mut self, state: State) -> StepResult<Event> {
        self.observe_cell_time();
        if needs_part(state) {
            self.check_part_held(state)?;
        }
        match state {
            State::Idle => Ok(Event::Start),
            State::Homing => self.home(),
            State::Scanning => self.scan_view(),
            State::Modeling => self.build_model(),
            State::Planning => self.plan(),
            State::Transition => self.transition(),
            State::Approach => self.execute_segment(1).map(|_| Event::SegmentDone),
            State::Sanding => self.sand(),
            State::Retract => self.retract(),
            State::Inspecting => self.inspect(),
            State::ObjectDone => self.object_done(),
            other => Err(Interrupt::Fatal(format!("no step for state {}", other.name()))),
        }
    }

    /// The gripper still holds the part before a step that needs it. What the cell knows of the
    /// part (its scans, model and plan, the faces done) stays true only while it is held; a
    /// gripper found open sends the job back to the dock (after a safe stop) to take it again.
    fn check_part_held(&mut self, state: State) -> StepResult<()> {
        self.refresh_machine();
        match self.last_io {
            Some(io) if !io.input(IoInput::GripperClosed) => Err(Interrupt::PartLost(format!(
                "the gripper does not hold the part before {} (its closed sensor is off): the \
                 part is taken again at the dock",
                state.name()
            ))),
            _ => Ok(()),
        }
    }

    pub(super) fn home(&mut self) -> StepResult<Event> {
        let object = self.job.cursor().object;
        if self.work.started_wall.is_none() {
            let objects = self.job.cursor().objects;
            self.emit(report::Event::ObjectStarted { object, objects });
            self.work = ObjectWork { started_wall: Some(Instant::now()), ..ObjectWork::default() };
            self.record(Record::ObjectStarted { object });
        }
        self.work.before.clear();
        self.work.after.clear();
        self.device(Role::Robot, DeviceOp::Release, 0)?;
        self.controller_reset()?;
        self.move_to_dock()?;
        self.take_part(object)?;
        self.bias_sensor()?;
        self.move_to_scan_view(0)?;
        Ok(Event::Homed)
    }

    pub(super) fn scan_view(&mut self) -> StepResult<Event> {
        let c = self.job.cursor();
        if c.view == 0 {
            self.work.scan_set_id += 1;
            self.modeler_call(ModelerOp::BeginScanSet, Duration::from_secs(10))?;
        }
        self.move_to_scan_view(c.view as usize)?;
        self.capture(CloudPurpose::Model, c.view, c.views, -1)?;
        self.emit(report::Event::ScanView { view: c.view, views: c.views });
        Ok(Event::ViewCaptured)
    }

    /// Scan sets are numbered per object and attempt: object · 1000 + n.
    pub(super) fn scan_set_id(&self) -> u64 {
        u64::from(self.job.cursor().object) * 1000 + self.work.scan_set_id
    }

    pub(super) fn build_model(&mut self) -> StepResult<Event> {
        let reply = self.modeler_call(ModelerOp::Build, Duration::from_secs(300))?;
        self.work.model_id = reply.model_id;
        // The modeler publishes the model before it replies; without it the faces done before
        // could not be found by where they are on the part: model again.
        let model = self
            .models
            .latest()
            .ok()
            .flatten()
            .filter(|m| m.model_id == reply.model_id)
            .map(Box::new);
        let Some(model) = model else {
            let why = format!("model {} was not received from the modeler", reply.model_id);
            return Err(self.lost(Role::Modeler, None, &why));
        };
        self.work.model = Some(model);
        self.emit(report::Event::Modeled {
            model_id: reply.model_id,
            faces: reply.face_count,
            registration_rms_mm: reply.registration_rms_m * 1e3,
        });
        Ok(Event::ModelBuilt)
    }

    pub(super) fn plan(&mut self) -> StepResult<Event> {
        let reply = self.plan_model()?;
        let object = self.job.cursor().object;
        let progress = crate::journal::Progress { records: self.batch_records.clone() };
        let Some(model) = self.work.model.clone() else {
            return Err(Interrupt::Fatal("planning without a model".to_owned()));
        };
        // The faces done before, found in this model by where they are on the part (a re-scan
        // may number them otherwise); not all of them found: another part is in the gripper.
        let found = progress.done_in(object, &model);
        let (done, journalled) = (found.found, found.journalled);
        if done.len() < journalled {
            let reason = format!(
                "the part in the gripper is not the one being sanded: {} of {journalled} done \
                 faces found in its scan",
                done.len()
            );
            // Left at the dock, where the operator can take it out and put the right one in.
            self.move_to_dock()?;
            self.leave_part(object)?;
            return Err(Interrupt::WrongPart(reason));
        }
        let order: Vec<u32> = reply.order[..reply.face_count as usize]
            .iter()
            .copied()
            .filter(|f| !done.contains(f))
            .collect();
        self.work.order = order.clone();
        // Faces the cell cannot present to the belt are left out, journalled once per object
        // (a resumed batch plans them out again), and reported.
        let journalled = progress.unreachable_in(object, &model);
        let mut unreachable = Vec::new();
        for (face, _, reason) in reply.unreachable() {
            let face_ref = self.face_ref(face);
            if !journalled.contains(&face) {
                let geometry = model.face(face).and_then(FaceGeometry::finite);
                self.record(Record::Unreachable {
                    object,
                    face,
                    direction: face_ref.direction.clone(),
                    reason: reason.to_owned(),
                    geometry,
                });
            }
            unreachable.push(report::UnreachableFace { face: face_ref, reason: reason.to_owned() });
        }
        let skipped = order.is_empty() && done.is_empty() && !unreachable.is_empty();
        let event = report::Event::Planned {
            object,
            order: order.iter().map(|f| self.face_ref(*f)).collect(),
            done_before: done.len(),
            unreachable,
        };
        self.emit(event);
        if skipped {
            self.emit(report::Event::ObjectSkipped {
                object,
                reason: "no face of it can be presented to the belt in this cell".to_owned(),
            });
        }
        self.record(Record::Planned { object, model_id: self.work.model_id, order: order.clone() });
        if !order.is_empty() {
            // Up to speed while the robot goes to the first face.
            self.start_belt()?;
        }
        // A face cut short before a resume goes on with the attempts the journal judged.
        let judged = order.iter().map(|f| progress.attempts_in(object, *f, &model)).collect();
        self.job.set_judged(judged);
        let faces = order.len() as u32;
        Ok(Event::Planned { faces })
    }

    pub(super) fn plan_model(&mut self) -> StepResult<PlannerReply> {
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
                let why = format!("the planner does not have model {}", self.work.model_id);
                return Err(self.lost(Role::Modeler, None, &why));
            }
            self.check_ok("planner", &reply.status)?;
            self.work.planner_generation = generation;
            return Ok(reply);
        }
    }

    pub(super) fn current_face(&self) -> u32 {
        self.work.order[self.job.cursor().face_position as usize]
    }

    pub(super) fn transition(&mut self) -> StepResult<Event> {
        let face = self.current_face();
        let c = self.job.cursor();
        // The face is sanded (again): an after-scan taken before is stale.
        self.work.after.remove(&face);
        if !self.work.before.contains_key(&face) {
            let face_ref = self.face_ref(face);
            self.emit(report::Event::FaceScanned {
                face: face_ref,
                position: c.face_position,
                faces: c.faces,
            });
            self.go_to_scan_station(face)?;
            let (cloud_id, _) = self.capture(CloudPurpose::Inspect, 0, 1, face as i32)?;
            self.work.before.insert(face, cloud_id);
        }
        let face_ref = self.face_ref(face);
        self.emit(report::Event::FaceAttempt {
            face: face_ref,
            attempt: c.attempt,
            max_attempts: c.max_attempts,
        });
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
        self.prepare_contact()?;
        Ok(Event::SegmentDone)
    }

    pub(super) fn retract(&mut self) -> StepResult<Event> {
        self.execute_segment(3)?;
        self.after_contact()?;
        Ok(Event::SegmentDone)
    }

    pub(super) fn sand(&mut self) -> StepResult<Event> {
        let reply = self.execute_segment(2)?;
        let c = self.job.cursor();
        let face = self.current_face();
        let face_ref = self.face_ref(face);
        self.emit(report::Event::Sanded {
            face: face_ref,
            force_mean_n: reply.contact_force_mean_n,
            force_std_n: reply.contact_force_std_n,
            force_rms_error_n: reply.force_rms_error_n,
            duration_s: reply.duration_s,
        });
        self.record(Record::Sanded {
            object: c.object,
            face,
            attempt: c.attempt,
            force_mean_n: reply.contact_force_mean_n,
            force_std_n: reply.contact_force_std_n,
            force_rms_error_n: reply.force_rms_error_n,
            duration_s: reply.duration_s,
        });
        Ok(Event::SegmentDone)
    }

    pub(super) fn inspect(&mut self) -> StepResult<Event> {
        let face = self.current_face();
        let c = self.job.cursor();
        // A retried inspection (the inspector died or hung) judges the scans it was asked
        // about: a second after-scan would push the before-scan out of the scanner's history
        // of two, and a restarted inspector could not get it any more.
        let after = match self.work.after.get(&face) {
            Some(&(attempt, cloud)) if attempt == c.attempt => cloud,
            _ => {
                self.go_to_scan_station(face)?;
                let (cloud, _) = self.capture(CloudPurpose::Inspect, 0, 1, face as i32)?;
                self.work.after.insert(face, (c.attempt, cloud));
                cloud
            }
        };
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
        if reply.status.code() == Some(ReplyCode::Missing) {
            // A restarted inspector gets only the scanner's last two captures: after a rework
            // attempt's after-scan the face's before-scan is not among them. The attempt
            // cannot be judged; the face is scanned before and sanded again, the attempt not
            // used up.
            let why = reply.status.message.as_str().to_owned();
            self.incident("inspector", &format!("face {face} not judged: {why}"));
            self.emit(report::Event::Unjudged { face: self.face_ref(face), why });
            self.work.before.remove(&face);
            self.work.after.remove(&face);
            return Ok(Event::Unjudged);
        }
        self.check_ok("inspector", &reply.status)?;
        let result = reply.result;
        let passed = result.verdict() == Some(Verdict::Pass);
        let reasons = describe_reasons(result.fail_reasons);
        let geometry =
            self.work.model.as_ref().and_then(|m| m.face(face)).and_then(FaceGeometry::finite);
        self.record(Record::Inspected {
            object: c.object,
            face,
            attempt: c.attempt,
            passed,
            displacement_mm: result.displacement_m * 1e3,
            overexposed_fraction: result.overexposed_fraction,
            reasons: reasons.clone(),
            geometry,
        });
        let face_done = match self.job.face_end(passed) {
            FaceEnd::Passed | FaceEnd::Rework => {
                self.record(Record::FaceDone {
                    object: c.object,
                    face,
                    attempts: c.attempt,
                    passed,
                    geometry,
                });
                true
            }
            FaceEnd::Again => false,
        };
        let face_ref = self.face_ref(face);
        self.emit(report::Event::Inspected {
            face: face_ref,
            attempt: c.attempt,
            passed,
            face_done,
            displacement_mm: result.displacement_m * 1e3,
            overexposed_pct: result.overexposed_fraction * 100.0,
            reasons,
        });
        Ok(Event::Inspected { passed })
    }

    pub(super) fn object_done(&mut self) -> StepResult<Event> {
        let object = self.job.cursor().object;
        let last = object + 1 >= self.job.cursor().objects;
        self.move_to_dock()?;
        self.leave_part(object)?;
        if last || self.config.machine.stop_belt_between_objects {
            self.stop_belt()?;
        }
        self.observe_cell_time();
        let wall_s = self.work.started_wall.map_or(0.0, |t| t.elapsed().as_secs_f64());
        let cell_s = self.work.cell_s;
        self.record(Record::ObjectDone { object, cell_s, wall_s });
        self.emit(report::Event::ObjectDone { object, cell_s, wall_s });
        self.work = ObjectWork::default();
        if object + 1 >= self.job.cursor().objects {
            self.record(Record::BatchEnded { how: "done".into(), reason: String::new() });
        }
        Ok(Event::NextObject)
    }

    /// In a safe stop: wait for a safety stop's end (its cause gone, reset, resumed), for every
    /// service, for the contact to be released; reset a converter fault met in contact, release
    /// the drives, clear the controller's stop. False while a safety stop still waits.
    pub(super) fn recover(&mut self) -> StepResult<bool> {
        if !self.safety_cleared()? {
            return Ok(false);
        }
        self.wait_all_ready()?;
        // A device lost in contact (the I/O module, the converter) answers again first, and a
        // force sensor that fell silent streams again: a controller reset before would stop
        // on a stale wrench at once, again and again.
        self.wait_device(Role::Io)?;
        self.wait_device(Role::Belt)?;
        let force = self.wait_wrenches()?;
        self.wait_contact_released(force)?;
        self.reset_belt_fault()?;
        self.after_contact()?;
        // The drives first: a controller reset while they still report safe torque off would
        // stop on it again. Released, they brake on the stopped controller's commands until
        // its reset lets it hold.
        self.device(Role::Robot, DeviceOp::Release, 0)?;
        self.controller_reset()?;
        let resume = self.job.resume_state().map_or("?", |s| s.name()).to_owned();
        self.emit(report::Event::Recovered { resume });
        Ok(true)
    }

    /// Waits (at most 10 s) until the force sensor reads less than the contact threshold: the
    /// braked drives back the object off the belt; a controller reset before that would stop
    /// again on the same force. `force` is the newest reading, N, kept until another comes.
    pub(super) fn wait_contact_released(&mut self, mut force: f64) -> StepResult<()> {
        const RELEASED_N: f64 = 10.0;
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Ok(Some(w)) = self.wrenches.latest() {
                force = force_norm(&w);
            }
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

    /// Waits until the force sensor's wrenches come again (a new one within a slice), saying
    /// once, after a second, that it waits and why; the reading's force, N.
    pub(super) fn wait_wrenches(&mut self) -> StepResult<f64> {
        let since = Instant::now();
        let mut announced = false;
        // What came before the wait says nothing of now.
        let _ = self.wrenches.latest();
        loop {
            let _ = self.wrenches.wait(Duration::from_millis(20));
            if let Ok(Some(w)) = self.wrenches.latest() {
                if announced {
                    self.device_waiting = None;
                    self.emit(report::Event::DeviceBack { device: self.service_of(Role::Sensor) });
                }
                return Ok(force_norm(&w));
            }
            if !announced && since.elapsed() > Duration::from_secs(1) {
                announced = true;
                let why = "the force sensor's wrenches stopped coming";
                self.incident(&self.service_of(Role::Sensor), &format!("waiting: {why}"));
                self.emit(report::Event::DeviceWaiting { why: why.to_owned() });
                self.device_waiting = Some(format!(
                    "waiting: {why}; check the sensor's power, its network cable and its address"
                ));
            }
            self.pause_slice()?;
        }
    }

    // -----------------------------------------------------------------------------------------
    // Motion

    pub(super) fn move_to_scan_view(&mut self, view: usize) -> StepResult<()> {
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

    /// To the docking pose (`geometry.dock-pose`).
    pub(super) fn move_to_dock(&mut self) -> StepResult<()> {
        let target = sandcell_cell::CellGeometry::default().dock_pose;
        let q = self.measured_q()?;
        let distance = q.iter().zip(&target).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        if distance < 1e-4 {
            return Ok(());
        }
        let reply = self.planner_call(PlannerOp::Dock, -1)?;
        for k in 0..u64::from(reply.segment_count) {
            self.execute(reply.first_segment_id + k)?;
        }
        Ok(())
    }

    pub(super) fn go_to_scan_station(&mut self, face: u32) -> StepResult<()> {
        let reply = self.planner_call(PlannerOp::ToScanStation, face as i32)?;
        for k in 0..u64::from(reply.segment_count) {
            self.execute(reply.first_segment_id + k)?;
        }
        Ok(())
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

/// States whose step works on the part in the gripper (taken at homing, left at the object's
/// end). Not the sanding and the retract: a part found lost in contact is retracted first
/// and found so before its inspection.
fn needs_part(state: State) -> bool {
    matches!(
        state,
        State::Scanning
            | State::Modeling
            | State::Planning
            | State::Transition
            | State::Approach
            | State::Inspecting
    )
}

/// The magnitude of a wrench's force, N.
fn force_norm(w: &sandcell_ipc::msg::WrenchSample) -> f64 {
    (w.force[0].powi(2) + w.force[1].powi(2) + w.force[2].powi(2)).sqrt()
}
