//! The driver's cycle, apart from the bus: what one exchange's inputs mean (the joint state,
//! the faults), and what the next exchange's outputs are (each drive's controlword towards
//! what the cell asks, its target torque from the joint command).
//!
//! The drives follow the simulator's robot in everything the cell sees:
//!
//! - at power-on, and after the supervisor's brake request, they hold on their brakes
//!   (switched on) until the supervisor releases them;
//! - a joint command in brake mode holds them; the next torque command drives again;
//! - no joint command for the command timeout, a frame lost, a wrong working counter, a
//!   SubDevice out of OP, a drive's error code or a drive that leaves operation enabled by
//!   itself: a quick stop (the drives brake), the first cause kept until the supervisor's
//!   release, which resets the drives' faults and walks them back to switched on (the
//!   controller's next torque command enables them);
//! - the release fails, naming the axes and their state, when the drives are not back
//!   within [`RELEASE_CYCLES`] (a fault that stays, safe torque off).

use sandcell_ipc::msg::{CommandMode, JOINTS, JointCommand, drive_flags};

use super::axis::{Inputs, Intent, Outputs, controlword};
use super::bus::Exchanged;
use super::config::EthercatConfig;
use crate::cia402::{AxisScale, DriveState, error_code, status};

/// The axes' names, in joint order.
pub const AXES: [&str; JOINTS] = ["x", "y", "θ1", "θ2"];

/// Cycles a release may take to bring every drive back (0.5 s at 1 kHz).
pub const RELEASE_CYCLES: u64 = 500;

/// Why the drives are stopped until the supervisor releases them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Stop {
    /// Power-on, or the supervisor's brake request: held on the brakes.
    Requested,
    /// No joint command for the command timeout.
    CommandTimeout {
        /// The timeout, ms.
        ms: u64,
    },
    /// A process-data frame did not come back.
    FrameLost(String),
    /// An exchange came back with another working counter than the segment's.
    WorkingCounter {
        /// What came back.
        got: u16,
        /// What the segment gives.
        expected: u16,
    },
    /// An axis's SubDevice is not in OP (its sync manager watchdog ran out, say).
    NotOperational {
        /// The axis.
        axis: usize,
    },
    /// A drive reports an error code.
    DriveFault {
        /// The axis.
        axis: usize,
        /// Its error code (0x603F).
        code: u16,
    },
    /// A drive left operation enabled by itself.
    LeftOperation {
        /// The axis.
        axis: usize,
        /// The state it went to.
        state: &'static str,
    },
    /// A release that did not bring the drives back.
    NotReleased(String),
}

impl Stop {
    /// True for every stop but the one the supervisor asked for.
    pub fn is_fault(&self) -> bool {
        !matches!(self, Self::Requested)
    }

    /// In words, naming the axis.
    pub fn describe(&self) -> String {
        match self {
            Self::Requested => "held on the brakes until released".to_owned(),
            Self::CommandTimeout { ms } => {
                format!("no joint command for {ms} ms: quick stop (command watchdog)")
            }
            Self::FrameLost(why) => format!("a process-data frame was lost ({why}): quick stop"),
            Self::WorkingCounter { got, expected } => format!(
                "working counter {got}, the segment gives {expected} (a SubDevice did not take \
                 part): quick stop"
            ),
            Self::NotOperational { axis } => {
                format!("axis {} ({}): its SubDevice left OP: quick stop", axis, AXES[*axis])
            }
            Self::DriveFault { axis, code } => format!(
                "axis {} ({}): drive fault {code:#06x} ({}): quick stop",
                axis,
                AXES[*axis],
                error_code::describe(*code)
            ),
            Self::LeftOperation { axis, state } => format!(
                "axis {} ({}): the drive left operation enabled for {state}: quick stop",
                axis, AXES[*axis]
            ),
            Self::NotReleased(why) => format!("not released: {why}"),
        }
    }
}

/// The cycle's counters, since the driver started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    /// Exchanges tried.
    pub cycles: u64,
    /// Frames that did not come back.
    pub lost_frames: u64,
    /// Exchanges that did not give the segment's working counter: a wrong one, or none (a
    /// frame that did not come back, counted in `lost_frames` too, as SOEM's and TwinCAT's
    /// working-counter checks count it).
    pub wkc_errors: u64,
    /// Quick stops (faults latched).
    pub quick_stops: u64,
}

/// One exchange's meaning for the cell: the joint state's values.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observed {
    /// Joint positions.
    pub q: [f64; JOINTS],
    /// Joint velocities.
    pub qd: [f64; JOINTS],
    /// Joint efforts the drives apply.
    pub tau: [f64; JOINTS],
    /// [`drive_flags`] bits.
    pub flags: u32,
}

/// A release under way: how long it has taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Releasing {
    cycles: u64,
}

/// The cycle's state between exchanges.
#[derive(Debug)]
pub struct Cycle {
    scales: Vec<AxisScale>,
    max_torque: Vec<i16>,
    safe_torque_off: Vec<u16>,
    timeout_cycles: u64,
    timeout_ms: u64,
    stop: Option<Stop>,
    releasing: Option<Releasing>,
    /// The newest joint command: efforts and mode.
    command: Option<([f64; JOINTS], CommandMode)>,
    cycles_since_command: u64,
    /// Per axis: the controlword sent last, the intent it served.
    last_words: Vec<u16>,
    last_intent: Intent,
    /// Per axis: the newest inputs.
    inputs: Vec<Inputs>,
    in_op: Vec<bool>,
    saturated: bool,
    /// The counters.
    pub counts: Counts,
}

impl Cycle {
    /// The cycle at start: every drive held until the supervisor releases them.
    pub fn new(config: &EthercatConfig) -> Self {
        let n = config.axes.len();
        let cycle_us = config.cycle_us.max(1);
        Self {
            scales: config.axes.iter().map(|a| a.scale).collect(),
            max_torque: config
                .axes
                .iter()
                .map(|a| i16::try_from(a.max_torque_per_mille).unwrap_or(i16::MAX))
                .collect(),
            safe_torque_off: config.axes.iter().map(|a| a.safe_torque_off_code).collect(),
            timeout_cycles: (config.command_timeout_ms * 1000).div_ceil(cycle_us),
            timeout_ms: config.command_timeout_ms,
            stop: Some(Stop::Requested),
            releasing: None,
            command: None,
            cycles_since_command: 0,
            last_words: vec![0; n],
            last_intent: Intent::Hold,
            inputs: vec![Inputs::default(); n],
            in_op: vec![false; n],
            saturated: false,
            counts: Counts::default(),
        }
    }

    /// Why the drives are stopped, if they are.
    pub fn stop(&self) -> Option<&Stop> {
        self.stop.as_ref()
    }

    /// The fault, if one stopped the drives.
    pub fn fault(&self) -> Option<String> {
        self.stop.as_ref().filter(|s| s.is_fault()).map(Stop::describe)
    }

    /// The newest inputs of every axis.
    pub fn inputs(&self) -> &[Inputs] {
        &self.inputs
    }

    /// The axes whose SubDevice was not in OP at the last exchange.
    pub fn not_in_op(&self) -> Vec<usize> {
        self.in_op.iter().enumerate().filter(|(_, op)| !**op).map(|(i, _)| i).collect()
    }

    /// The supervisor's brake request: the drives hold until released (a fault already
    /// latched stays the cause).
    pub fn brake(&mut self) {
        self.releasing = None;
        if self.stop.as_ref().is_none_or(|s| !s.is_fault()) {
            self.stop = Some(Stop::Requested);
        }
    }

    /// The supervisor's release: faults reset, the drives walked back to switched on. Its
    /// outcome comes from [`Cycle::observe`].
    pub fn release(&mut self) {
        self.stop = None;
        self.releasing = Some(Releasing { cycles: 0 });
        // The controller's next torque command enables the drives.
        self.command = None;
        self.cycles_since_command = 0;
    }

    /// True while a release is under way.
    pub fn releasing(&self) -> bool {
        self.releasing.is_some()
    }

    /// The exchanges since the release under way began, if one is.
    pub fn release_cycles(&self) -> Option<u64> {
        self.releasing.as_ref().map(|r| r.cycles)
    }

    /// A joint command for the next exchange.
    pub fn command(&mut self, command: &JointCommand) {
        let mode = match command.mode() {
            Some(CommandMode::Torque) if command.tau.iter().all(|t| t.is_finite()) => {
                CommandMode::Torque
            }
            // A brake command, an unknown mode or a non-finite torque: hold.
            _ => CommandMode::Brake,
        };
        self.command = Some((command.tau, mode));
        self.cycles_since_command = 0;
    }

    fn latch(&mut self, stop: Stop) {
        let replaces = match &self.stop {
            None => true,
            Some(current) => !current.is_fault(),
        };
        if replaces {
            tracing::warn!(cause = %stop.describe(), "the drives stop");
            self.counts.quick_stops += 1;
            self.stop = Some(stop);
        }
    }

    /// Takes one exchange's result (`Err`: the frame did not come back): the joint state it
    /// gives, and the outcome of a release that ended with it.
    pub fn observe(
        &mut self,
        exchanged: Result<&Exchanged, &str>,
        expected_wkc: u16,
    ) -> (Observed, Option<Result<(), String>>) {
        self.counts.cycles += 1;
        let mut fault: Option<Stop> = None;
        match exchanged {
            Err(why) => {
                self.counts.lost_frames += 1;
                self.counts.wkc_errors += 1;
                fault = Some(Stop::FrameLost(why.to_owned()));
            }
            Ok(ex) => {
                if ex.wkc != expected_wkc {
                    self.counts.wkc_errors += 1;
                    fault = Some(Stop::WorkingCounter { got: ex.wkc, expected: expected_wkc });
                }
                for (axis, (inputs, in_op)) in ex.inputs.iter().zip(&ex.in_op).enumerate() {
                    let was = self.inputs.get(axis).and_then(Inputs::state);
                    if axis < self.inputs.len() {
                        self.inputs[axis] = *inputs;
                        self.in_op[axis] = *in_op;
                    }
                    if fault.is_some() {
                        continue;
                    }
                    let now = inputs.state();
                    if !in_op {
                        fault = Some(Stop::NotOperational { axis });
                    } else if inputs.error_code != 0 {
                        fault = Some(Stop::DriveFault { axis, code: inputs.error_code });
                    } else if self.last_intent == Intent::Drive
                        && was == Some(DriveState::OperationEnabled)
                        && now != Some(DriveState::OperationEnabled)
                    {
                        let state = now.map_or("an unknown state", DriveState::name);
                        fault = Some(Stop::LeftOperation { axis, state });
                    }
                }
            }
        }
        let mut outcome = None;
        if let Some(releasing) = &mut self.releasing {
            // A release resets faults: what it walks through is judged at its end.
            releasing.cycles += 1;
            let timed_out = releasing.cycles >= RELEASE_CYCLES;
            let lost = matches!(fault, Some(Stop::FrameLost(_)));
            if !lost && self.back() {
                self.releasing = None;
                outcome = Some(Ok(()));
            } else if timed_out {
                self.releasing = None;
                let why = match &fault {
                    Some(lost @ Stop::FrameLost(_)) => lost.describe(),
                    _ => self.not_back(),
                };
                self.latch(Stop::NotReleased(why.clone()));
                outcome = Some(Err(why));
            }
        } else if let Some(fault) = fault {
            self.latch(fault);
        }
        (self.observed(), outcome)
    }

    /// Every axis back after a release: in OP, no error, switched on or enabled.
    fn back(&self) -> bool {
        self.inputs.iter().zip(&self.in_op).all(|(inputs, op)| {
            *op && inputs.error_code == 0
                && matches!(
                    inputs.state(),
                    Some(DriveState::SwitchedOn | DriveState::OperationEnabled)
                )
        })
    }

    /// The axes that are not back, in words.
    fn not_back(&self) -> String {
        let mut out = Vec::new();
        for (axis, (inputs, op)) in self.inputs.iter().zip(&self.in_op).enumerate() {
            let state = inputs.state().map_or("unknown", DriveState::name);
            if !op {
                out.push(format!("axis {axis} ({}): its SubDevice is not in OP", AXES[axis]));
            } else if inputs.error_code != 0 {
                out.push(format!(
                    "axis {axis} ({}): {state}, error {:#06x} ({})",
                    AXES[axis],
                    inputs.error_code,
                    error_code::describe(inputs.error_code)
                ));
            } else if !matches!(
                inputs.state(),
                Some(DriveState::SwitchedOn | DriveState::OperationEnabled)
            ) {
                out.push(format!("axis {axis} ({}): {state}", AXES[axis]));
            }
        }
        if out.is_empty() { "the drives did not come back".to_owned() } else { out.join("; ") }
    }

    fn observed(&self) -> Observed {
        let mut observed = Observed::default();
        for (j, (inputs, scale)) in self.inputs.iter().zip(&self.scales).enumerate().take(JOINTS) {
            observed.q[j] = scale.position(inputs.position);
            observed.qd[j] = scale.velocity(inputs.velocity);
            observed.tau[j] = scale.effort(inputs.torque);
        }
        let driving = self.stop.is_none()
            && matches!(self.command, Some((_, CommandMode::Torque)))
            && self.inputs.iter().all(|i| i.state() == Some(DriveState::OperationEnabled));
        if !driving {
            observed.flags |= drive_flags::BRAKED;
        }
        // Lateness, not a fault of the machine: no command in time, or a frame not answered in
        // time (a segment answers within microseconds, so a frame that stays away is the
        // host's stall or a cable; a cable that stays cut fails the release that follows).
        // The cell counts such a stop against the host's budget, not the face's.
        if matches!(self.stop, Some(Stop::CommandTimeout { .. } | Stop::FrameLost(_))) {
            observed.flags |= drive_flags::WATCHDOG_TRIPPED;
        }
        if self.inputs.iter().zip(&self.safe_torque_off).any(|(i, sto)| i.error_code == *sto) {
            observed.flags |= drive_flags::SAFE_TORQUE_OFF | drive_flags::BRAKED;
        }
        if self.saturated || self.inputs.iter().any(|i| i.statusword & status::INTERNAL_LIMIT != 0)
        {
            observed.flags |= drive_flags::SATURATED;
        }
        observed
    }

    /// The next exchange's outputs, per axis.
    pub fn outputs(&mut self) -> Vec<Outputs> {
        self.cycles_since_command += 1;
        if self.stop.is_none()
            && self.command.is_some()
            && self.cycles_since_command > self.timeout_cycles
        {
            self.latch(Stop::CommandTimeout { ms: self.timeout_ms });
        }
        let intent = match (&self.stop, self.command) {
            (Some(stop), _) if stop.is_fault() => Intent::QuickStop,
            (Some(_), _) => Intent::Hold,
            (None, Some((_, CommandMode::Torque))) => Intent::Drive,
            (None, _) => Intent::Hold,
        };
        let reset = self.releasing.is_some();
        self.saturated = false;
        let mut outputs = Vec::with_capacity(self.inputs.len());
        for axis in 0..self.inputs.len() {
            let state = self.inputs[axis].state();
            let word = controlword(state, intent, reset, self.last_words[axis]);
            let mut target_torque = 0i16;
            if intent == Intent::Drive
                && state == Some(DriveState::OperationEnabled)
                && let Some((tau, _)) = self.command
            {
                let wanted = self.scales[axis].per_mille(tau.get(axis).copied().unwrap_or(0.0));
                let limit = self.max_torque[axis];
                target_torque = wanted.clamp(-limit, limit);
                self.saturated |= target_torque != wanted;
            }
            self.last_words[axis] = word;
            outputs.push(Outputs { controlword: word, target_torque });
        }
        self.last_intent = intent;
        outputs
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cia402::{Command, transition};

    fn config() -> EthercatConfig {
        EthercatConfig { interface: "test0".into(), ..EthercatConfig::default() }
    }

    /// Four drives that answer the controlwords as the emulated ones do, one transition per
    /// exchange.
    struct Drives {
        states: Vec<DriveState>,
        error: Vec<u16>,
        last: Vec<u16>,
        torque: Vec<i16>,
        in_op: Vec<bool>,
    }

    impl Drives {
        fn new(state: DriveState) -> Self {
            Self {
                states: vec![state; 4],
                error: vec![0; 4],
                last: vec![0; 4],
                torque: vec![0; 4],
                in_op: vec![true; 4],
            }
        }

        fn exchange(&mut self, outputs: &[Outputs]) -> Exchanged {
            for (i, out) in outputs.iter().enumerate() {
                let word = out.controlword;
                let edge = word & 0x80 != 0 && self.last[i] & 0x80 == 0;
                self.states[i] = match self.states[i] {
                    DriveState::Fault if edge => {
                        self.error[i] = 0;
                        transition(DriveState::Fault, Command::FaultReset)
                    }
                    DriveState::QuickStopActive => DriveState::SwitchOnDisabled,
                    s => Command::from_controlword(word).map_or(s, |c| transition(s, c)),
                };
                self.last[i] = word;
                self.torque[i] = if self.states[i] == DriveState::OperationEnabled {
                    out.target_torque
                } else {
                    0
                };
            }
            let inputs = (0..4)
                .map(|i| Inputs {
                    statusword: self.states[i].statusword_bits(),
                    position: 1000 * i as i32,
                    velocity: 0,
                    torque: self.torque[i],
                    error_code: self.error[i],
                })
                .collect();
            Exchanged { wkc: 12, inputs, in_op: self.in_op.clone(), reference_time_ns: None }
        }

        fn fault(&mut self, axis: usize, code: u16) {
            self.states[axis] = DriveState::Fault;
            self.error[axis] = code;
        }
    }

    fn torque(tau: [f64; 4]) -> JointCommand {
        JointCommand { tau, mode: CommandMode::Torque.code(), ..JointCommand::default() }
    }

    /// Runs `n` cycles with `command` (if any) before each: the last observation and the
    /// release outcomes seen.
    fn run(
        cycle: &mut Cycle,
        drives: &mut Drives,
        command: Option<JointCommand>,
        n: usize,
    ) -> (Observed, Vec<Result<(), String>>) {
        let mut outcomes = Vec::new();
        let mut last = Observed::default();
        for _ in 0..n {
            if let Some(c) = &command {
                cycle.command(c);
            }
            let outputs = cycle.outputs();
            let ex = drives.exchange(&outputs);
            let (observed, outcome) = cycle.observe(Ok(&ex), 12);
            outcomes.extend(outcome);
            last = observed;
        }
        (last, outcomes)
    }

    #[test]
    fn faulted_drives_are_released_to_switched_on_and_a_torque_command_drives_them() {
        let mut cycle = Cycle::new(&config());
        let mut drives = Drives::new(DriveState::Fault);
        drives.error = vec![error_code::COMMUNICATION_LOST; 4];
        let (held, _) = run(&mut cycle, &mut drives, None, 3);
        assert_ne!(held.flags & drive_flags::BRAKED, 0, "held until released");
        assert_eq!(drives.states, vec![DriveState::Fault; 4], "no reset before the release");
        cycle.release();
        let (_, outcomes) = run(&mut cycle, &mut drives, None, 6);
        assert_eq!(outcomes, vec![Ok(())]);
        assert_eq!(drives.states, vec![DriveState::SwitchedOn; 4]);
        let command = torque([40.0, -40.0, 0.0, 0.0]);
        let (driving, _) = run(&mut cycle, &mut drives, Some(command), 2);
        assert_eq!(drives.states, vec![DriveState::OperationEnabled; 4]);
        assert_eq!(driving.flags & drive_flags::BRAKED, 0, "{:#x}", driving.flags);
        // 400 N is 1000 per mille: 40 N is 100.
        assert_eq!(&drives.torque[..2], &[100, -100]);
        assert!((driving.tau[0] - 40.0).abs() < 1e-9, "{:?}", driving.tau);
        assert!((driving.q[1] - 1000.0 / config().axes[1].scale.counts_per_unit).abs() < 1e-12);
    }

    #[test]
    fn a_missing_command_a_drive_fault_and_a_lost_frame_each_quick_stop_until_released() {
        let mut cycle = Cycle::new(&config());
        let mut drives = Drives::new(DriveState::SwitchOnDisabled);
        cycle.release();
        let command = torque([0.0; 4]);
        run(&mut cycle, &mut drives, Some(command), 5);
        assert_eq!(drives.states, vec![DriveState::OperationEnabled; 4]);

        // The command stops: the last one's cycle and two more are within the 3 ms.
        let (observed, _) = run(&mut cycle, &mut drives, None, 2);
        assert_eq!(cycle.stop(), None);
        assert_eq!(observed.flags & drive_flags::WATCHDOG_TRIPPED, 0);
        let (observed, _) = run(&mut cycle, &mut drives, None, 1);
        assert_eq!(cycle.stop(), Some(&Stop::CommandTimeout { ms: 3 }));
        assert_ne!(observed.flags & drive_flags::WATCHDOG_TRIPPED, 0);
        assert_eq!(drives.states, vec![DriveState::QuickStopActive; 4], "quick stop at once");
        run(&mut cycle, &mut drives, None, 1);
        assert_eq!(drives.states, vec![DriveState::SwitchOnDisabled; 4], "then off");
        // Commands alone do not end it; a release does.
        run(&mut cycle, &mut drives, Some(command), 3);
        assert_eq!(drives.states, vec![DriveState::SwitchOnDisabled; 4]);
        cycle.release();
        run(&mut cycle, &mut drives, Some(command), 5);
        assert_eq!(drives.states, vec![DriveState::OperationEnabled; 4]);

        // An over-current on θ1: named with its axis and code, stopped within two cycles.
        drives.fault(2, error_code::OVER_CURRENT);
        let (observed, _) = run(&mut cycle, &mut drives, Some(command), 2);
        let text = cycle.fault().unwrap();
        assert!(text.contains("axis 2 (θ1)") && text.contains("0x2310"), "{text}");
        assert_ne!(observed.flags & drive_flags::BRAKED, 0);
        assert!(
            drives.states.iter().all(|s| *s != DriveState::OperationEnabled),
            "{:?}",
            drives.states
        );
        cycle.release();
        let (_, outcomes) = run(&mut cycle, &mut drives, Some(command), 6);
        assert_eq!(outcomes, vec![Ok(())]);

        // A lost frame: counted, a quick stop at the next exchange.
        let (_, outcome) = cycle.observe(Err("timeout"), 12);
        assert_eq!(outcome, None);
        assert_eq!((cycle.counts.lost_frames, cycle.counts.wkc_errors), (1, 1));
        let outputs = cycle.outputs();
        assert!(outputs.iter().all(|o| o.controlword == Command::QuickStop.controlword()));
        assert!(cycle.fault().unwrap().contains("lost"));
    }

    #[test]
    fn a_wrong_working_counter_and_a_drive_out_of_op_stop_and_a_release_that_fails_names_the_axis()
    {
        let mut cycle = Cycle::new(&config());
        let mut drives = Drives::new(DriveState::SwitchOnDisabled);
        cycle.release();
        let command = torque([0.0; 4]);
        run(&mut cycle, &mut drives, Some(command), 5);
        let mut ex = drives.exchange(&cycle.outputs());
        ex.wkc = 9;
        cycle.observe(Ok(&ex), 12);
        assert_eq!(cycle.stop(), Some(&Stop::WorkingCounter { got: 9, expected: 12 }));
        assert_eq!(cycle.counts.wkc_errors, 1);

        // Safe torque off on every drive: the release cannot bring them back.
        for axis in 0..4 {
            drives.fault(axis, error_code::SAFE_TORQUE_OFF);
        }
        drives.in_op[3] = false;
        cycle.release();
        let mut outcomes = Vec::new();
        for _ in 0..RELEASE_CYCLES {
            let outputs = cycle.outputs();
            let ex = drives.exchange(&outputs);
            for axis in 0..3 {
                // The safety circuit keeps cutting the torque.
                drives.fault(axis, error_code::SAFE_TORQUE_OFF);
            }
            let (observed, outcome) = cycle.observe(Ok(&ex), 12);
            assert_ne!(observed.flags & drive_flags::BRAKED, 0);
            outcomes.extend(outcome);
        }
        assert_eq!(outcomes.len(), 1, "{outcomes:?}");
        let why = outcomes[0].clone().unwrap_err();
        assert!(why.contains("axis 3 (θ2): its SubDevice is not in OP"), "{why}");
        assert!(cycle.fault().unwrap().contains("not released"));
    }
}
