//! What an operator sees of the job and may do to it: the cell state published on every
//! change and twice a second, the commands of `sandcell cell …` (pause, resume, abort, swap),
//! and the run-time swap of a device to another backend.

use std::time::{Duration, Instant};

use sandcell_ipc::msg::{
    CellState, Device, DeviceOp, DeviceRequest, Health, JobState as State, MAX_SERVICES,
    MessageText, ReplyCode, ReplyStatus, ServiceHealth, ShortText, SupervisorOp, SupervisorReply,
    SupervisorRequest, machine_known, served_devices,
};

use super::{Cell, STATE_PERIOD};
use crate::config::{Backend, Clock};
use crate::journal::Record;
use crate::machine::{Event, in_contact, robot_moves};
use crate::process::LoopTiming;
use crate::report;

impl Cell {
    pub(super) fn publish_state(&mut self, force: bool) {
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
            fault: MessageText::new(
                self.journal_blocked
                    .as_deref()
                    .or(self.wrong_part.as_deref())
                    .or(self.held.as_deref())
                    .or(self.safety.as_ref().map(|s| s.waiting.as_str()))
                    .or(self.device_waiting.as_deref())
                    .unwrap_or(self.job.reason()),
            ),
            io_inputs: self.last_io.map_or(0, |io| io.inputs),
            io_outputs: self.last_io.map_or(0, |io| io.outputs),
            belt_flags: self.last_belt.map_or(0, |b| b.flags),
            belt_fault_code: self.last_belt.map_or(0, |b| b.fault_code),
            belt_frequency_hz: self.last_belt.map_or(0.0, |b| b.frequency_hz),
            machine_known: self.last_io.map_or(0, |io| {
                let no_reply = io.link() != Some(sandcell_ipc::msg::IoLink::Ok);
                machine_known::IO | if no_reply { machine_known::IO_NO_REPLY } else { 0 }
            }) | self.last_belt.map_or(0, |_| machine_known::BELT),
            ..CellState::default()
        };
        let statuses = self.manager.statuses();
        let slipped = LoopTiming::total(&statuses);
        state.slips = slipped.slips.min(u64::from(u32::MAX)) as u32;
        state.slipped_ns = slipped.slipped_ns;
        state.host_stalls = self.work.host_stalls;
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

    pub(super) fn serve_commands(&mut self) {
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
                    self.emit(report::Event::Operator { message: message.clone() });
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

    pub(super) fn command(
        &mut self,
        asked: &SupervisorRequest,
    ) -> Result<String, (ReplyCode, String)> {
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
            Some(SupervisorOp::Resume) if state == State::SafeStop && self.safety.is_some() => {
                self.safety_resume()
            }
            Some(SupervisorOp::Reset) => self.safety_reset(),
            Some(op @ (SupervisorOp::Resume | SupervisorOp::ResumeAsNewPart))
                if state == State::Paused =>
            {
                let as_new_part = op == SupervisorOp::ResumeAsNewPart;
                if as_new_part && self.wrong_part.is_none() {
                    return out_of_order(
                        "the job did not pause for the part in the gripper: `resume`".to_owned(),
                    );
                }
                if let Some(why) = self.still_held() {
                    return out_of_order(format!("still paused: {why}"));
                }
                // What waits to be journalled goes first; nothing changes while it cannot.
                if !self.flush_journal() {
                    let reason = self.journal_blocked.clone().unwrap_or_default();
                    return Err((ReplyCode::Failed, format!("still paused: {reason}")));
                }
                if as_new_part {
                    let object = self.job.cursor().object;
                    self.record(Record::NewPart { object });
                    if !self.flush_journal() {
                        // Not journalled: taken back, so that a later plain resume does not
                        // forget the faces done on the part.
                        self.journal_backlog.pop();
                        self.batch_records.pop();
                        let reason = self.journal_blocked.clone().unwrap_or_default();
                        return Err((ReplyCode::Failed, format!("still paused: {reason}")));
                    }
                }
                self.wrong_part = None;
                self.held = None;
                let to =
                    self.apply(Event::Resume).map_err(|e| (ReplyCode::Failed, e.to_string()))?;
                Ok(format!("resumed at {}", to.name()))
            }
            Some(SupervisorOp::Resume | SupervisorOp::ResumeAsNewPart) => {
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
                    format!(
                        "unknown device code {}: use robot, sensor, scanner, io or belt",
                        asked.device
                    ),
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
    pub(super) fn backend_of(&self, device: Device) -> Backend {
        match device {
            Device::Robot => self.config.devices.robot.backend,
            Device::Sensor => self.config.devices.sensor.backend,
            Device::Scanner => self.config.devices.scanner.backend,
            Device::Io => self.config.devices.io.backend,
            Device::Belt => self.config.devices.belt.backend,
        }
    }

    /// Serves `device` by `backend` from now on (until the supervisor stops): the old driver
    /// stopped, the simulator told what it serves, the new driver started and ready. A swap
    /// that fails half-way is undone. Runs between two steps, never in contact (checked by
    /// the caller).
    pub(super) fn swap(
        &mut self,
        device: Device,
        backend: Backend,
    ) -> Result<String, (ReplyCode, String)> {
        let failed = |m: String| (ReplyCode::Failed, m);
        let current = self.backend_of(device);
        if backend == current {
            return Ok(format!("the {} is served by {} already", device.name(), backend.name()));
        }
        if device == Device::Robot {
            return Err((
                ReplyCode::InvalidRequest,
                "the robot is not swapped while the cell runs (its drives hold the part): stop \
                 the cell, change devices.robot.backend and run it again"
                    .to_owned(),
            ));
        }
        if matches!(device, Device::Io | Device::Belt) {
            return Err((
                ReplyCode::InvalidRequest,
                format!(
                    "the {} keeps the backend of the cell config while the cell runs (one Modbus \
                     driver serves the I/O module and the converter together): stop the cell, \
                     change devices.{}.backend and run it again",
                    device.name(),
                    device.name()
                ),
            ));
        }
        let hardware: &[Backend] = match device {
            Device::Robot | Device::Io | Device::Belt => &[],
            Device::Sensor => &[Backend::Netft],
            Device::Scanner => &[Backend::Files, Backend::Ros2],
        };
        if backend != Backend::Sim && !hardware.contains(&backend) {
            let other: String = hardware.iter().map(|b| format!(" or {}", b.name())).collect();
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
        let devices = &self.config.devices;
        let others = [
            (devices.io.backend, served_devices::IO),
            (devices.belt.backend, served_devices::BELT),
        ]
        .into_iter()
        .filter(|(b, _)| *b == Backend::Sim)
        .fold(0, |mask, (_, bit)| mask | bit);
        let sim_mask = |sensor: Backend, scanner: Backend| {
            let mut mask = others;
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

        self.emit(report::Event::Swapping {
            device: device.name().to_owned(),
            from: current.name().to_owned(),
            to: backend.name().to_owned(),
        });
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
        self.incident(&service, &what);
        Ok(format!("the {} is now served by {}", device.name(), backend.name()))
    }

    /// Tells the simulator which devices besides the robot it serves, now and after a restart.
    pub(super) fn sim_serves(&mut self, sim: &str, mask: u32) -> Result<(), String> {
        let mut devices = vec!["robot"];
        if mask & served_devices::SENSOR != 0 {
            devices.push("sensor");
        }
        if mask & served_devices::SCANNER != 0 {
            devices.push("scanner");
        }
        if mask & served_devices::IO != 0 {
            devices.push("io");
        }
        if mask & served_devices::BELT != 0 {
            devices.push("belt");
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
    pub(super) fn wait_process(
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
}
/// Whether a device may be swapped in `state` (`resume`: where a paused job goes on); the
/// refusal says why and what to do.
pub(super) fn swap_allowed(state: State, resume: Option<State>) -> Result<(), String> {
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
    pub(super) fn a_swap_is_refused_in_contact_and_while_moving_and_allowed_at_rest() {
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
