//! The job state machine: an explicit transition table, pure (no processes, no clock).
//!
//! ```text
//! idle ─start→ homing ─homed→ scanning(view 0..n) ─captured×n→ modeling ─built→ planning
//!   planning ─planned→ transition ─done→ approach ─done→ sanding ─done→ retract ─done→ inspecting
//!   inspecting ─passed / attempts used up→ transition (next face) | object_done
//!   inspecting ─failed→ transition (same face, next attempt)
//!   object_done ─next→ homing (next object) | batch_done
//! pause (working states) → paused ─resume→ where it paused
//! abort (not finished) → aborted;  fault (any) → fault
//! safe_stop (working states) → safe_stop ─recovered→ the state the recovery names
//! ```
//!
//! The face counter moves only on `inspected`, so a face interrupted by a failure is resumed,
//! never skipped, and its attempt is counted once. What a failure of each service means in each
//! state is [`recovery`].

use sandcell_ipc::msg::JobState as State;

/// Where the job is within the batch.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cursor {
    /// The object, 0-based.
    pub object: u32,
    /// Objects in the batch.
    pub objects: u32,
    /// The scan view, 0-based.
    pub view: u32,
    /// Views of a scan set.
    pub views: u32,
    /// Position of the face in the planned order, 0-based.
    pub face_position: u32,
    /// Faces left to sand on this object when it was planned.
    pub faces: u32,
    /// Sanding attempt on the face, 1-based (0: none yet).
    pub attempt: u32,
    /// Attempts allowed per face.
    pub max_attempts: u32,
}

/// What happened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Event {
    /// Begin the batch.
    Start,
    /// The part is taken at the dock, the sensor biased, the robot at the first scan view.
    Homed,
    /// A scan view was captured.
    ViewCaptured,
    /// The model was built.
    ModelBuilt,
    /// The faces to sand were planned (those not done already).
    Planned {
        /// How many.
        faces: u32,
    },
    /// The current segment (transition, approach, sanding, retract) ended as planned.
    SegmentDone,
    /// The face was judged.
    Inspected {
        /// It passed.
        passed: bool,
    },
    /// The face could not be judged (its before-scan is lost): it is scanned and sanded again
    /// in the same attempt.
    Unjudged,
    /// Go on after an object is done.
    NextObject,
    /// Stop after the current step.
    Pause,
    /// Go on from where the job paused.
    Resume,
    /// End the batch.
    Abort,
    /// Drives braked; recovery pending.
    SafeStop {
        /// Why.
        reason: String,
        /// The state to go on from once recovered.
        then: State,
    },
    /// The cause of the safe stop is gone.
    Recovered,
    /// Something the cell cannot recover from by itself.
    Fault(String),
}

impl Event {
    /// A short name for messages.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Start => "start",
            Self::Homed => "homed",
            Self::ViewCaptured => "view_captured",
            Self::ModelBuilt => "model_built",
            Self::Planned { .. } => "planned",
            Self::SegmentDone => "segment_done",
            Self::Inspected { .. } => "inspected",
            Self::Unjudged => "unjudged",
            Self::NextObject => "next_object",
            Self::Pause => "pause",
            Self::Resume => "resume",
            Self::Abort => "abort",
            Self::SafeStop { .. } => "safe_stop",
            Self::Recovered => "recovered",
            Self::Fault(_) => "fault",
        }
    }
}

/// An event that does not fit the state: nothing changed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{event} is not allowed in state {state}{}", if .why.is_empty() { String::new() } else { format!(": {}", .why) })]
pub struct Refused {
    /// The state.
    pub state: &'static str,
    /// The event.
    pub event: &'static str,
    /// Why, if more can be said.
    pub why: String,
}

/// What becomes of a face when it was judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaceEnd {
    /// Passed on this attempt.
    Passed,
    /// Failed; it is sanded again.
    Again,
    /// Failed on its last attempt: marked for rework.
    Rework,
}

/// The job.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Job {
    state: State,
    cursor: Cursor,
    /// While paused or safe-stopped: the state to go on from.
    resume: Option<State>,
    reason: String,
    /// Attempts already judged, per face of the coming or current plan (a resumed batch).
    judged: Vec<u32>,
}

/// States in which the robot works on the object (a pause or safe stop can interrupt them).
pub fn is_working(state: State) -> bool {
    matches!(
        state,
        State::Homing
            | State::Scanning
            | State::Modeling
            | State::Planning
            | State::Transition
            | State::Approach
            | State::Sanding
            | State::Retract
            | State::Inspecting
            | State::ObjectDone
    )
}

/// States in which the object may touch the belt.
pub fn in_contact(state: State) -> bool {
    matches!(state, State::Approach | State::Sanding | State::Retract)
}

/// States in which the robot moves under the controller.
pub fn robot_moves(state: State) -> bool {
    matches!(
        state,
        State::Homing
            | State::Scanning
            | State::Transition
            | State::Approach
            | State::Sanding
            | State::Retract
            | State::Inspecting
    )
}

impl Job {
    /// An idle job over `objects` objects, `views` scan views and `max_attempts` per face.
    pub fn new(objects: u32, views: u32, max_attempts: u32) -> Self {
        Self {
            state: State::Idle,
            cursor: Cursor { objects, views, max_attempts, ..Cursor::default() },
            resume: None,
            reason: String::new(),
            judged: Vec::new(),
        }
    }

    /// The attempts already judged for each face of the plan about to be applied, in its
    /// order (from the journal, when a batch is resumed): a face's attempts go on from there,
    /// so that a resume never grants a face more than its attempts.
    pub fn set_judged(&mut self, judged: Vec<u32>) {
        self.judged = judged;
    }

    fn first_attempt(&self, position: u32) -> u32 {
        self.judged.get(position as usize).copied().unwrap_or(0) + 1
    }

    /// A job that resumes at object `object` (the journal's), before homing.
    pub fn resumed_at(objects: u32, views: u32, max_attempts: u32, object: u32) -> Self {
        let mut job = Self::new(objects, views, max_attempts);
        job.cursor.object = object;
        job
    }

    /// Rewinds the cursor to the beginning of `state` for a redo from it: a scan set begins
    /// again at its first view (the modeler that held the captured views lost them).
    pub fn rewind_to(&mut self, state: State) {
        if state == State::Scanning {
            self.cursor.view = 0;
        }
    }

    /// While paused: go on from `state` on resume instead of the step the pause came before
    /// (the part taken again at the dock and scanned, once the wrong part was left there).
    pub fn resume_from(&mut self, state: State) {
        if self.state == State::Paused {
            self.resume = Some(state);
            self.rewind_to(state);
        }
    }

    /// The state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The cursor.
    pub fn cursor(&self) -> Cursor {
        self.cursor
    }

    /// While paused or safe-stopped, the state it goes on from.
    pub fn resume_state(&self) -> Option<State> {
        self.resume
    }

    /// Why the job is in fault or safe stop; empty otherwise.
    pub fn reason(&self) -> &str {
        &self.reason
    }

    /// True in a state the job does not leave by itself.
    pub fn is_finished(&self) -> bool {
        matches!(self.state, State::BatchDone | State::Aborted | State::Fault)
    }

    /// What [`Event::Inspected`] would make of the current face.
    pub fn face_end(&self, passed: bool) -> FaceEnd {
        if passed {
            FaceEnd::Passed
        } else if self.cursor.attempt >= self.cursor.max_attempts {
            FaceEnd::Rework
        } else {
            FaceEnd::Again
        }
    }

    /// Applies `event`: the new state, or the refusal (and nothing changed).
    pub fn apply(&mut self, event: Event) -> Result<State, Refused> {
        let next = self.next(&event)?;
        let c = &mut self.cursor;
        match (&event, self.state) {
            (Event::Start, _) => {
                c.view = 0;
            }
            (Event::Homed, _) => c.view = 0,
            (Event::ViewCaptured, _) if next == State::Scanning => c.view += 1,
            (Event::Planned { faces }, _) => {
                c.faces = *faces;
                c.face_position = 0;
                c.attempt = 0;
                if *faces > 0 {
                    self.cursor.attempt = self.first_attempt(0);
                }
            }
            (Event::Inspected { passed }, _) => {
                let end = if *passed {
                    FaceEnd::Passed
                } else if c.attempt >= c.max_attempts {
                    FaceEnd::Rework
                } else {
                    FaceEnd::Again
                };
                match end {
                    FaceEnd::Again => c.attempt += 1,
                    FaceEnd::Passed | FaceEnd::Rework => {
                        c.face_position += 1;
                        c.attempt = 0;
                        if self.cursor.face_position < self.cursor.faces {
                            self.cursor.attempt = self.first_attempt(self.cursor.face_position);
                        }
                    }
                }
            }
            (Event::NextObject, _) if next == State::Homing => {
                self.judged.clear();
                let c = &mut self.cursor;
                c.object += 1;
                c.faces = 0;
                c.face_position = 0;
                c.attempt = 0;
                c.view = 0;
            }
            (Event::Pause, from) => self.resume = Some(from),
            (Event::SafeStop { reason, then }, _) => {
                self.resume = Some(*then);
                self.reason.clone_from(reason);
            }
            (Event::Resume | Event::Recovered, _) => {
                self.resume = None;
                self.reason.clear();
            }
            (Event::Fault(reason), _) => self.reason.clone_from(reason),
            (Event::Abort, _) => self.resume = None,
            _ => {}
        }
        self.state = next;
        Ok(next)
    }

    /// The transition table.
    fn next(&self, event: &Event) -> Result<State, Refused> {
        let refuse = |why: &str| Refused {
            state: self.state.name(),
            event: event.name(),
            why: why.to_owned(),
        };
        let c = &self.cursor;
        let s = self.state;
        match event {
            Event::Fault(_) => return Ok(State::Fault),
            Event::Abort if self.is_finished() => return Err(refuse("the batch has ended")),
            Event::Abort => return Ok(State::Aborted),
            Event::SafeStop { then, .. } => {
                return if is_working(s) || (s == State::Paused) || s == State::SafeStop {
                    if is_working(*then) {
                        Ok(State::SafeStop)
                    } else {
                        Err(refuse("recovery must go on in a working state"))
                    }
                } else {
                    Err(refuse("the robot is not working"))
                };
            }
            Event::Pause if is_working(s) => return Ok(State::Paused),
            Event::Pause => return Err(refuse("only a working job can pause")),
            _ => {}
        }
        let next = match (s, event) {
            (State::Idle, Event::Start) if c.object < c.objects => State::Homing,
            (State::Idle, Event::Start) => return Err(refuse("every object of the batch is done")),
            (State::Homing, Event::Homed) => State::Scanning,
            (State::Scanning, Event::ViewCaptured) if c.view + 1 < c.views => State::Scanning,
            (State::Scanning, Event::ViewCaptured) => State::Modeling,
            (State::Modeling, Event::ModelBuilt) => State::Planning,
            (State::Planning, Event::Planned { faces: 0 }) => State::ObjectDone,
            (State::Planning, Event::Planned { .. }) => State::Transition,
            (State::Transition, Event::SegmentDone) => State::Approach,
            (State::Approach, Event::SegmentDone) => State::Sanding,
            (State::Sanding, Event::SegmentDone) => State::Retract,
            (State::Retract, Event::SegmentDone) => State::Inspecting,
            (State::Inspecting, Event::Inspected { passed }) => match self.face_end(*passed) {
                FaceEnd::Again => State::Transition,
                FaceEnd::Passed | FaceEnd::Rework if c.face_position + 1 < c.faces => {
                    State::Transition
                }
                FaceEnd::Passed | FaceEnd::Rework => State::ObjectDone,
            },
            (State::Inspecting, Event::Unjudged) => State::Transition,
            (State::ObjectDone, Event::NextObject) if c.object + 1 < c.objects => State::Homing,
            (State::ObjectDone, Event::NextObject) => State::BatchDone,
            (State::Paused, Event::Resume) => self.resume.unwrap_or(State::Idle),
            (State::SafeStop, Event::Recovered) => self.resume.unwrap_or(State::Homing),
            (State::SafeStop, Event::Resume) => {
                return Err(refuse("a safe stop ends when its cause is gone (recovered)"));
            }
            _ => return Err(refuse("")),
        };
        Ok(next)
    }
}

/// A failing part of the cell, by what it does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The robot drives and fixture (or the simulator, which also serves the sensor and
    /// the scanner).
    Robot,
    /// The force sensor.
    Sensor,
    /// The scanner.
    Scanner,
    /// The modeler.
    Modeler,
    /// The planner.
    Planner,
    /// The controller.
    Controller,
    /// The inspector.
    Inspector,
    /// The I/O module (gripper, back plate, safety circuit, panel).
    Io,
    /// The belt's converter.
    Belt,
}

impl Role {
    /// Every role.
    pub const ALL: [Self; 9] = [
        Self::Robot,
        Self::Sensor,
        Self::Scanner,
        Self::Modeler,
        Self::Planner,
        Self::Controller,
        Self::Inspector,
        Self::Io,
        Self::Belt,
    ];
}

/// How the job recovers when a service fails in a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Recovery {
    /// The service plays no part in this state: go on; the job waits for it when it next needs
    /// it (and re-plans or re-biases if it lost what it held).
    Continue,
    /// Redo the current step once the service is back (its request was lost).
    Retry,
    /// Redo from this state once the service is back (what the service held is lost).
    RedoFrom(State),
    /// The robot may be moving: safe stop (the drives brake by their watchdog or on request),
    /// then, once the service is back, go on from this state from the robot's measured pose.
    SafeStopThen(State),
}

/// What a failure of `role` in `state` means and how the job recovers.
///
/// - Controller while the robot moves: its joint commands stop, the drives brake through their
///   5 ms watchdog; after the restart the robot is released and moved on from its measured pose:
///   a face interrupted anywhere from its transition to its retract is resumed at its
///   transition with the same attempt (not skipped, not counted twice).
/// - Robot drives (the simulator): the robot's state and the mounted object are lost: safe
///   stop and redo the object from homing (mount, bias, scan, model, plan); faces already
///   passed stay passed (the journal).
/// - Force sensor in or near contact: the controller stops on the stale wrench: safe stop, then
///   the face from its transition; elsewhere go on (it is biased again before the next contact).
/// - Scanner while capturing: retry the capture.
/// - Modeler while the views are collected or the model is built: the views are lost: scan
///   again. Later the model lives on in the planner, the controller and the inspector.
/// - Planner while planning: plan again. Later the controller holds the published segments;
///   the job re-plans when it next needs a segment.
/// - Inspector while judging: judge again.
/// - I/O module or belt converter in or near contact (the back plate, the belt): safe stop,
///   then the face from its transition; elsewhere go on (the job asks them again when it next
///   needs them).
pub fn recovery(state: State, role: Role) -> Recovery {
    use Recovery::{Continue, RedoFrom, Retry, SafeStopThen};
    let face =
        matches!(state, State::Transition | State::Approach | State::Sanding | State::Retract);
    match role {
        Role::Controller if face => SafeStopThen(State::Transition),
        Role::Controller if robot_moves(state) => SafeStopThen(state),
        // The drives' process lost in a face: the robot stands where it braked (on the belt,
        // say) and the face is done again from its transition, which leaves the belt first. A
        // simulator that restarted is at power-on: the transition finds the part gone and the
        // job goes back to homing.
        Role::Robot if face => SafeStopThen(State::Transition),
        Role::Robot if is_working(state) && state != State::ObjectDone => {
            SafeStopThen(State::Homing)
        }
        Role::Sensor if in_contact(state) => SafeStopThen(State::Transition),
        Role::Scanner if matches!(state, State::Scanning | State::Inspecting) => Retry,
        Role::Modeler if matches!(state, State::Scanning | State::Modeling) => {
            RedoFrom(State::Scanning)
        }
        Role::Planner if state == State::Planning => Retry,
        Role::Inspector if state == State::Inspecting => Retry,
        Role::Io | Role::Belt if in_contact(state) => SafeStopThen(State::Transition),
        _ => Continue,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(job: &mut Job, events: &[Event]) -> Vec<State> {
        events.iter().map(|e| job.apply(e.clone()).unwrap_or_else(|r| panic!("{r}"))).collect()
    }

    fn face(passed: bool) -> Vec<Event> {
        vec![
            Event::SegmentDone,
            Event::SegmentDone,
            Event::SegmentDone,
            Event::SegmentDone,
            Event::Inspected { passed },
        ]
    }

    #[test]
    fn a_batch_runs_through_every_state_in_order() {
        let mut job = Job::new(2, 3, 2);
        let mut events = vec![Event::Start, Event::Homed];
        events.extend(std::iter::repeat_n(Event::ViewCaptured, 3));
        events.extend([Event::ModelBuilt, Event::Planned { faces: 2 }]);
        events.extend(face(true));
        events.extend(face(false));
        events.extend(face(true));
        let states = run(&mut job, &events);
        use State::*;
        assert_eq!(
            states,
            [
                Homing, Scanning, Scanning, Scanning, Modeling, Planning,
                Transition, // face 1
                Approach, Sanding, Retract, Inspecting, Transition, // face 2, attempt 1
                Approach, Sanding, Retract, Inspecting, Transition, // face 2, attempt 2
                Approach, Sanding, Retract, Inspecting, ObjectDone,
            ]
        );
        assert_eq!(job.cursor().face_position, 2);
        assert_eq!(job.apply(Event::NextObject), Ok(Homing));
        assert_eq!(job.cursor().object, 1);
        assert_eq!(job.cursor().attempt, 0);
        run(
            &mut job,
            &[Event::Homed, Event::ViewCaptured, Event::ViewCaptured, Event::ViewCaptured],
        );
        assert_eq!(job.state(), Modeling);
        run(&mut job, &[Event::ModelBuilt, Event::Planned { faces: 0 }]);
        assert_eq!(job.state(), ObjectDone);
        assert_eq!(job.apply(Event::NextObject), Ok(BatchDone));
        assert!(job.is_finished());
    }

    #[test]
    fn a_face_that_cannot_be_judged_is_sanded_again_in_the_same_attempt() {
        let mut job = Job::new(1, 3, 2);
        let mut events = vec![Event::Start, Event::Homed];
        events.extend(std::iter::repeat_n(Event::ViewCaptured, 3));
        events.extend([Event::ModelBuilt, Event::Planned { faces: 1 }]);
        events.extend(face(false));
        run(&mut job, &events);
        let attempt = job.cursor().attempt;
        let mut again = face(true);
        again[4] = Event::Unjudged;
        assert_eq!(run(&mut job, &again).last(), Some(&State::Transition));
        assert_eq!(job.cursor().attempt, attempt, "the attempt is not used up");
        assert_eq!(job.cursor().face_position, 0);
        assert_eq!(run(&mut job, &face(true)).last(), Some(&State::ObjectDone));
    }

    #[test]
    fn a_redo_from_scanning_begins_the_scan_set_again_at_its_first_view() {
        let mut job = Job::new(1, 3, 3);
        run(&mut job, &[Event::Start, Event::Homed, Event::ViewCaptured, Event::ViewCaptured]);
        run(&mut job, &[Event::ViewCaptured]);
        assert_eq!(job.state(), State::Modeling);
        let then = match recovery(State::Modeling, Role::Modeler) {
            Recovery::RedoFrom(then) => then,
            other => panic!("{other:?}"),
        };
        run(&mut job, &[Event::SafeStop { reason: "modeler died".into(), then }]);
        job.rewind_to(then);
        assert_eq!(run(&mut job, &[Event::Recovered]), [State::Scanning]);
        assert_eq!(job.cursor().view, 0);
    }

    #[test]
    fn the_scan_cursor_counts_views_and_the_face_cursor_counts_attempts() {
        let mut job = Job::new(1, 3, 3);
        run(&mut job, &[Event::Start, Event::Homed]);
        assert_eq!(job.cursor().view, 0);
        run(&mut job, &[Event::ViewCaptured]);
        assert_eq!(job.cursor().view, 1);
        run(&mut job, &[Event::ViewCaptured, Event::ViewCaptured, Event::ModelBuilt]);
        run(&mut job, &[Event::Planned { faces: 1 }]);
        assert_eq!((job.cursor().face_position, job.cursor().attempt), (0, 1));
        for attempt in 1..=3 {
            assert_eq!(job.cursor().attempt, attempt);
            assert_eq!(
                job.face_end(false),
                if attempt < 3 { FaceEnd::Again } else { FaceEnd::Rework }
            );
            run(&mut job, &face(false));
        }
        // Three failed attempts: marked for rework, the object is done.
        assert_eq!(job.state(), State::ObjectDone);
        assert_eq!(job.cursor().face_position, 1);
    }

    #[test]
    fn a_resumed_face_goes_on_from_the_attempts_the_journal_judged() {
        let mut job = Job::new(1, 1, 3);
        run(&mut job, &[Event::Start, Event::Homed, Event::ViewCaptured, Event::ModelBuilt]);
        job.set_judged(vec![2, 0]);
        run(&mut job, &[Event::Planned { faces: 2 }]);
        assert_eq!(job.cursor().attempt, 3, "two attempts judged before the resume");
        assert_eq!(job.face_end(false), FaceEnd::Rework);
        run(&mut job, &face(false));
        assert_eq!((job.cursor().face_position, job.cursor().attempt), (1, 1));
    }

    #[test]
    fn pause_and_resume_go_on_where_the_job_paused() {
        let mut job = Job::new(1, 1, 1);
        run(&mut job, &[Event::Start, Event::Homed, Event::ViewCaptured, Event::ModelBuilt]);
        run(&mut job, &[Event::Planned { faces: 1 }, Event::SegmentDone]);
        assert_eq!(job.apply(Event::Pause), Ok(State::Paused));
        assert_eq!(job.resume_state(), Some(State::Approach));
        assert!(job.apply(Event::SegmentDone).is_err(), "paused: nothing moves");
        assert!(job.apply(Event::Pause).is_err());
        assert_eq!(job.apply(Event::Resume), Ok(State::Approach));
        assert_eq!(job.resume_state(), None);
    }

    #[test]
    fn abort_ends_any_unfinished_state_and_fault_comes_from_every_state() {
        for state_events in prefixes() {
            let mut job = Job::new(1, 1, 1);
            run(&mut job, &state_events);
            let before = job.state();
            let mut aborted = job.clone();
            match aborted.apply(Event::Abort) {
                Ok(s) => assert_eq!(s, State::Aborted, "from {before:?}"),
                Err(_) => assert!(job.is_finished(), "abort refused in {before:?}"),
            }
            let mut faulted = job.clone();
            assert_eq!(faulted.apply(Event::Fault("planner failed".into())), Ok(State::Fault));
            assert_eq!(faulted.reason(), "planner failed");
        }
    }

    /// Event sequences that reach every state of a one-object, one-view, one-face job.
    fn prefixes() -> Vec<Vec<Event>> {
        let full = [
            Event::Start,
            Event::Homed,
            Event::ViewCaptured,
            Event::ModelBuilt,
            Event::Planned { faces: 1 },
            Event::SegmentDone,
            Event::SegmentDone,
            Event::SegmentDone,
            Event::SegmentDone,
            Event::Inspected { passed: true },
            Event::NextObject,
        ];
        let mut out: Vec<Vec<Event>> = (0..=full.len()).map(|n| full[..n].to_vec()).collect();
        out.push(vec![Event::Start, Event::Pause]);
        out.push(vec![
            Event::Start,
            Event::SafeStop { reason: "controller died".into(), then: State::Homing },
        ]);
        out.push(vec![Event::Start, Event::Abort]);
        out.push(vec![Event::Start, Event::Fault("the planner failed".into())]);
        out
    }

    #[test]
    fn every_state_is_reached_and_every_unlisted_event_is_refused_without_change() {
        let all_events = [
            Event::Start,
            Event::Homed,
            Event::ViewCaptured,
            Event::ModelBuilt,
            Event::Planned { faces: 1 },
            Event::SegmentDone,
            Event::Inspected { passed: true },
            Event::Inspected { passed: false },
            Event::NextObject,
            Event::Resume,
            Event::Recovered,
        ];
        let mut reached = std::collections::BTreeSet::new();
        for prefix in prefixes() {
            let mut job = Job::new(1, 1, 1);
            run(&mut job, &prefix);
            reached.insert(job.state().code());
            for event in &all_events {
                let mut probe = job.clone();
                if let Err(refused) = probe.apply(event.clone()) {
                    assert_eq!(probe, job, "a refused {event:?} changed the job");
                    assert_eq!(refused.state, job.state().name());
                }
            }
        }
        let missing: Vec<_> =
            State::ALL.iter().filter(|s| !reached.contains(&s.code())).map(|s| s.name()).collect();
        assert!(missing.is_empty(), "states never reached: {missing:?}");
        let mut idle = Job::new(1, 1, 1);
        let refused = idle.apply(Event::SegmentDone).unwrap_err();
        assert_eq!(refused.to_string(), "segment_done is not allowed in state idle");
    }

    #[test]
    fn a_safe_stop_resumes_the_face_where_recovery_says_and_keeps_its_attempt() {
        let mut job = Job::new(1, 1, 3);
        run(&mut job, &[Event::Start, Event::Homed, Event::ViewCaptured, Event::ModelBuilt]);
        run(&mut job, &[Event::Planned { faces: 2 }]);
        run(&mut job, &face(true));
        run(&mut job, &[Event::SegmentDone, Event::SegmentDone]);
        assert_eq!(job.state(), State::Sanding);
        let before = job.cursor();
        let Recovery::SafeStopThen(then) = recovery(job.state(), Role::Controller) else {
            panic!("the controller dying while sanding is a safe stop");
        };
        assert_eq!(then, State::Transition);
        job.apply(Event::SafeStop { reason: "controller died".into(), then }).unwrap();
        assert_eq!(job.state(), State::SafeStop);
        assert_eq!(job.reason(), "controller died");
        assert!(job.apply(Event::Resume).is_err(), "a safe stop is left by recovery");
        assert_eq!(job.apply(Event::Recovered), Ok(State::Transition));
        assert_eq!(job.cursor(), before, "same face, same attempt");
        assert!(job.reason().is_empty());
        // A safe stop cannot send the job to a state that does no work.
        let mut stopped = job.clone();
        assert!(stopped.apply(Event::SafeStop { reason: "x".into(), then: State::Idle }).is_err());
    }

    #[test]
    fn the_recovery_table_covers_every_service_in_every_state() {
        use Recovery::*;
        use State::*;
        for state in State::ALL {
            for role in Role::ALL {
                let r = recovery(*state, role);
                // Never a safe stop where the robot is idle; every redo goes to a working state.
                match r {
                    SafeStopThen(then) | RedoFrom(then) => assert!(is_working(then)),
                    // A retried step may end a running segment first: never in contact.
                    Retry => {
                        assert!(is_working(*state) && !in_contact(*state), "{state:?} {role:?}")
                    }
                    Continue => {}
                }
                if !is_working(*state) {
                    assert_eq!(r, Continue, "{state:?} {role:?}");
                }
            }
        }
        assert_eq!(recovery(Sanding, Role::Controller), SafeStopThen(Transition));
        assert_eq!(recovery(Inspecting, Role::Controller), SafeStopThen(Inspecting));
        assert_eq!(recovery(Sanding, Role::Robot), SafeStopThen(Transition));
        assert_eq!(recovery(Scanning, Role::Robot), SafeStopThen(Homing));
        assert_eq!(recovery(Approach, Role::Sensor), SafeStopThen(Transition));
        assert_eq!(recovery(Transition, Role::Sensor), Continue);
        assert_eq!(recovery(Scanning, Role::Scanner), Retry);
        assert_eq!(recovery(Modeling, Role::Modeler), RedoFrom(Scanning));
        assert_eq!(recovery(Sanding, Role::Modeler), Continue);
        assert_eq!(recovery(Planning, Role::Planner), Retry);
        assert_eq!(recovery(Sanding, Role::Planner), Continue);
        assert_eq!(recovery(Inspecting, Role::Inspector), Retry);
        assert_eq!(recovery(Idle, Role::Controller), Continue);
    }

    #[test]
    fn contact_states_are_the_ones_near_the_belt() {
        let contact: Vec<_> =
            State::ALL.iter().filter(|s| in_contact(**s)).map(|s| s.name()).collect();
        assert_eq!(contact, ["approach", "sanding", "retract"]);
    }
}
