//! The machine's own devices as the job works them (CELL.md §8): the gripper at the dock, the
//! back plate and the belt around every contact; and the safety circuit, watched between every
//! two slices of every wait.
//!
//! - An emergency stop, the guard door opened while the robot moves or touches the belt, or
//!   the air lost: the robot is braked into a safe stop that ends only when the cause is gone,
//!   the stop is reset (the panel's button or `sandcell cell reset`) and resumed
//!   (`sandcell cell resume`).
//! - The door opened at rest, a part that does not come to the dock, a gripper that does not
//!   confirm, a belt that does not reach speed: the job pauses with the reason.
//! - The converter faulting while the object touches the belt: the robot retracts, then a safe
//!   stop; the fault is reset on recovery and the face done again.
//! - The I/O module or the converter lost (its driver has no reply from it): in contact a safe
//!   stop, recovered once it answers again; at rest the job waits for it where it needs it and
//!   says why. While the I/O module is lost its inputs are not known, so the safety watch
//!   takes none of them (the safety circuit itself still cuts the drives' torque).
//!
//! Every wait here is measured in cell time (the I/O module's and the belt's stamps), so a
//! loaded machine in lockstep waits as long in cell time as an idle one.

use std::rc::Rc;
use std::time::{Duration, Instant};

use sandcell_ipc::msg::{
    BeltOp, BeltRequest, BeltState, IoInput, IoLink, IoOutput, IoRequest, IoState,
    JobState as State, ReplyCode, ReplyStatus,
};

use super::safety::{SafetyCause, SafetyLatch};
use super::{Cell, Interrupt, StepResult};
use crate::machine::{Role, in_contact, is_working};
use crate::report;

/// Inputs whose every press counts (the panel's buttons), and inputs whose every drop counts
/// (the safety circuit's), however briefly they last between two looks.
///
/// The presses are gathered twice: for the wait under way (`io_pressed`, cleared when a wait
/// begins) and for the safety watch (`watch_pressed`, cleared at each look).
const BUTTONS: u32 = IoInput::CycleStart.bit() | IoInput::Reset.bit();
const SAFETY: u32 = IoInput::EstopClosed.bit() | IoInput::DoorClosed.bit() | IoInput::AirOk.bit();

impl Cell {
    /// Takes every I/O and belt sample that arrived: the newest of each, the buttons pressed
    /// and the safety inputs dropped since the last look.
    pub(super) fn refresh_machine(&mut self) {
        loop {
            match self.io_states.receive() {
                Ok(Some(sample)) => {
                    let io = *sample.payload();
                    // The last inputs read, repeated while the module does not answer: no news.
                    if io.link() == Some(IoLink::Ok) {
                        self.io_pressed |= io.inputs & BUTTONS;
                        self.watch_pressed |= io.inputs & BUTTONS;
                        self.io_dropped |= !io.inputs & SAFETY;
                    }
                    self.last_io = Some(io);
                }
                Ok(None) => break,
                Err(error) => {
                    tracing::warn!(%error, "I/O state not received");
                    break;
                }
            }
        }
        if let Ok(Some(belt)) = self.belt_states.latest() {
            self.last_belt = Some(belt);
        }
    }

    /// The I/O module or the converter whose driver has no reply from it, with the reason in
    /// words (the driver's own, from its heartbeat, where it gave one).
    pub(super) fn device_lost(&self) -> Option<(Role, String)> {
        self.device_lost_why().map(|(role, why, _)| (role, why))
    }

    /// [`Self::device_lost`], and whether the reason is the driver's own.
    fn device_lost_why(&self) -> Option<(Role, String, bool)> {
        let io = self.last_io.is_some_and(|io| io.link() != Some(IoLink::Ok));
        let belt = self.last_belt.is_some_and(|b| b.no_reply());
        let (role, what) = match (io, belt) {
            (true, _) => (Role::Io, "the I/O module does not answer its driver"),
            (false, true) => (Role::Belt, "the belt's converter does not answer its driver"),
            (false, false) => return None,
        };
        let service = self.service_of(role);
        let reason = self.manager.status(&service).map(|s| s.reason).filter(|r| !r.is_empty());
        Some(match reason {
            Some(reason) => (role, format!("{what}: {reason}"), true),
            None => (role, what.to_owned(), false),
        })
    }

    /// Waits, saying why in the cell state, while a device the job needs does not answer.
    pub(super) fn wait_device(&mut self, role: Role) -> StepResult<()> {
        let mut announced = false;
        let since = Instant::now();
        loop {
            self.refresh_machine();
            match self.device_lost_why() {
                Some((lost, why, own)) if lost == role => {
                    // Journalled with the driver's reason: its heartbeat may come a moment
                    // after the state that said the device is lost.
                    if !announced && (own || since.elapsed() > Duration::from_secs(1)) {
                        announced = true;
                        self.incident(&self.service_of(role), &format!("waiting: {why}"));
                        self.emit(report::Event::DeviceWaiting { why: why.clone() });
                    }
                    self.device_waiting = Some(format!(
                        "waiting: {why}; check its power, its network cable and its address"
                    ));
                    self.pause_slice()?;
                }
                _ => break,
            }
        }
        if announced {
            self.device_waiting = None;
            self.emit(report::Event::DeviceBack { device: self.service_of(role) });
        }
        Ok(())
    }

    /// The safety circuit between two slices: an interrupt when it stops or pauses the cell.
    pub(super) fn watch_machine(&mut self) -> StepResult<()> {
        self.refresh_machine();
        if let Some((role, why)) = self.device_lost() {
            let state = self.job.state();
            // In contact the back plate and the belt must be known: a safe stop. Elsewhere the
            // job waits for the device where it next needs it.
            if self.safety.is_none() && in_contact(state) && !self.job.is_finished() {
                return Err(self.lost(role, None, &why));
            }
            if role == Role::Io {
                return Ok(());
            }
        }
        let Some(io) = self.last_io else { return Ok(()) };
        let dropped = std::mem::take(&mut self.io_dropped);
        let pressed = std::mem::take(&mut self.watch_pressed);
        if let Some(latch) = &mut self.safety {
            let back = io.input(latch.cause.input()) && dropped & latch.cause.input().bit() == 0;
            if !back {
                // The cause came back: a reset given before counts no more.
                latch.reset = false;
                latch.resumed = false;
            } else if pressed & IoInput::Reset.bit() != 0 && !latch.reset {
                latch.reset = true;
                tracing::info!("safety stop reset at the panel");
            }
            return Ok(());
        }
        let state = self.job.state();
        if self.job.is_finished() || state == State::Idle {
            return Ok(());
        }
        let lost = |input: IoInput| !io.input(input) || dropped & input.bit() != 0;
        if lost(IoInput::EstopClosed) {
            return Err(Interrupt::Safety(SafetyCause::EmergencyStop));
        }
        if lost(IoInput::AirOk) {
            return Err(Interrupt::Safety(SafetyCause::AirLost));
        }
        if lost(IoInput::DoorClosed) {
            if self.moving || in_contact(state) {
                return Err(Interrupt::Safety(SafetyCause::DoorOpened));
            }
            if is_working(state) && self.held.is_none() {
                return Err(Interrupt::Held(
                    "the guard door is open (the robot at rest): close it".to_owned(),
                ));
            }
        }
        if let Some(code) = self.last_belt.and_then(|b| b.fault())
            && self.moving
            && in_contact(state)
            && self.belt_fault.is_none()
        {
            return Err(Interrupt::BeltFault(code));
        }
        Ok(())
    }

    /// The safety stop the I/O module shows now, if any (a controller's safe stop is read in
    /// its light: the chain opened, the drives lost their torque).
    pub(super) fn safety_cause_now(&mut self) -> Option<SafetyCause> {
        self.refresh_machine();
        let io = self.last_io.filter(|io| io.link() == Some(IoLink::Ok))?;
        let lost = |input: IoInput| !io.input(input) || self.io_dropped & input.bit() != 0;
        if lost(IoInput::EstopClosed) {
            Some(SafetyCause::EmergencyStop)
        } else if lost(IoInput::AirOk) {
            Some(SafetyCause::AirLost)
        } else if lost(IoInput::DoorClosed) && (self.moving || in_contact(self.job.state())) {
            Some(SafetyCause::DoorOpened)
        } else {
            None
        }
    }

    /// Latches a safety stop: the recovery waits for its end.
    pub(super) fn latch_safety(&mut self, cause: SafetyCause) {
        self.safety = Some(SafetyLatch::new(cause));
        self.update_safety_text();
    }

    fn update_safety_text(&mut self) {
        let io = self.last_io;
        let Some(latch) = &mut self.safety else { return };
        let back = io.is_some_and(|io| io.input(latch.cause.input()));
        latch.waiting = if !back {
            format!("{}: {}, then reset and resume", latch.cause.describe(), latch.cause.remedy())
        } else if !latch.reset {
            format!(
                "{}; the cause is gone: reset (the panel's reset button or `sandcell cell \
                 reset`), then `sandcell cell resume`",
                latch.cause.describe()
            )
        } else {
            format!("{}; reset: `sandcell cell resume` goes on", latch.cause.describe())
        };
    }

    /// In a safe stop: true once a safety stop has ended (cause gone, reset, resumed), or when
    /// there is none; meanwhile one slice of waiting.
    pub(super) fn safety_cleared(&mut self) -> StepResult<bool> {
        let Some(latch) = &self.safety else { return Ok(true) };
        if latch.resumed {
            let reason = latch.cause.describe().to_owned();
            self.safety = None;
            self.emit(report::Event::SafetyCleared { reason: reason.clone() });
            self.incident("safety", &format!("{reason}: cleared, reset and resumed"));
            return Ok(true);
        }
        self.update_safety_text();
        self.pause_slice()?;
        self.update_safety_text();
        Ok(false)
    }

    /// `sandcell cell reset`: acknowledges a safety stop whose cause is gone.
    pub(super) fn safety_reset(
        &mut self,
    ) -> Result<String, (sandcell_ipc::msg::ReplyCode, String)> {
        use sandcell_ipc::msg::ReplyCode;
        self.refresh_machine();
        let io = self.last_io;
        let Some(latch) = &mut self.safety else {
            return Err((ReplyCode::OutOfOrder, "no safety stop to reset".to_owned()));
        };
        if !io.is_some_and(|io| io.input(latch.cause.input())) {
            return Err((
                ReplyCode::OutOfOrder,
                format!("{}: {} first", latch.cause.describe(), latch.cause.remedy()),
            ));
        }
        latch.reset = true;
        // The drops of the cause's input taken in above came before the state that shows it
        // back; left for the safety watch, they would take the reset back at its next look.
        self.io_dropped &= !latch.cause.input().bit();
        self.update_safety_text();
        Ok("safety stop reset: `sandcell cell resume` goes on".to_owned())
    }

    /// `sandcell cell resume` in a safety stop: goes on once it is reset.
    pub(super) fn safety_resume(
        &mut self,
    ) -> Result<String, (sandcell_ipc::msg::ReplyCode, String)> {
        use sandcell_ipc::msg::ReplyCode;
        let Some(latch) = &mut self.safety else {
            return Err((ReplyCode::OutOfOrder, "no safety stop to resume from".to_owned()));
        };
        if !latch.reset {
            let waiting = latch.waiting.clone();
            return Err((ReplyCode::OutOfOrder, format!("not reset yet: {waiting}")));
        }
        latch.resumed = true;
        Ok("resuming after the safety stop".to_owned())
    }

    /// Why a pause cannot end yet (the door still open), if it cannot.
    pub(super) fn still_held(&mut self) -> Option<String> {
        self.refresh_machine();
        let io = self.last_io?;
        (!io.input(IoInput::DoorClosed))
            .then(|| "the guard door is open: close it, then resume".to_owned())
    }

    // -----------------------------------------------------------------------------------------
    // The I/O module and the converter

    /// Sets outputs of the I/O module.
    fn set_outputs(&mut self, outputs: &[(IoOutput, bool)]) -> StepResult<()> {
        let io = Rc::clone(&self.io);
        self.device_call(Role::Io, |cell| {
            let request = IoRequest::set(cell.request_id(), outputs);
            cell.call(Role::Io, &io, request, Duration::from_secs(10)).map(|r| r.status)
        })
    }

    /// Sends a request to the belt's converter.
    fn belt_command(&mut self, op: BeltOp, setpoint_hz: f64) -> StepResult<()> {
        let belt = Rc::clone(&self.belt);
        self.device_call(Role::Belt, |cell| {
            let request = BeltRequest {
                request_id: cell.request_id(),
                setpoint_hz,
                op: op.code(),
                reserved: 0,
            };
            cell.call(Role::Belt, &belt, request, Duration::from_secs(10)).map(|r| r.status)
        })
    }

    /// A request to the I/O module or the converter, sent once the device answers its driver
    /// and sent again while the driver replies that it does not (a request is an absolute
    /// value: outputs, run, stop, a set-point, so a second one does no harm), for 10 s at most.
    fn device_call(
        &mut self,
        role: Role,
        mut send: impl FnMut(&mut Self) -> StepResult<ReplyStatus>,
    ) -> StepResult<()> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            self.wait_device(role)?;
            let status = send(self)?;
            if status.code() != Some(ReplyCode::Unavailable) {
                return self.check_ok(&self.service_of(role), &status);
            }
            if Instant::now() > deadline {
                let why = format!("its device does not answer: {}", status.message.as_str());
                return Err(self.lost(role, None, &why));
            }
            self.pause_slice()?;
        }
    }

    /// The newest I/O state, waiting (10 s at most) for the first.
    fn io_now(&mut self) -> StepResult<IoState> {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            self.refresh_machine();
            if let Some(io) = self.last_io {
                return Ok(io);
            }
            if Instant::now() > deadline {
                return Err(self.lost(Role::Io, None, "no I/O state for 10 s"));
            }
            self.pause_slice()?;
        }
    }

    /// Waits until `done` holds for the I/O module's state, at most `limit_ms` of cell time
    /// (and, should cell time stand still, 30 s of wall time more); false when it did not.
    fn wait_io(&mut self, limit_ms: u64, done: impl Fn(&IoState, u32) -> bool) -> StepResult<bool> {
        let mut start = self.io_now()?.stamp.cell_time_ns;
        let mut wall = Instant::now() + Duration::from_millis(limit_ms) + Duration::from_secs(30);
        self.io_pressed = 0;
        loop {
            // The buttons pressed since the wait began, however briefly.
            self.refresh_machine();
            if self.device_lost().is_some_and(|(role, _)| role == Role::Io) {
                // The time without the module does not count against the wait.
                self.wait_device(Role::Io)?;
                start = self.io_now()?.stamp.cell_time_ns;
                wall = Instant::now() + Duration::from_millis(limit_ms) + Duration::from_secs(30);
                continue;
            }
            let io = self.last_io.unwrap_or_default();
            if done(&io, self.io_pressed) {
                return Ok(true);
            }
            let waited = io.stamp.cell_time_ns.saturating_sub(start);
            if waited > limit_ms * 1_000_000 || Instant::now() > wall {
                return Ok(false);
            }
            self.pause_slice()?;
        }
    }

    // -----------------------------------------------------------------------------------------
    // The part at the dock

    /// At the dock: waits for a part and cycle start, closes the gripper on it and checks it
    /// holds it. A part already held (the gripper closed on one at the dock) is kept.
    pub(super) fn take_part(&mut self, object: u32) -> StepResult<()> {
        let io = self.io_now()?;
        if io.input(IoInput::GripperClosed) && io.input(IoInput::PartPresent) {
            return Ok(());
        }
        let limits = self.config.machine;
        if !io.input(IoInput::GripperOpen) {
            self.set_outputs(&[(IoOutput::GripperClose, false), (IoOutput::GripperOpen, true)])?;
            if !self.wait_io(limits.gripper_timeout_ms, |io, _| io.input(IoInput::GripperOpen))? {
                return Err(Interrupt::Held(format!(
                    "the gripper did not report open within {} ms at the dock: check its \
                     cylinder, valve and sensor",
                    limits.gripper_timeout_ms
                )));
            }
        }
        self.set_outputs(&[(IoOutput::CycleLamp, false)])?;
        let part_ms = (limits.part_timeout_s * 1e3) as u64;
        let loaded = self.wait_io(part_ms, |io, pressed| {
            io.input(IoInput::PartPresent) && pressed & IoInput::CycleStart.bit() != 0
        })?;
        if !loaded {
            let io = self.last_io.unwrap_or_default();
            let what = if io.input(IoInput::PartPresent) {
                "cycle start was not pressed"
            } else {
                "no part came to the dock"
            };
            return Err(Interrupt::Held(format!(
                "object {} not started: {what} within {} s: put a part on the dock and press \
                 cycle start",
                object + 1,
                limits.part_timeout_s
            )));
        }
        self.set_outputs(&[
            (IoOutput::GripperOpen, false),
            (IoOutput::GripperClose, true),
            (IoOutput::CycleLamp, true),
        ])?;
        let closed =
            self.wait_io(limits.gripper_timeout_ms, |io, _| io.input(IoInput::GripperClosed))?;
        let io = self.last_io.unwrap_or_default();
        let reason = if !closed {
            Some(format!(
                "object {} not started: the gripper did not report closed within {} ms: check \
                 its cylinder, valve and sensor, and the air",
                object + 1,
                limits.gripper_timeout_ms
            ))
        } else if !io.input(IoInput::PartPresent) {
            Some(format!(
                "object {} not started: the gripper closed on no part (part-present is off at \
                 the dock): put the part in and press cycle start",
                object + 1
            ))
        } else {
            None
        };
        if let Some(reason) = reason {
            // Opened again, so that the part can be put in.
            self.set_outputs(&[
                (IoOutput::GripperClose, false),
                (IoOutput::GripperOpen, true),
                (IoOutput::CycleLamp, false),
            ])?;
            return Err(Interrupt::Held(reason));
        }
        self.emit(report::Event::PartTaken { object });
        Ok(())
    }

    /// At the dock: opens the gripper and checks it opened; the part stays on the dock.
    pub(super) fn leave_part(&mut self, object: u32) -> StepResult<()> {
        let limits = self.config.machine;
        self.set_outputs(&[(IoOutput::GripperClose, false), (IoOutput::GripperOpen, true)])?;
        if !self.wait_io(limits.gripper_timeout_ms, |io, _| io.input(IoInput::GripperOpen))? {
            return Err(Interrupt::Held(format!(
                "the gripper did not report open within {} ms at the dock: check its cylinder, \
                 valve and sensor; the part is still held",
                limits.gripper_timeout_ms
            )));
        }
        self.set_outputs(&[(IoOutput::CycleLamp, false)])?;
        self.emit(report::Event::PartLeft { object });
        Ok(())
    }

    // -----------------------------------------------------------------------------------------
    // The belt and the back plate

    /// Starts the belt if it stands (a fault reset first); does not wait for it.
    pub(super) fn start_belt(&mut self) -> StepResult<()> {
        self.refresh_machine();
        let belt = self.last_belt.unwrap_or_default();
        if let Some(code) = belt.fault() {
            self.incident(
                &self.service_of(Role::Belt),
                &format!("the belt's converter reported fault {code}: reset before starting"),
            );
            self.belt_command(BeltOp::ResetFault, 0.0)?;
        }
        let speed = self.config.machine.belt_speed_hz;
        if belt.fault().is_some() || !belt.running() || belt.setpoint_hz != speed {
            self.belt_command(BeltOp::SetSpeed, speed)?;
            self.belt_command(BeltOp::Run, 0.0)?;
            self.belt_started_ns = self.last_belt.map(|b| b.stamp.cell_time_ns);
        }
        Ok(())
    }

    /// Before a contact: the belt running at speed and the back plate extended, each within
    /// its limit.
    pub(super) fn prepare_contact(&mut self) -> StepResult<()> {
        self.start_belt()?;
        let limits = self.config.machine;
        let mut start = self.belt_started_ns;
        let deadline_ns = limits.belt_start_timeout_ms * 1_000_000;
        let wall = Instant::now() + Duration::from_millis(limits.belt_start_timeout_ms) * 4;
        let mut first: Option<u64> = None;
        loop {
            self.refresh_machine();
            let Some(belt) = self.last_belt else {
                if Instant::now() > wall {
                    return Err(self.lost(Role::Belt, None, "no belt state"));
                }
                self.pause_slice()?;
                continue;
            };
            if belt.no_reply() {
                self.wait_device(Role::Belt)?;
                (start, first) = (None, None);
                continue;
            }
            let now = belt.stamp.cell_time_ns;
            let since = start.or(first).unwrap_or(now);
            first.get_or_insert(now);
            if belt.at_speed() && belt.fault().is_none() {
                if self.belt_started_ns.take().is_some() {
                    let after_s = now.saturating_sub(since) as f64 * 1e-9;
                    self.emit(report::Event::BeltAtSpeed {
                        frequency_hz: belt.frequency_hz,
                        after_s,
                    });
                }
                break;
            }
            if now.saturating_sub(since) > deadline_ns || Instant::now() > wall {
                self.belt_started_ns = None;
                return Err(Interrupt::Held(belt_not_at_speed(&belt, &limits)));
            }
            self.pause_slice()?;
        }
        self.set_outputs(&[(IoOutput::BackPlateExtend, true)])?;
        if !self
            .wait_io(limits.back_plate_timeout_ms, |io, _| io.input(IoInput::BackPlateExtended))?
        {
            return Err(Interrupt::Held(format!(
                "the back plate did not report extended within {} ms: check its cylinder, valve \
                 and sensor, and the air",
                limits.back_plate_timeout_ms
            )));
        }
        Ok(())
    }

    /// After a contact: the back plate retracted (best effort: it has no sensor for it).
    pub(super) fn after_contact(&mut self) -> StepResult<()> {
        self.set_outputs(&[(IoOutput::BackPlateExtend, false)])
    }

    /// Stops the belt.
    pub(super) fn stop_belt(&mut self) -> StepResult<()> {
        self.belt_command(BeltOp::Stop, 0.0)?;
        self.emit(report::Event::BeltStopped);
        Ok(())
    }

    /// Best effort, at the end of a batch however it ends (done, fault, abort, shutdown): the
    /// belt stopped, the back plate retracted, the cycle lamp off. The gripper keeps what it
    /// holds.
    pub(super) fn machine_to_rest(&mut self) {
        let stop = BeltRequest {
            request_id: self.request_id(),
            setpoint_hz: 0.0,
            op: BeltOp::Stop.code(),
            reserved: 0,
        };
        if let Ok(pending) = self.belt.request(stop) {
            let _ = self.belt.wait_reply(&pending, Duration::from_millis(500));
        }
        let outputs = [(IoOutput::BackPlateExtend, false), (IoOutput::CycleLamp, false)];
        let request = IoRequest::set(self.request_id(), &outputs);
        if let Ok(pending) = self.io.request(request) {
            let _ = self.io.wait_reply(&pending, Duration::from_millis(500));
        }
    }

    /// After a converter fault in contact: the robot off the belt along the face's retract,
    /// best effort (a failure leaves it to the brake).
    pub(super) fn retract_after_belt_fault(&mut self, code: u32) {
        self.belt_fault = Some(code);
        self.hold_robot();
        if self.work.segments.len() == 4 {
            let retracted = self.execute_segment(3);
            if let Err(interrupt) = retracted {
                tracing::warn!(?interrupt, "the retract after the belt's fault did not end");
            }
        }
        let _ = self.after_contact();
    }

    /// On recovery from a converter fault: the fault reset (the belt starts again before the
    /// next contact).
    pub(super) fn reset_belt_fault(&mut self) -> StepResult<()> {
        if let Some(code) = self.belt_fault {
            self.belt_command(BeltOp::ResetFault, 0.0)?;
            self.incident(
                &self.service_of(Role::Belt),
                &format!("the belt converter's fault {code} reset on recovery"),
            );
            self.belt_fault = None;
        }
        Ok(())
    }
}

/// Why the belt is not at speed, in words.
fn belt_not_at_speed(belt: &BeltState, limits: &crate::config::MachineConfig) -> String {
    let now = match belt.fault() {
        Some(code) => format!("its converter reports fault {code}"),
        None => format!("it runs at {:.1} Hz", belt.frequency_hz),
    };
    format!(
        "the belt did not reach {:.1} Hz within {} ms ({now}): check the converter and the \
         motor; the face is not started",
        limits.belt_speed_hz, limits.belt_start_timeout_ms
    )
}
