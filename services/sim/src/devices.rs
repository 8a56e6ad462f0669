//! The machine's devices besides the robot (CELL.md §8): the gripper and the back plate
//! (pneumatic cylinders behind their valves, with end-position sensors), the part feeder at the
//! dock, the belt motor's frequency converter, the safety circuit's inputs, the operator
//! panel, and the drills that change them. Advanced once per 1 ms tick by the world; no IPC.

use sandcell_ipc::msg::{
    BeltOp, BeltRequest, BeltState, IoInput, IoOutput, IoRequest, IoState, SimLink, SimOp,
    SimRequest, SimTrigger, belt_flags,
};
use serde::{Deserialize, Serialize};

/// A pneumatic cylinder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct CylinderParams {
    /// Time for a full stroke at supply pressure, ms.
    pub travel_ms: u64,
}

impl Default for CylinderParams {
    fn default() -> Self {
        Self { travel_ms: 150 }
    }
}

/// The belt motor's frequency converter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct ConverterParams {
    /// The motor's rated frequency, at which the belt runs at `geometry.belt.speed-m-s`, Hz;
    /// the set-point at power-on.
    pub rated_hz: f64,
    /// The highest set-point the converter accepts, Hz.
    pub max_hz: f64,
    /// Ramp-up time from 0 to the rated frequency, s.
    pub ramp_s: f64,
    /// Coast-down time from the rated frequency to 0, s.
    pub coast_s: f64,
    /// The output is "at speed" within this of the set-point, Hz.
    pub at_speed_band_hz: f64,
}

impl Default for ConverterParams {
    fn default() -> Self {
        Self { rated_hz: 50.0, max_hz: 60.0, ramp_s: 2.0, coast_s: 2.0, at_speed_band_hz: 0.5 }
    }
}

/// The part feeder: what the operator (or a loading robot) does at the dock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct FeederParams {
    /// Feed parts at all (a drill can switch it at run time).
    pub enabled: bool,
    /// From the gripper opening on a sanded part (or power-on) to a fresh part on the dock, ms.
    pub swap_ms: u64,
    /// How long the feeder holds cycle start, ms; it presses it again every second while the
    /// fresh part waits in the open gripper.
    pub start_press_ms: u64,
}

impl Default for FeederParams {
    fn default() -> Self {
        Self { enabled: true, swap_ms: 500, start_press_ms: 200 }
    }
}

/// The devices' parameters (`[gripper]`, `[back-plate]`, `[converter]`, `[feeder]` of the
/// simulator's config).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DeviceParams {
    /// The gripper's cylinder.
    pub gripper: CylinderParams,
    /// The back plate's cylinder.
    pub back_plate: CylinderParams,
    /// How far the retracted back plate sits behind the belt, m: a face pressed against an
    /// unbacked belt meets no stiffness until it is this deep.
    pub back_plate_stroke_m: f64,
    /// The converter.
    pub converter: ConverterParams,
    /// The feeder.
    pub feeder: FeederParams,
}

/// What the devices need to know of the robot at a tick.
#[derive(Debug, Clone, Copy, Default)]
pub struct RobotAt {
    /// The robot is at the docking pose.
    pub at_dock: bool,
    /// The object touches the belt.
    pub in_contact: bool,
    /// A joint moves.
    pub moving: bool,
    /// The drives take torque commands.
    pub enabled: bool,
}

/// A drill waiting for its trigger.
#[derive(Debug, Clone, Copy)]
struct Drill {
    request: SimRequest,
    /// The tick at which it takes effect, once its trigger held.
    due: Option<u64>,
}

/// A cylinder's stroke, 0 (retracted, open) to 1 (extended, closed).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Stroke(f64);

impl Stroke {
    fn towards(&mut self, extend: bool, travel_ms: u64, dt_ms: f64) {
        let step = dt_ms / travel_ms.max(1) as f64;
        self.0 = if extend { (self.0 + step).min(1.0) } else { (self.0 - step).max(0.0) };
    }
    fn extended(self) -> bool {
        self.0 >= 1.0
    }
    fn retracted(self) -> bool {
        self.0 <= 0.0
    }
}

/// The devices' state.
#[derive(Debug, Clone)]
pub struct Devices {
    params: DeviceParams,
    outputs: u32,
    /// The gripper valve's spool: true after the close coil, false after the open coil (a
    /// double-solenoid valve stays where its last coil put it).
    gripper_closing: bool,
    gripper: Stroke,
    gripper_jammed: bool,
    plate: Stroke,
    /// A part sits in the dock's fixture (not in the gripper); `fresh` while it is unsanded.
    dock_part: bool,
    fresh: bool,
    /// The gripper holds a part.
    held: bool,
    /// Parts the gripper has taken from the dock.
    parts_taken: u32,
    /// When the feeder puts the next part on the dock, and when it next presses start.
    feed_at: Option<u64>,
    press_at: Option<u64>,
    feeder: bool,
    /// Per input code: a drill's hold.
    holds: [Option<bool>; 32],
    /// Per button: pressed until this tick.
    pressed_until: [u64; 32],
    running: bool,
    setpoint_hz: f64,
    frequency_hz: f64,
    /// The output frequency of a real converter the belt follows, Hz (none: the simulated one).
    external_hz: Option<f64>,
    fault: Option<u32>,
    drills: Vec<Drill>,
    /// Drive faults drilled and not yet taken by the drives: (axis, error code).
    drive_faults: Vec<(usize, u16)>,
    /// Link cuts drilled and not yet taken by the links: (link, ms).
    link_cuts: Vec<(SimLink, u32)>,
    tick: u64,
}

impl Devices {
    /// The machine at power-on: outputs off (gripper valve open, back plate retracted), the
    /// gripper open and empty, the belt stopped; the feeder puts the first part on the dock.
    pub fn at_power_on(params: DeviceParams) -> Self {
        let feed_at = params.feeder.enabled.then_some(params.feeder.swap_ms);
        Self {
            outputs: 0,
            gripper_closing: false,
            gripper: Stroke(0.0),
            gripper_jammed: false,
            drive_faults: Vec::new(),
            link_cuts: Vec::new(),
            plate: Stroke(0.0),
            dock_part: false,
            fresh: false,
            held: false,
            parts_taken: 0,
            feed_at,
            press_at: None,
            feeder: params.feeder.enabled,
            holds: [None; 32],
            pressed_until: [0; 32],
            running: false,
            setpoint_hz: params.converter.rated_hz,
            frequency_hz: 0.0,
            external_hz: None,
            fault: None,
            drills: Vec::new(),
            tick: 0,
            params,
        }
    }

    /// The machine as the job leaves it before a contact: a part held in the closed gripper,
    /// the back plate extended, the belt running at its rated speed (in-process tests of the
    /// control loop and the simulator's `--machine-ready`).
    pub fn ready(params: DeviceParams) -> Self {
        let mut devices = Self::at_power_on(params);
        devices.outputs = IoOutput::GripperClose.bit() | IoOutput::BackPlateExtend.bit();
        devices.gripper_closing = true;
        devices.gripper = Stroke(1.0);
        devices.plate = Stroke(1.0);
        devices.held = true;
        devices.parts_taken = 1;
        devices.feed_at = None;
        devices.running = true;
        devices.frequency_hz = devices.setpoint_hz;
        devices
    }

    fn raw_input(&self, input: IoInput, robot: &RobotAt) -> bool {
        match input {
            IoInput::GripperClosed => self.gripper.extended(),
            IoInput::GripperOpen => self.gripper.retracted(),
            IoInput::PartPresent => self.dock_part || (self.held && robot.at_dock),
            IoInput::BackPlateExtended => self.plate.extended(),
            IoInput::AirOk | IoInput::EstopClosed | IoInput::DoorClosed => true,
            IoInput::CycleStart | IoInput::Reset => self.tick < self.pressed_until[input as usize],
        }
    }

    /// True while `input` is set (a drill's hold over what the simulation says).
    pub fn input(&self, input: IoInput, robot: &RobotAt) -> bool {
        self.holds[input as usize].unwrap_or_else(|| self.raw_input(input, robot))
    }

    /// The I/O module's state (unstamped).
    pub fn io_state(&self, robot: &RobotAt) -> IoState {
        let inputs =
            IoInput::ALL.iter().filter(|i| self.input(**i, robot)).fold(0, |b, i| b | i.bit());
        IoState { inputs, outputs: self.outputs, ..IoState::default() }
    }

    /// The converter's state (unstamped).
    pub fn belt_state(&self) -> BeltState {
        let mut flags = 0;
        if self.running && self.fault.is_none() {
            flags |= belt_flags::RUNNING;
            if (self.frequency_hz - self.setpoint_hz).abs()
                <= self.params.converter.at_speed_band_hz
            {
                flags |= belt_flags::AT_SPEED;
            }
        }
        if self.fault.is_some() {
            flags |= belt_flags::FAULT;
        }
        BeltState {
            setpoint_hz: self.setpoint_hz,
            frequency_hz: self.frequency_hz,
            fault_code: self.fault.unwrap_or(0),
            flags,
            ..BeltState::default()
        }
    }

    /// The belt's surface speed, as a fraction of its speed at the rated frequency.
    pub fn belt_speed_fraction(&self) -> f64 {
        self.frequency_hz / self.params.converter.rated_hz
    }

    /// How far behind the belt the back plate sits now, m (0 when extended).
    pub fn back_plate_gap_m(&self) -> f64 {
        self.params.back_plate_stroke_m * (1.0 - self.plate.0)
    }

    /// The drive faults drilled since the last call: (axis, error code), for the emulated
    /// drives.
    pub fn take_drive_faults(&mut self) -> Vec<(usize, u16)> {
        std::mem::take(&mut self.drive_faults)
    }

    /// The link cuts drilled since the last call: (link, ms), for the links served over
    /// hardware protocols.
    pub fn take_link_cuts(&mut self) -> Vec<(SimLink, u32)> {
        std::mem::take(&mut self.link_cuts)
    }

    /// True while the gripper holds a part.
    pub fn holding(&self) -> bool {
        self.held
    }

    /// Parts the gripper has taken from the dock since power-on.
    pub fn parts_taken(&self) -> u32 {
        self.parts_taken
    }

    /// Sets outputs; the reply's status in words on a refusal.
    pub fn io_request(&mut self, request: &IoRequest) -> Result<(), String> {
        let outputs = request.apply_to(self.outputs)?;
        self.follow_outputs(outputs);
        Ok(())
    }

    /// Drives the outputs: a request's, or those a real I/O module reads back (the valve's
    /// spool stays where its last coil put it).
    pub fn follow_outputs(&mut self, outputs: u32) {
        if outputs & IoOutput::GripperClose.bit() != 0 {
            self.gripper_closing = true;
        } else if outputs & IoOutput::GripperOpen.bit() != 0 {
            self.gripper_closing = false;
        }
        self.outputs = outputs;
    }

    /// The output frequency of a real converter: the belt runs at it from now on.
    pub fn follow_belt(&mut self, frequency_hz: f64) {
        self.external_hz = Some(frequency_hz);
        self.frequency_hz = frequency_hz;
    }

    /// Runs, stops, sets or resets the converter; the refusal in words.
    pub fn belt_request(&mut self, request: &BeltRequest) -> Result<(), String> {
        match request.checked(self.params.converter.max_hz)? {
            BeltOp::Run => {
                if let Some(code) = self.fault {
                    return Err(format!(
                        "the belt's converter has tripped (fault {code}): reset the fault first"
                    ));
                }
                self.running = true;
            }
            BeltOp::Stop => self.running = false,
            BeltOp::SetSpeed => self.setpoint_hz = request.setpoint_hz,
            BeltOp::ResetFault => {
                self.fault = None;
                self.running = false;
            }
        }
        Ok(())
    }

    /// Arms a drill; the refusal in words.
    pub fn drill(&mut self, request: &SimRequest) -> Result<(), String> {
        let op = SimOp::from_code(request.op)
            .ok_or_else(|| format!("unknown simulator drill code {}", request.op))?;
        SimTrigger::from_code(request.trigger)
            .ok_or_else(|| format!("unknown drill trigger code {}", request.trigger))?;
        let input = IoInput::from_code(request.input);
        match op {
            SimOp::HoldInput | SimOp::ReleaseInput if input.is_none() => {
                return Err(format!(
                    "input code {} is not an input of the I/O module",
                    request.input
                ));
            }
            SimOp::HoldInput if request.value > 1 => {
                return Err(format!("hold value {}: give 0 or 1", request.value));
            }
            SimOp::PressButton if !matches!(input, Some(IoInput::CycleStart | IoInput::Reset)) => {
                return Err(format!(
                    "input code {} is not a button: press cycle_start ({}) or reset ({})",
                    request.input,
                    IoInput::CycleStart.code(),
                    IoInput::Reset.code()
                ));
            }
            SimOp::BeltFault if request.value == 0 => {
                return Err("belt fault code 0 means no fault: give the code to trip with".into());
            }
            SimOp::Feeder | SimOp::JamGripper if request.value > 1 => {
                return Err(format!("{op} value {}: give 0 or 1", request.value));
            }
            SimOp::DriveFault
                if request.input > 3 || request.value == 0 || request.value > 0xFFFF =>
            {
                return Err(format!(
                    "drive fault on axis {} with code {:#x}: give an axis 0..=3 (x, y, θ1, θ2) \
                     and an error code 0x0001..=0xFFFF",
                    request.input, request.value
                ));
            }
            SimOp::CutLink if SimLink::from_code(request.input).is_none() || request.value == 0 => {
                return Err(format!(
                    "cut link {} for {} ms: give a link ({} netft, {} modbus_io, {} modbus_belt) \
                     and at least 1 ms",
                    request.input,
                    request.value,
                    SimLink::Netft.code(),
                    SimLink::ModbusIo.code(),
                    SimLink::ModbusBelt.code()
                ));
            }
            _ => {}
        }
        self.drills.push(Drill { request: *request, due: None });
        Ok(())
    }

    fn fire(&mut self, request: &SimRequest) {
        let input = IoInput::from_code(request.input);
        match SimOp::from_code(request.op) {
            Some(SimOp::HoldInput) => {
                if let Some(input) = input {
                    self.holds[input as usize] = Some(request.value == 1);
                }
            }
            Some(SimOp::ReleaseInput) => {
                if let Some(input) = input {
                    self.holds[input as usize] = None;
                }
            }
            Some(SimOp::PressButton) => {
                if let Some(input) = input {
                    self.pressed_until[input as usize] =
                        self.tick + u64::from(request.value.max(1));
                }
            }
            Some(SimOp::BeltFault) => self.fault = Some(request.value),
            Some(SimOp::Feeder) => {
                self.feeder = request.value == 1;
                if !self.feeder {
                    self.feed_at = None;
                    self.press_at = None;
                } else if self.dock_part && self.fresh {
                    // A fresh part waits: start is pressed for it.
                    self.press_at = Some(self.tick);
                } else if !self.held {
                    self.feed_at = Some(self.tick + self.params.feeder.swap_ms);
                }
            }
            Some(SimOp::JamGripper) => self.gripper_jammed = request.value == 1,
            Some(SimOp::DriveFault) => {
                self.drive_faults.push((request.input as usize, request.value as u16));
            }
            Some(SimOp::CutLink) => {
                if let Some(link) = SimLink::from_code(request.input) {
                    self.link_cuts.push((link, request.value));
                }
            }
            None => {}
        }
        tracing::info!(
            drill = SimOp::from_code(request.op).map_or("?", |op| op.name()),
            input = input.map_or("-", |i| i.name()),
            value = request.value,
            tick = self.tick,
            "drill"
        );
    }

    /// Advances the devices by one tick of `dt_ms`, the robot being as `robot` says.
    pub fn step(&mut self, robot: &RobotAt, dt_ms: f64) {
        self.tick += 1;
        // Drills whose trigger holds now become due after their delay.
        let tick = self.tick;
        let mut fired = Vec::new();
        self.drills.retain_mut(|drill| {
            if drill.due.is_none() {
                let holds = match SimTrigger::from_code(drill.request.trigger) {
                    Some(SimTrigger::Now) | None => true,
                    Some(SimTrigger::InContact) => robot.in_contact,
                    Some(SimTrigger::Moving) => robot.moving && !robot.in_contact,
                    Some(SimTrigger::AtRest) => !robot.moving && !robot.in_contact && robot.enabled,
                };
                if holds {
                    drill.due = Some(tick + u64::from(drill.request.delay_ms));
                }
            }
            if drill.due.is_some_and(|due| due <= tick) {
                fired.push(drill.request);
                false
            } else {
                true
            }
        });
        for request in fired {
            self.fire(&request);
        }

        let air = self.input(IoInput::AirOk, robot);
        // The cylinders move only with air, the gripper not while jammed.
        if air && !self.gripper_jammed {
            let travel = self.params.gripper.travel_ms;
            self.gripper.towards(self.gripper_closing, travel, dt_ms);
        }
        if air {
            let extend = self.outputs & IoOutput::BackPlateExtend.bit() != 0;
            self.plate.towards(extend, self.params.back_plate.travel_ms, dt_ms);
        }
        // The fingers close on the part in the dock; opened at the dock, they leave it there.
        if self.gripper.extended() && robot.at_dock && self.dock_part && !self.held {
            self.dock_part = false;
            self.held = true;
            self.parts_taken += 1;
            self.press_at = None;
        }
        if !self.gripper.extended() && self.held {
            if robot.at_dock {
                self.held = false;
                self.dock_part = true;
                self.fresh = false;
                if self.feeder {
                    self.feed_at = Some(tick + self.params.feeder.swap_ms);
                }
            } else if self.gripper.retracted() {
                // Opened away from the dock: the part falls out of the cell.
                self.held = false;
                tracing::warn!(tick, "the gripper opened away from the dock: the part fell");
            }
        }
        // The feeder takes a sanded part away and puts a fresh one on the dock, then presses
        // cycle start while the fresh part waits in the open gripper.
        if self.feed_at.is_some_and(|at| at <= tick) {
            self.feed_at = None;
            if self.feeder {
                self.dock_part = true;
                self.fresh = true;
                self.press_at = Some(tick);
            }
        }
        if self.press_at.is_some_and(|at| at <= tick) {
            let waiting = self.feeder && self.dock_part && self.fresh && !self.held;
            if waiting && robot.at_dock && self.gripper.retracted() {
                let button = IoInput::CycleStart as usize;
                self.pressed_until[button] = tick + self.params.feeder.start_press_ms;
            }
            self.press_at = waiting.then_some(tick + 1000);
        }
        // A real converter's frequency is what it reports.
        if let Some(hz) = self.external_hz {
            self.frequency_hz = hz;
            return;
        }
        // The converter ramps to its set-point while running, coasts to 0 otherwise.
        let c = &self.params.converter;
        let target = if self.running && self.fault.is_none() { self.setpoint_hz } else { 0.0 };
        let rate_hz_per_ms = if target > self.frequency_hz {
            c.rated_hz / (c.ramp_s * 1e3)
        } else {
            c.rated_hz / (c.coast_s * 1e3)
        };
        let step = rate_hz_per_ms * dt_ms;
        self.frequency_hz = if (target - self.frequency_hz).abs() <= step {
            target
        } else {
            self.frequency_hz + step * (target - self.frequency_hz).signum()
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DOCK: RobotAt =
        RobotAt { at_dock: true, in_contact: false, moving: false, enabled: true };
    const AWAY: RobotAt =
        RobotAt { at_dock: false, in_contact: false, moving: true, enabled: true };

    fn params() -> DeviceParams {
        DeviceParams { back_plate_stroke_m: 0.01, ..DeviceParams::default() }
    }

    fn run(devices: &mut Devices, robot: &RobotAt, ms: u64) {
        for _ in 0..ms {
            devices.step(robot, 1.0);
        }
    }

    fn set(devices: &mut Devices, outputs: &[(IoOutput, bool)]) {
        devices.io_request(&IoRequest::set(1, outputs)).unwrap();
    }

    #[test]
    fn the_gripper_takes_the_fed_part_at_the_dock_in_its_travel_time_and_leaves_it_there() {
        let mut d = Devices::at_power_on(params());
        assert!(!d.input(IoInput::PartPresent, &DOCK));
        run(&mut d, &DOCK, 500);
        assert!(d.input(IoInput::PartPresent, &DOCK));
        assert!(d.input(IoInput::CycleStart, &DOCK), "the feeder presses start");
        set(&mut d, &[(IoOutput::GripperClose, true)]);
        run(&mut d, &DOCK, 149);
        assert!(!d.input(IoInput::GripperClosed, &DOCK) && !d.holding());
        run(&mut d, &DOCK, 1);
        assert!(d.input(IoInput::GripperClosed, &DOCK) && d.holding());
        // Away from the dock the part goes with the gripper.
        assert!(!d.input(IoInput::PartPresent, &AWAY));
        set(&mut d, &[(IoOutput::GripperClose, false), (IoOutput::GripperOpen, true)]);
        run(&mut d, &DOCK, 150);
        assert!(d.input(IoInput::GripperOpen, &DOCK) && !d.holding());
        assert!(d.input(IoInput::PartPresent, &DOCK), "the sanded part is on the dock");
        // The feeder swaps the part 500 ms after the fingers let go, and presses start.
        run(&mut d, &DOCK, 400);
        assert!(d.input(IoInput::CycleStart, &DOCK), "a fresh part, start pressed");
        assert_eq!(d.parts_taken(), 1);
    }

    #[test]
    fn closing_away_from_the_dock_or_without_a_part_grips_nothing_and_a_jam_stops_the_fingers() {
        let mut d = Devices::at_power_on(params());
        set(&mut d, &[(IoOutput::GripperClose, true)]);
        run(&mut d, &AWAY, 200);
        assert!(d.input(IoInput::GripperClosed, &AWAY) && !d.holding());
        let mut d = Devices::at_power_on(params());
        d.drill(&SimRequest { op: SimOp::Feeder.code(), value: 0, ..SimRequest::default() })
            .unwrap();
        run(&mut d, &DOCK, 600);
        assert!(!d.input(IoInput::PartPresent, &DOCK), "no part fed");
        let jam = SimRequest { op: SimOp::JamGripper.code(), value: 1, ..SimRequest::default() };
        d.drill(&jam).unwrap();
        run(&mut d, &DOCK, 1);
        set(&mut d, &[(IoOutput::GripperClose, true)]);
        run(&mut d, &DOCK, 500);
        assert!(!d.input(IoInput::GripperClosed, &DOCK));
        assert!(d.input(IoInput::GripperOpen, &DOCK), "jammed where it was");
    }

    #[test]
    fn the_belt_ramps_in_its_time_coasts_down_and_a_fault_stops_it_until_reset() {
        let mut d = Devices::at_power_on(params());
        let run_belt = BeltRequest { op: BeltOp::Run.code(), ..BeltRequest::default() };
        d.belt_request(&run_belt).unwrap();
        run(&mut d, &AWAY, 1000);
        assert!((d.belt_state().frequency_hz - 25.0).abs() < 1e-9);
        assert!(d.belt_state().running() && !d.belt_state().at_speed());
        run(&mut d, &AWAY, 990);
        assert!(d.belt_state().at_speed(), "within the band 10 ms before the end");
        run(&mut d, &AWAY, 10);
        assert!((d.belt_speed_fraction() - 1.0).abs() < 1e-9);
        let fault = SimRequest { op: SimOp::BeltFault.code(), value: 7, ..SimRequest::default() };
        d.drill(&fault).unwrap();
        run(&mut d, &AWAY, 1000);
        assert_eq!(d.belt_state().fault(), Some(7));
        assert!((d.belt_state().frequency_hz - 25.0).abs() < 0.1, "coasting");
        assert!(d.belt_request(&run_belt).unwrap_err().contains("fault 7"));
        let reset = BeltRequest { op: BeltOp::ResetFault.code(), ..BeltRequest::default() };
        d.belt_request(&reset).unwrap();
        d.belt_request(&run_belt).unwrap();
        run(&mut d, &AWAY, 2000);
        assert!(d.belt_state().at_speed());
    }

    #[test]
    fn drills_wait_for_their_trigger_and_delay_and_holds_override_until_released() {
        let mut d = Devices::ready(params());
        let open_chain = SimRequest {
            op: SimOp::HoldInput.code(),
            input: IoInput::EstopClosed.code(),
            value: 0,
            trigger: SimTrigger::InContact.code(),
            delay_ms: 30,
            ..SimRequest::default()
        };
        d.drill(&open_chain).unwrap();
        run(&mut d, &AWAY, 100);
        assert!(d.input(IoInput::EstopClosed, &AWAY), "not in contact yet");
        let contact = RobotAt { in_contact: true, ..AWAY };
        // The first tick in contact counts as 0 ms.
        run(&mut d, &contact, 30);
        assert!(d.input(IoInput::EstopClosed, &contact));
        run(&mut d, &contact, 1);
        assert!(!d.input(IoInput::EstopClosed, &contact), "opened 30 ms into the contact");
        let release = SimRequest {
            op: SimOp::ReleaseInput.code(),
            input: IoInput::EstopClosed.code(),
            ..SimRequest::default()
        };
        d.drill(&release).unwrap();
        run(&mut d, &AWAY, 1);
        assert!(d.input(IoInput::EstopClosed, &AWAY));
        let bad = SimRequest { op: SimOp::PressButton.code(), input: 4, ..SimRequest::default() };
        assert!(d.drill(&bad).unwrap_err().contains("not a button"));
        assert!(d.drill(&SimRequest { op: 77, ..SimRequest::default() }).is_err());
    }

    #[test]
    fn the_back_plate_extends_in_its_travel_time_and_backs_the_belt() {
        let mut d = Devices::at_power_on(params());
        assert!((d.back_plate_gap_m() - 0.01).abs() < 1e-12);
        set(&mut d, &[(IoOutput::BackPlateExtend, true)]);
        run(&mut d, &AWAY, 150);
        assert!(d.input(IoInput::BackPlateExtended, &AWAY));
        assert_eq!(d.back_plate_gap_m(), 0.0);
        // Without air nothing moves.
        let no_air = SimRequest {
            op: SimOp::HoldInput.code(),
            input: IoInput::AirOk.code(),
            value: 0,
            ..SimRequest::default()
        };
        d.drill(&no_air).unwrap();
        set(&mut d, &[(IoOutput::BackPlateExtend, false)]);
        run(&mut d, &AWAY, 300);
        assert!(d.input(IoInput::BackPlateExtended, &AWAY));
    }
}
