//! The simulated world: robot, drives, belt contact, coat, sensor, scanner and the machine's
//! other devices (gripper, back plate, belt converter, safety circuit, feeder), advanced one
//! 1 ms tick at a time. No IPC: the service adapter feeds it commands and publishes what it
//! reports. Everything random is drawn from the configured seed, so a run in lockstep mode is
//! the same bit for bit.

use nalgebra::{Isometry3, Vector3, Vector4};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use sandcell_cell::Belt;
use sandcell_cell::{head_origin, world_from_object};
use sandcell_ipc::msg::{
    BeltRequest, BeltState, CommandMode, IoInput, IoRequest, IoState, JointCommand, JointState,
    Point, SimOp, SimRequest, WrenchSample, drive_flags, sensor_flags,
};

use crate::coat::Coat;
use crate::config::SimConfig;
use crate::contact::{Contact, Motion, Scratch, contact, wear};
use crate::devices::{Devices, RobotAt};
use crate::dynamics::{State, rk4_step};
use crate::object::Object;
use crate::scanner::{CaptureStats, Scanner};

/// One tick, ns of cell time.
pub const TICK_NS: u64 = 1_000_000;

/// The drives' mode.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Drive {
    /// Applying the commanded torque.
    Enabled,
    /// Holding `target`.
    Braked {
        /// Held position.
        target: Vector4<f64>,
        /// Why.
        cause: BrakeCause,
    },
}

/// Why the drives brake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BrakeCause {
    /// Power-on, or a brake request of the supervisor: held until released.
    Request,
    /// A joint command in brake mode: the next torque command releases it.
    Command,
    /// No command for the watchdog time: held until released.
    Watchdog,
    /// The emergency-stop chain opened (safe torque off): held until the chain is closed
    /// and the drives are released.
    SafeTorqueOff,
}

/// How far from the docking pose the robot counts as at the dock: 2 mm, 0.01 rad.
const DOCK_TOLERANCE: [f64; 4] = [0.002, 0.002, 0.01, 0.01];
/// A joint faster than this moves: 5 mm/s, 0.01 rad/s.
const MOVING: [f64; 4] = [0.005, 0.005, 0.01, 0.01];

/// What a scan needs of the world at one instant.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Joint positions.
    pub q: [f64; 4],
    /// world_from_object.
    pub pose: Isometry3<f64>,
    /// The coat.
    pub coat: Coat,
    /// Cell time, ns.
    pub cell_time_ns: u64,
    /// The gripper holds the object.
    pub held: bool,
}

/// The simulated world.
#[derive(Debug)]
pub struct World {
    config: SimConfig,
    object: Object,
    coat: Coat,
    scanner: Scanner,
    state: State,
    tick: u64,
    drive: Drive,
    command: Vector4<f64>,
    applied: Vector4<f64>,
    last_command_tick: u64,
    saturated: bool,
    contact: Contact,
    /// The contact of the sub-step being integrated, and the buffer of both.
    substep_contact: Contact,
    scratch: Scratch,
    rng: ChaCha8Rng,
    bias: [f64; 6],
    biased: bool,
    devices: Devices,
}

impl World {
    /// A world ready to sand, as the job leaves the machine before a contact: `object` held in
    /// the closed gripper, the back plate extended, the belt at its rated speed; the robot at
    /// the configured start pose, the drives braked (they start when released). For tests and
    /// benchmarks of the control loop, and the simulator's `--machine-ready`.
    pub fn new(config: SimConfig, object: Object) -> Self {
        let devices = Devices::ready(config.devices());
        Self::with_devices(config, object, devices)
    }

    /// The machine at power-on: the gripper open and empty at the dock, where the feeder puts
    /// the first part; the back plate retracted; the belt stopped; the robot at the configured
    /// start pose, the drives braked.
    pub fn at_power_on(config: SimConfig, object: Object) -> Self {
        let devices = Devices::at_power_on(config.devices());
        Self::with_devices(config, object, devices)
    }

    fn with_devices(config: SimConfig, object: Object, devices: Devices) -> Self {
        let coat = Coat::new(&object, config.wear.cell_m);
        let scanner = Scanner::new(
            config.geometry.scanner.clone(),
            config.geometry.bodies.floor_plate.clone(),
            config.scanner.clone(),
        );
        let q = Vector4::from(config.drive.start);
        let rng = ChaCha8Rng::seed_from_u64(config.seed);
        Self {
            coat,
            scanner,
            state: State { q, qd: Vector4::zeros() },
            tick: 0,
            drive: Drive::Braked { target: q, cause: BrakeCause::Request },
            command: Vector4::zeros(),
            applied: Vector4::zeros(),
            last_command_tick: 0,
            saturated: false,
            contact: Contact::default(),
            substep_contact: Contact::default(),
            scratch: Scratch::default(),
            rng,
            bias: [0.0; 6],
            biased: false,
            devices,
            object,
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The object.
    pub fn object(&self) -> &Object {
        &self.object
    }

    /// The coat.
    pub fn coat(&self) -> &Coat {
        &self.coat
    }

    /// The coat, mutable (tests).
    pub fn coat_mut(&mut self) -> &mut Coat {
        &mut self.coat
    }

    /// The robot's state.
    pub fn state(&self) -> &State {
        &self.state
    }

    /// Puts the robot in a state (tests, start-up).
    pub fn set_state(&mut self, state: State) {
        self.state = state;
        if let Drive::Braked { target, .. } = &mut self.drive {
            *target = state.q;
        }
        self.update_contact(false);
    }

    /// The current tick.
    pub fn tick(&self) -> u64 {
        self.tick
    }

    /// Cell time, ns (lockstep: ticks since start).
    pub fn cell_time_ns(&self) -> u64 {
        self.tick * TICK_NS
    }

    /// The contact at the end of the last tick.
    pub fn contact(&self) -> &Contact {
        &self.contact
    }

    /// world_from_object now.
    pub fn pose(&self) -> Isometry3<f64> {
        world_from_object(&self.config.geometry, &self.state.q.into())
    }

    /// True while the drives are braked.
    pub fn braked(&self) -> bool {
        matches!(self.drive, Drive::Braked { .. })
    }

    /// Takes a joint command answering some tick; it applies from the next tick on.
    pub fn apply_command(&mut self, command: &JointCommand) {
        self.last_command_tick = self.tick;
        match command.mode() {
            Some(CommandMode::Torque) if command.tau.iter().all(|t| t.is_finite()) => {
                self.command = Vector4::from(command.tau);
                if let Drive::Braked { cause: BrakeCause::Command, .. } = self.drive {
                    self.drive = Drive::Enabled;
                }
            }
            // A brake command, an unknown mode or a non-finite torque: brake and hold.
            _ => self.brake(BrakeCause::Command),
        }
    }

    /// Brakes the drives and holds the current position. A latched cause (request, watchdog)
    /// replaces a commanded brake, safe torque off replaces every other; nothing replaces a
    /// latched one but [`World::release`].
    pub fn brake(&mut self, cause: BrakeCause) {
        match &mut self.drive {
            Drive::Braked { cause: current, .. } => {
                if *current == BrakeCause::Command || cause == BrakeCause::SafeTorqueOff {
                    *current = cause;
                }
            }
            Drive::Enabled => self.drive = Drive::Braked { target: self.state.q, cause },
        }
    }

    /// Why the drives are braked, if they are.
    pub fn brake_cause(&self) -> Option<BrakeCause> {
        match self.drive {
            Drive::Braked { cause, .. } => Some(cause),
            Drive::Enabled => None,
        }
    }

    /// Releases the brake; torque commands apply again. Releasing drives that are already
    /// enabled changes nothing (a repeated request must not reset the running command).
    /// Refused while the emergency-stop chain is open: the safety circuit holds the torque off.
    pub fn release(&mut self) -> Result<(), String> {
        if !self.input(IoInput::EstopClosed) {
            return Err("the emergency-stop chain is open: the drives stay without torque until                         it is closed"
                .to_owned());
        }
        if self.drive == Drive::Enabled {
            return Ok(());
        }
        self.drive = Drive::Enabled;
        self.command = Vector4::zeros();
        self.last_command_tick = self.tick;
        Ok(())
    }

    /// The bias taken off the sensor's readings (zeros until biased).
    pub fn sensor_bias(&self) -> [f64; 6] {
        self.bias
    }

    /// Takes the current sensor reading as its bias.
    pub fn bias_sensor(&mut self) {
        let raw = self.raw_wrench();
        self.bias = raw;
        self.biased = true;
    }

    /// Where the robot is, for the devices.
    fn robot_at(&self) -> RobotAt {
        let dock = self.config.geometry.dock_pose;
        let q = &self.state.q;
        let qd = &self.state.qd;
        RobotAt {
            at_dock: (0..4).all(|j| (q[j] - dock[j]).abs() <= DOCK_TOLERANCE[j]),
            in_contact: self.contact.normal_force_n > 0.0,
            moving: (0..4).any(|j| qd[j].abs() > MOVING[j]),
            enabled: !self.braked(),
        }
    }

    fn input(&self, input: IoInput) -> bool {
        self.devices.input(input, &self.robot_at())
    }

    /// The I/O module's state for the current tick.
    pub fn io_state(&self) -> IoState {
        let mut state = self.devices.io_state(&self.robot_at());
        state.stamp.cell_time_ns = self.cell_time_ns();
        state
    }

    /// The converter's state for the current tick.
    pub fn belt_state(&self) -> BeltState {
        let mut state = self.devices.belt_state();
        state.stamp.cell_time_ns = self.cell_time_ns();
        state
    }

    /// Sets the I/O module's outputs.
    pub fn io_request(&mut self, request: &IoRequest) -> Result<(), String> {
        self.devices.io_request(request)
    }

    /// Commands the belt's converter.
    pub fn belt_request(&mut self, request: &BeltRequest) -> Result<(), String> {
        self.devices.belt_request(request)
    }

    /// The I/O module is a real one (another driver serves it): its outputs, as it reads them
    /// back, drive the simulated valves.
    pub fn follow_io_outputs(&mut self, outputs: u32) {
        self.devices.follow_outputs(outputs);
    }

    /// The converter is a real one: the belt runs at its output frequency.
    pub fn follow_belt(&mut self, frequency_hz: f64) {
        self.devices.follow_belt(frequency_hz);
    }

    /// Arms a drill (the surroundings: air, emergency stop, door, feeder, faults).
    pub fn drill(&mut self, request: &SimRequest) -> Result<(), String> {
        if SimOp::from_code(request.op) == Some(SimOp::DriveFault)
            && self.config.ethercat.interface.is_empty()
        {
            return Err("the robot is served over iceoryx2, not as EtherCAT drives: a drive \
                        fault is a drill of the emulated drives (`--ethercat IF`)"
                .to_owned());
        }
        self.devices.drill(request)
    }

    /// The drive faults drilled since the last call: (axis, error code).
    pub fn take_drive_faults(&mut self) -> Vec<(usize, u16)> {
        self.devices.take_drive_faults()
    }

    /// The link cuts drilled since the last call: (link, ms).
    pub fn take_link_cuts(&mut self) -> Vec<(sandcell_ipc::msg::SimLink, u32)> {
        self.devices.take_link_cuts()
    }

    /// True while the gripper holds the object.
    pub fn holding(&self) -> bool {
        self.devices.holding()
    }

    /// The belt as it is now: backed by the plate where it stands, moving at the converter's
    /// speed.
    fn belt_now(&self) -> Belt {
        let rated = &self.config.geometry.belt;
        Belt {
            x_m: rated.x_m + self.devices.back_plate_gap_m(),
            speed_m_s: rated.speed_m_s * self.devices.belt_speed_fraction(),
            ..rated.clone()
        }
    }

    /// Advances the world by one tick of 1 ms.
    pub fn step(&mut self) {
        // The safety circuit cuts the torque while the emergency-stop chain is open.
        if !self.input(IoInput::EstopClosed) {
            self.brake(BrakeCause::SafeTorqueOff);
        }
        let watchdog_ticks = self.config.drive.watchdog_ms;
        if !self.braked() && self.tick.saturating_sub(self.last_command_tick) >= watchdog_ticks {
            self.brake(BrakeCause::Watchdog);
        }
        let substeps = self.config.drive.substeps.max(1);
        let dt = 1e-3 / f64::from(substeps);
        let limits = self.config.geometry.limits.clone();
        // The brake backs off along x while the object presses the belt: braked drives hold
        // without pushing into it.
        if let Drive::Braked { target, .. } = &mut self.drive
            && self.contact.normal_force_n > 0.0
        {
            target[0] = target[0].min(self.state.q[0] - self.contact.depth_m.max(0.0));
        }
        let effort = Vector4::from(limits.effort);
        let drive = self.drive;
        let command = self.command;
        let params = self.config.robot.clone();
        let hold_kp = Vector4::from(self.config.drive.hold_kp);
        let hold_kd = Vector4::from(self.config.drive.hold_kd);
        let mut saturated = false;
        let mut applied = Vector4::zeros();
        for _ in 0..substeps {
            // The contact force is held over each sub-step (0.25 ms by default); the back
            // plate's dynamics (k_e on tens of kg) are a hundred times slower.
            self.update_contact(true);
            let contact_force = self.substep_contact.joint_force;
            self.state = rk4_step(&params, &self.state, dt, |s| {
                let wanted = match drive {
                    Drive::Enabled => command,
                    Drive::Braked { target, .. } => {
                        (target - s.q).component_mul(&hold_kp) - s.qd.component_mul(&hold_kd)
                    }
                };
                let u = wanted.zip_map(&effort, |w, e| w.clamp(-e, e));
                saturated |= u != wanted;
                applied = u;
                u + contact_force - params.friction(&s.qd)
                    + params.hard_stops(s, &limits.min, &limits.max)
            });
        }
        self.applied = applied;
        self.saturated = saturated;
        self.update_contact(false);
        wear(&mut self.coat, &self.contact.patch, self.config.wear.preston_per_pa, 1e-3);
        let taken = self.devices.parts_taken();
        self.devices.step(&self.robot_at(), 1.0);
        if self.devices.parts_taken() != taken {
            // The gripper took a fresh, fully coated part from the dock.
            self.coat = Coat::new(&self.object, self.config.wear.cell_m);
        }
        // A chain opened during this tick cuts the torque at once: the state published for it
        // already says so.
        if !self.input(IoInput::EstopClosed) {
            self.brake(BrakeCause::SafeTorqueOff);
        }
        self.tick += 1;
    }

    /// The contact of the robot's state now, into the tick's contact or (`substep`) the
    /// sub-step's.
    fn update_contact(&mut self, substep: bool) {
        let belt = self.belt_now();
        let out = if substep { &mut self.substep_contact } else { &mut self.contact };
        if !self.devices.holding() {
            out.clear(0.0);
            return;
        }
        let q: [f64; 4] = self.state.q.into();
        let motion = Motion::new(
            world_from_object(&self.config.geometry, &q),
            head_origin(&self.config.geometry, &q),
            self.state.qd,
            q[2],
        );
        contact(&belt, &self.object, &self.coat, &motion, &mut self.scratch, out);
    }

    /// The joint state to publish for the current tick.
    pub fn joint_state(&self) -> JointState {
        let limits = &self.config.geometry.limits;
        let mut flags = 0;
        if let Drive::Braked { cause, .. } = self.drive {
            flags |= drive_flags::BRAKED;
            match cause {
                BrakeCause::Watchdog => flags |= drive_flags::WATCHDOG_TRIPPED,
                BrakeCause::SafeTorqueOff => flags |= drive_flags::SAFE_TORQUE_OFF,
                BrakeCause::Request | BrakeCause::Command => {}
            }
        }
        if (0..4).any(|j| self.state.q[j] <= limits.min[j] || self.state.q[j] >= limits.max[j]) {
            flags |= drive_flags::AT_LIMIT;
        }
        if self.saturated {
            flags |= drive_flags::SATURATED;
        }
        let mut sample = JointState {
            tick: self.tick,
            q: self.state.q.into(),
            qd: self.state.qd.into(),
            tau: self.applied.into(),
            drive_flags: flags,
            ..JointState::default()
        };
        sample.stamp.cell_time_ns = self.cell_time_ns();
        sample
    }

    /// The contact wrench in the tool frame plus the sensor's offset, before bias and noise.
    fn raw_wrench(&self) -> [f64; 6] {
        let rotation = self.pose().rotation.inverse();
        let force = rotation * self.contact.force;
        let torque = rotation * self.contact.torque;
        let o = self.config.sensor.raw_offset;
        [
            force.x + o[0],
            force.y + o[1],
            force.z + o[2],
            torque.x + o[3],
            torque.y + o[4],
            torque.z + o[5],
        ]
    }

    /// The wrench sample to publish for the current tick (draws the sensor noise).
    pub fn wrench(&mut self) -> WrenchSample {
        let raw = self.raw_wrench();
        let force_noise = Normal::new(0.0, self.config.sensor.force_noise_n.max(0.0))
            .unwrap_or_else(|_| unreachable!("σ ≥ 0"));
        let torque_noise = Normal::new(0.0, self.config.sensor.torque_noise_n_m.max(0.0))
            .unwrap_or_else(|_| unreachable!("σ ≥ 0"));
        let mut value = [0.0; 6];
        for (k, v) in value.iter_mut().enumerate() {
            let noise = if k < 3 {
                force_noise.sample(&mut self.rng)
            } else {
                torque_noise.sample(&mut self.rng)
            };
            *v = raw[k] - self.bias[k] + noise;
        }
        let mut sample = WrenchSample {
            sensor_sequence: self.tick,
            force: [value[0], value[1], value[2]],
            torque: [value[3], value[4], value[5]],
            sensor_flags: if self.biased { 0 } else { sensor_flags::UNBIASED },
            ..WrenchSample::default()
        };
        sample.stamp.cell_time_ns = self.cell_time_ns();
        sample
    }

    /// What a scan needs of this instant.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            q: self.state.q.into(),
            pose: self.pose(),
            coat: self.coat.clone(),
            cell_time_ns: self.cell_time_ns(),
            held: self.devices.holding(),
        }
    }

    /// The scanner.
    pub fn scanner(&self) -> &Scanner {
        &self.scanner
    }

    /// Captures a view now (tests; the service renders from a [`Snapshot`] on its own thread).
    pub fn capture(&self, capture: u64) -> (Vec<Point>, CaptureStats) {
        let held = self.devices.holding();
        self.scanner.capture(
            &self.object,
            held,
            &self.coat,
            &self.pose(),
            self.config.seed,
            capture,
        )
    }

    /// The world x at which a face of the object (in the object frame, outward `normal`) sits
    /// for joint positions `q` (its centroid), for tests that place a face on the belt.
    pub fn face_centroid_world(&self, face: usize, q: &[f64; 4]) -> Vector3<f64> {
        let pose = world_from_object(&self.config.geometry, q);
        (pose * self.object.faces[face].centroid).coords
    }
}
