//! How the job asks the services: each request sent once its service is ready and waited for
//! in short slices; between the slices the cell is looked after (shutdown, operator commands,
//! the cell state) and every service watched, so that a service that dies, hangs or restarts
//! while the job waits on it interrupts the step, and each failure of a service (one
//! generation of its process) is acted on and journalled exactly once.

use std::fmt::Debug;
use std::rc::Rc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use iceoryx2::prelude::ZeroCopySend;
use sandcell_ipc::msg::{
    CloudPurpose, ControllerOp, ControllerReply, ControllerRequest, DeviceOp, DeviceRequest,
    Health, ModelerOp, ModelerReply, ModelerRequest, PlannerOp, PlannerReply, PlannerRequest,
    ReplyCode, ReplyStatus, ScannerOp, ScannerRequest, SegmentOutcome, safety_flags,
};
use sandcell_ipc::port::{CallError, Client, Pending};

use super::{Cell, Interrupt, SLICE, StepResult};
use crate::config::Clock;
use crate::machine::{Recovery, Role, recovery};
use crate::process::ProcessEvent;
use crate::report;

impl Cell {
    /// A modeler request on the current scan set.
    pub(super) fn modeler_call(
        &mut self,
        op: ModelerOp,
        timeout: Duration,
    ) -> StepResult<ModelerReply> {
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

    /// A planner request from the measured pose; re-plans first if the planner restarted
    /// since the plan was made (it lost the plan), also when the restart is noticed only by
    /// the new planner's answer (it died between the plan and this request).
    pub(super) fn planner_call(&mut self, op: PlannerOp, face_id: i32) -> StepResult<PlannerReply> {
        let needs_plan = !matches!(op, PlannerOp::ScanView | PlannerOp::Dock | PlannerOp::Plan);
        let mut replanned = false;
        loop {
            if needs_plan && self.generation(Role::Planner) != self.work.planner_generation {
                self.emit(report::Event::Replanning);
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

    pub(super) fn execute_segment(&mut self, k: usize) -> StepResult<ControllerReply> {
        let Some(&segment) = self.work.segments.get(k) else {
            return Err(Interrupt::Fatal(format!("segment {k} of the face was not planned")));
        };
        self.execute(segment)
    }

    /// Executes one published segment to its end.
    pub(super) fn execute(&mut self, segment_id: u64) -> StepResult<ControllerReply> {
        self.moving = true;
        // One more look at the safety circuit before the robot counts as at rest: a door
        // opened during the move is a door opened in motion, also when its I/O state is read
        // only after the move's end (in lockstep a short move can end within one look).
        let outcome = self.execute_moving(segment_id).and_then(|reply| {
            self.watch_machine()?;
            Ok(reply)
        });
        self.moving = false;
        outcome
    }

    fn execute_moving(&mut self, segment_id: u64) -> StepResult<ControllerReply> {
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
            return Err(Interrupt::SafeStopped {
                why: format!(
                    "the controller refused segment {segment_id}, it is in a safe stop: {}",
                    safety_flags::describe(accepted.safety_flags)
                ),
                flags: accepted.safety_flags,
            });
        }
        self.check_ok("controller", &accepted.status)?;
        let done =
            self.wait(Role::Controller, generation, &client, &pending, Duration::from_secs(3600))?;
        match SegmentOutcome::from_code(done.outcome) {
            Some(SegmentOutcome::Completed) => {
                self.check_ok("controller", &done.status)?;
                Ok(done)
            }
            Some(SegmentOutcome::SafeStopped) => Err(Interrupt::SafeStopped {
                why: format!(
                    "the controller stopped segment {segment_id}: {}",
                    safety_flags::describe(done.safety_flags)
                ),
                flags: done.safety_flags,
            }),
            other => Err(Interrupt::Fatal(format!(
                "segment {segment_id} ended {:?}",
                other.map(|o| o.name())
            ))),
        }
    }

    pub(super) fn capture(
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

    pub(super) fn device(&mut self, role: Role, op: DeviceOp, arg: u32) -> StepResult<()> {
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

    pub(super) fn bias_sensor(&mut self) -> StepResult<()> {
        let generation = self.generation(Role::Sensor);
        self.device(Role::Sensor, DeviceOp::Bias, 0)?;
        self.biased_generation = generation;
        Ok(())
    }

    pub(super) fn bias_sensor_if_restarted(&mut self) -> StepResult<()> {
        if self.generation(Role::Sensor) != self.biased_generation {
            self.emit(report::Event::Rebiasing);
            self.bias_sensor()?;
        }
        Ok(())
    }

    pub(super) fn controller_reset(&mut self) -> StepResult<()> {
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
    pub(super) fn hold_robot(&mut self) {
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
    pub(super) fn brake_robot(&mut self) {
        let request_id = self.request_id();
        let request = DeviceRequest { request_id, op: DeviceOp::Brake.code(), arg: 0 };
        if let Ok(pending) = self.robot.request(request) {
            let _ = self.robot.wait_reply(&pending, Duration::from_millis(500));
        }
    }

    pub(super) fn measured_q(&mut self) -> StepResult<[f64; 4]> {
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
                return Err(self.lost(Role::Robot, None, "no joint state for 10 s"));
            }
            self.pause_slice()?;
        }
    }

    /// Adds the cell time passed since the last look to the object's.
    pub(super) fn observe_cell_time(&mut self) {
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

    pub(super) fn generation(&self, role: Role) -> u64 {
        self.manager.status(&self.service_of(role)).map_or(0, |s| s.generation)
    }

    // -----------------------------------------------------------------------------------------
    // Waiting: every wait runs in slices, and between them the job looks after the cell.

    /// Sends `request` to the service of `role` once it is ready, and waits for its reply.
    pub(super) fn call<Req, Rep>(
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
    pub(super) fn send<Req, Rep>(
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
            let pending = client
                .request(request)
                .map_err(|e| self.lost(role, Some(generation), &e.to_string()))?;
            if pending.reached_a_server() {
                return Ok((pending, generation));
            }
            if Instant::now() > deadline {
                return Err(self.lost(
                    role,
                    None,
                    &format!("no server took the request within {timeout:?}"),
                ));
            }
            self.pause_slice()?;
        }
    }

    pub(super) fn wait<Req, Rep>(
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
                Err(error) => return Err(self.lost(role, Some(generation), &error.to_string())),
            }
            if self.generation(role) != generation {
                return Err(self.lost(role, Some(generation), "it restarted before it replied"));
            }
            self.between()?;
            if Instant::now() > deadline {
                return Err(self.lost(role, None, &format!("no reply within {timeout:?}")));
            }
        }
    }

    /// The step lost the service of `role`; `failed`: the generation of its process that
    /// failed, when the loss is a failure of the process (it died, restarted or cut the
    /// connection), so that the failure is journalled once however many places see it.
    pub(super) fn lost(&self, role: Role, failed: Option<u64>, why: &str) -> Interrupt {
        Interrupt::Lost { service: self.service_of(role), role, why: why.to_owned(), failed }
    }

    /// Waits until the service of `role` is ready.
    pub(super) fn wait_ready(&mut self, role: Role) -> StepResult<()> {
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
    pub(super) fn wait_all_ready(&mut self) -> StepResult<()> {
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
                    self.emit(report::Event::AllReady);
                }
                return Ok(());
            }
            if !announced {
                announced = true;
                let waiting: Vec<&str> =
                    statuses.iter().filter(|s| !ready(s)).map(|s| s.name.as_str()).collect();
                let services = waiting.into_iter().map(str::to_owned).collect();
                self.emit(report::Event::WaitingFor { services });
            }
            self.pause_slice()?;
        }
    }

    /// One slice of idling: sleeps until a command arrives or the slice ends, then looks after
    /// the cell.
    pub(super) fn pause_slice(&mut self) -> StepResult<()> {
        if let Err(error) = self.commands.wait(SLICE) {
            tracing::warn!(%error, "supervisor command wait failed");
            std::thread::sleep(SLICE);
        }
        self.between()
    }

    /// Between two slices of a wait: shutdown, operator commands, failed services, the cell
    /// state, the safety circuit.
    pub(super) fn between(&mut self) -> StepResult<()> {
        if self.shutdown.load(Ordering::Relaxed) {
            return Err(Interrupt::Shutdown);
        }
        self.serve_commands();
        for event in self.manager.events() {
            let event = match event {
                ProcessEvent::Exited { service, status, failure: true } => {
                    report::Event::ProcessEnded { service, status }
                }
                ProcessEvent::Stopping { service, reason } => {
                    report::Event::ProcessStopping { service, reason }
                }
                ProcessEvent::RestartScheduled { service, after, in_window } => {
                    report::Event::RestartScheduled {
                        service,
                        after_ms: after.as_millis() as u64,
                        in_window,
                    }
                }
                ProcessEvent::GaveUp { service, reason } => {
                    report::Event::GaveUp { service, reason }
                }
                ProcessEvent::Cleaned { service, nodes } => {
                    report::Event::DeadNodesRemoved { service, nodes: nodes.len() }
                }
                _ => continue,
            };
            self.emit(event);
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
            if self.handled_failure.get(&status.name) == Some(&failed) {
                continue;
            }
            let Some(role) = self.roles_of(&status.name).first().copied() else {
                self.handled_failure.insert(status.name.clone(), failed);
                continue;
            };
            let why = if status.reason.is_empty() {
                format!("is {}", status.health.name())
            } else {
                format!("is {}: {}", status.health.name(), status.reason)
            };
            if recovery(state, role) != Recovery::Continue {
                // `handle` journals it and marks it handled.
                let service = status.name.clone();
                return Err(Interrupt::Lost { service, role, why, failed: Some(failed) });
            }
            self.handled_failure.insert(status.name.clone(), failed);
            self.emit(report::Event::ServiceFailed {
                state: state.name().to_owned(),
                service: status.name.clone(),
                why: why.clone(),
            });
            self.incident(&status.name, &format!("{why}; recovery: Continue"));
        }
        self.watch_machine()
    }

    pub(super) fn check_ok(&self, service: &str, status: &ReplyStatus) -> StepResult<()> {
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
