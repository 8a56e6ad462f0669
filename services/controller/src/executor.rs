//! The controller's phases around the law: executing one segment at a time (free motion,
//! approach until first contact, the contact phase, retract), holding between segments, and
//! the safe stop. No ports: the process feeds it one tick at a time (the stop flags are the
//! wire's).
//!
//! Switching is bump-free: a free-motion segment that starts away from its first waypoint
//! (the robot pressed 1–2 mm into the belt when a retract begins) carries that offset and lets
//! it fade linearly over the segment; the contact phase starts at the task position where it
//! begins; the filtered force error starts at zero in every phase.

use nalgebra::{Point3, Vector3, Vector4};
use sandcell_cell::{CellGeometry, JOINTS};
use serde::{Deserialize, Serialize};

use crate::kinematics::joint_forces;
use crate::law::{AdaptiveImpedance, ImpedanceError, LawParams, Setpoint};

/// One waypoint of a joint trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Time from the segment's start, s.
    pub t_s: f64,
    /// Positions.
    pub q: [f64; JOINTS],
    /// Velocities.
    pub qd: [f64; JOINTS],
    /// Accelerations.
    pub qdd: [f64; JOINTS],
}

/// What a segment does.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Free motion along the waypoints (transitions, retracts).
    Free,
    /// Free motion towards the belt, ending at first contact.
    Approach,
    /// The contact phase.
    Sand,
}

/// The contact phase of a sanding segment.
#[derive(Debug, Clone, PartialEq)]
pub struct ContactSpec {
    /// f_d along the contact normal, N.
    pub force_n: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Feed (time s, advance of x_d into the belt m), increasing in time.
    pub feed: Vec<(f64, f64)>,
}

impl ContactSpec {
    /// The feed at `t_s` (piecewise linear, held after the last point).
    pub fn feed_at(&self, t_s: f64) -> f64 {
        let Some(i) = self.feed.iter().rposition(|p| p.0 <= t_s) else {
            return self.feed.first().map_or(0.0, |p| p.1);
        };
        match self.feed.get(i + 1) {
            Some(&(t1, f1)) => {
                let (t0, f0) = self.feed[i];
                f0 + (f1 - f0) * (t_s - t0) / (t1 - t0)
            }
            None => self.feed[i].1,
        }
    }
}

/// A segment to execute.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// Its id.
    pub id: u64,
    /// What it does.
    pub kind: Kind,
    /// The point of the object the task coordinates follow (O): the face centre for sanding.
    pub reference: Point3<f64>,
    /// The waypoints (free motion and approach).
    pub waypoints: Vec<Waypoint>,
    /// The contact phase (sand).
    pub contact: Option<ContactSpec>,
}

/// Settings around the law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct ExecutorParams {
    /// The law.
    pub law: LawParams,
    /// A contact force above this stops the robot, N.
    pub force_limit_n: f64,
    /// First contact: the force along the normal beyond this, N.
    pub contact_threshold_n: f64,
    /// A wrench older than this (cell time) stops the robot, ns.
    pub stale_ns: u64,
    /// How far an approach continues past its last waypoint looking for contact, m.
    pub approach_overrun_m: f64,
    /// Speed of that search, m/s.
    pub approach_speed_m_s: f64,
}

impl Default for ExecutorParams {
    fn default() -> Self {
        Self {
            law: LawParams::default(),
            force_limit_n: 80.0,
            contact_threshold_n: 2.0,
            stale_ns: sandcell_ipc::clock::limits::STATE_STALE_NS,
            approach_overrun_m: 0.01,
            approach_speed_m_s: 0.01,
        }
    }
}

/// Why the robot was stopped: the wire's safety flags.
pub use sandcell_ipc::msg::safety_flags as stop;

/// The phase, as reported.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// No segment: holding.
    Hold,
    /// Free motion or approach.
    FreeMotion,
    /// In contact.
    Contact,
    /// Safe stop.
    SafeStop,
}

/// How a segment ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ending {
    /// Executed to its end (an approach: first contact).
    Completed,
    /// An approach found no contact within the overrun.
    NoContact,
    /// A safe stop (flags).
    SafeStopped(u32),
    /// A hold request.
    Held,
}

/// The report of a finished segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Report {
    /// The segment.
    pub id: u64,
    /// How it ended.
    pub ending: Ending,
    /// Cell time it ran, s.
    pub duration_s: f64,
    /// Mean contact force during the contact phase, N.
    pub force_mean_n: f64,
    /// Its standard deviation, N.
    pub force_std_n: f64,
    /// RMS of f_e − f_d, N.
    pub force_rms_error_n: f64,
}

/// One tick's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inputs {
    /// Cell time of the joint state, ns.
    pub cell_time_ns: u64,
    /// Joint positions.
    pub q: [f64; JOINTS],
    /// Joint velocities.
    pub qd: [f64; JOINTS],
    /// The drives report that they are braked.
    pub braked: bool,
    /// The drives report that the safety circuit cut their torque (safe torque off).
    pub torque_off: bool,
    /// The drives report that their command watchdog tripped (no command in time).
    pub watchdog: bool,
    /// The newest wrench: force and torque in the tool frame, and its cell time (ns); `None`
    /// before the first.
    pub wrench: Option<([f64; 3], [f64; 3], u64)>,
    /// The newest wrench's sensor reported a fault or saturation (its reading cannot be
    /// trusted).
    pub sensor_fault: bool,
}

/// What to send this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// Joint torques; `None`: brake.
    pub torque: Option<[f64; JOINTS]>,
    /// The phase.
    pub phase: Phase,
    /// Stop flags (in a safe stop).
    pub flags: u32,
    /// z_q (zeros when braking).
    pub z_q: [f64; JOINTS],
    /// The task force along the normal, N.
    pub force_n: f64,
    /// f_d along the normal, N (0 in free motion).
    pub force_setpoint_n: f64,
    /// Task position along the normal, m.
    pub task_m: f64,
    /// Its set-point, m.
    pub task_setpoint_m: f64,
    /// The segment running (0 for none).
    pub segment: u64,
}

/// A request the executor cannot take.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refused {
    /// In a safe stop.
    #[error("the controller is in a safe stop (flags {0:#x}): reset it once the cause is gone")]
    SafeStopped(u32),
    /// Another segment runs.
    #[error("segment {0} is still running: hold it or wait for its end")]
    Busy(u64),
    /// The segment has nothing to execute.
    #[error("segment {0} has no waypoints")]
    Empty(u64),
    /// A sand segment without contact settings.
    #[error("sand segment {0} has no contact set-points")]
    NoContact(u64),
}

struct Running {
    segment: Segment,
    started_ns: Option<u64>,
    /// Joint offset of the robot from the first waypoint, fading over the segment.
    offset: Vector4<f64>,
    /// Contact phase: task position where it began.
    origin: Option<Vector4<f64>>,
    forces: Vec<f64>,
}

/// The executor.
pub struct Executor {
    geometry: CellGeometry,
    params: ExecutorParams,
    law: AdaptiveImpedance,
    running: Option<Running>,
    hold: Option<Vector4<f64>>,
    stopped: u32,
    last_time_ns: Option<u64>,
}

impl std::fmt::Debug for Executor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Executor")
            .field("segment", &self.running.as_ref().map(|r| r.segment.id))
            .field("stopped", &self.stopped)
            .finish()
    }
}

fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

impl Executor {
    /// An executor for the cell `geometry`.
    pub fn new(geometry: &CellGeometry, params: &ExecutorParams) -> Result<Self, ImpedanceError> {
        Ok(Self {
            geometry: geometry.clone(),
            params: params.clone(),
            law: AdaptiveImpedance::new(&params.law, geometry)?,
            running: None,
            hold: None,
            stopped: 0,
            last_time_ns: None,
        })
    }

    /// Starts `segment` at the next tick.
    pub fn execute(&mut self, segment: Segment) -> Result<(), Refused> {
        if self.stopped != 0 {
            return Err(Refused::SafeStopped(self.stopped));
        }
        if let Some(r) = &self.running {
            return Err(Refused::Busy(r.segment.id));
        }
        match segment.kind {
            Kind::Sand if segment.contact.is_none() => return Err(Refused::NoContact(segment.id)),
            Kind::Free | Kind::Approach if segment.waypoints.is_empty() => {
                return Err(Refused::Empty(segment.id));
            }
            _ => {}
        }
        self.law.set_reference_point(segment.reference);
        self.law.reset_force_filter();
        self.running = Some(Running {
            segment,
            started_ns: None,
            offset: Vector4::zeros(),
            origin: None,
            forces: Vec::new(),
        });
        Ok(())
    }

    /// Ends the running segment and holds where the robot is.
    pub fn hold(&mut self) -> Option<Report> {
        let running = self.running.take()?;
        self.hold = None;
        let now = self.last_time_ns.unwrap_or(0);
        Some(Self::report(&running, Ending::Held, now))
    }

    /// Clears a safe stop; the robot holds where it is.
    pub fn reset(&mut self) {
        self.stopped = 0;
        self.hold = None;
        self.law.reset_force_filter();
    }

    /// The stop flags (0 when running).
    pub fn stopped(&self) -> u32 {
        self.stopped
    }

    fn report(running: &Running, ending: Ending, now_ns: u64) -> Report {
        let n = running.forces.len().max(1) as f64;
        let mean = running.forces.iter().sum::<f64>() / n;
        let var = running.forces.iter().map(|f| (f - mean).powi(2)).sum::<f64>() / n;
        let target = running.segment.contact.as_ref().map_or(0.0, |c| c.force_n);
        let rms = (running.forces.iter().map(|f| (f - target).powi(2)).sum::<f64>() / n).sqrt();
        let started = running.started_ns.unwrap_or(now_ns);
        Report {
            id: running.segment.id,
            ending,
            duration_s: now_ns.saturating_sub(started) as f64 * 1e-9,
            force_mean_n: if running.forces.is_empty() { 0.0 } else { mean },
            force_std_n: if running.forces.is_empty() { 0.0 } else { var.max(0.0).sqrt() },
            force_rms_error_n: if running.forces.is_empty() { 0.0 } else { rms },
        }
    }

    /// A safe stop with `flags`: brake from now on; the running segment ends.
    fn safe_stop(&mut self, flags: u32, now_ns: u64) -> (Command, Option<Report>) {
        self.stopped |= flags;
        let report = self
            .running
            .take()
            .map(|r| Self::report(&r, Ending::SafeStopped(self.stopped), now_ns));
        (self.braking(), report)
    }

    fn braking(&self) -> Command {
        Command {
            torque: None,
            phase: Phase::SafeStop,
            flags: self.stopped,
            z_q: [0.0; JOINTS],
            force_n: 0.0,
            force_setpoint_n: 0.0,
            task_m: 0.0,
            task_setpoint_m: 0.0,
            segment: 0,
        }
    }

    /// No joint state arrived for the staleness limit: brake.
    pub fn joint_state_missing(&mut self, now_ns: u64) -> (Command, Option<Report>) {
        self.safe_stop(stop::STALE_JOINT_STATE, now_ns)
    }

    /// One tick of `dt_s`: the command to send and the report of a segment that ended.
    pub fn tick(&mut self, inputs: &Inputs, dt_s: f64) -> (Command, Option<Report>) {
        let now = inputs.cell_time_ns;
        self.last_time_ns = Some(now);
        if self.stopped != 0 {
            return (self.braking(), None);
        }
        // Safety first. Without torque the drives take no command: the controller stops
        // commanding torque at once, running a segment or holding.
        if inputs.torque_off {
            return self.safe_stop(stop::SAFE_TORQUE_OFF, now);
        }
        if inputs.braked && self.running.is_some() {
            let watchdog = if inputs.watchdog { stop::DRIVE_WATCHDOG } else { 0 };
            return self.safe_stop(stop::DRIVES_BRAKED | watchdog, now);
        }
        // Before the first wrench (the sensor starts after the drives) an idle robot holds
        // without contact forces; a segment needs the sensor.
        let (force, torque, wrench_ns) = match inputs.wrench {
            Some(wrench) => wrench,
            None if self.running.is_none() => ([0.0; 3], [0.0; 3], now),
            None => return self.safe_stop(stop::STALE_WRENCH, now),
        };
        if !(finite(&inputs.q) && finite(&inputs.qd) && finite(&force) && finite(&torque)) {
            return self.safe_stop(stop::NON_FINITE, now);
        }
        if now.saturating_sub(wrench_ns) > self.params.stale_ns {
            return self.safe_stop(stop::STALE_WRENCH, now);
        }
        if inputs.sensor_fault && self.running.is_some() {
            return self.safe_stop(stop::SENSOR_FAULT, now);
        }
        if Vector3::from(force).norm() > self.params.force_limit_n {
            return self.safe_stop(stop::FORCE_LIMIT, now);
        }
        let limits = &self.geometry.limits;
        let tolerance = [1e-3, 1e-3, 1e-2, 1e-2];
        if (0..JOINTS).any(|j| {
            inputs.q[j] < limits.min[j] - tolerance[j] || inputs.q[j] > limits.max[j] + tolerance[j]
        }) {
            return self.safe_stop(stop::JOINT_LIMIT, now);
        }
        let q = Vector4::from(inputs.q);
        let qd = Vector4::from(inputs.qd);
        let tau_e = joint_forces(&self.geometry, &q, &Vector3::from(force), &Vector3::from(torque));
        let x_now = self.law.map().task(&q);
        // The force along the contact normal: the first task axis is world x, and J⁻ᵀ maps
        // τ_e to the same x component whatever the reference point (J's first column is x̂).
        let normal_force = tau_e[0];

        let mut report = None;
        let (setpoint, phase) = match self.running.as_mut() {
            None => {
                let hold = *self.hold.get_or_insert(x_now);
                (Setpoint::hold(hold), Phase::Hold)
            }
            Some(running) => {
                let started = *running.started_ns.get_or_insert(now);
                let t = now.saturating_sub(started) as f64 * 1e-9;
                match running.segment.kind {
                    Kind::Free | Kind::Approach => {
                        let waypoints = &running.segment.waypoints;
                        let duration = waypoints.last().map_or(0.0, |w| w.t_s);
                        if t == 0.0 {
                            running.offset = q - Vector4::from(waypoints[0].q);
                        }
                        let contact = running.segment.kind == Kind::Approach
                            && normal_force < -self.params.contact_threshold_n;
                        let mut setpoint =
                            free_setpoint(&self.law, waypoints, running.offset, t, duration);
                        if running.segment.kind == Kind::Approach && t > duration {
                            // Past the planned contact: creep on along the normal.
                            let creep = (t - duration) * self.params.approach_speed_m_s;
                            setpoint.x[0] += creep;
                            setpoint.xd[0] = self.params.approach_speed_m_s;
                            if creep > self.params.approach_overrun_m {
                                report = Some(Self::report(running, Ending::NoContact, now));
                            }
                        }
                        let free_done = running.segment.kind == Kind::Free && t > duration;
                        if contact || free_done {
                            report = Some(Self::report(running, Ending::Completed, now));
                        }
                        (setpoint, Phase::FreeMotion)
                    }
                    Kind::Sand => {
                        let contact = running.segment.contact.clone().unwrap_or(ContactSpec {
                            force_n: 0.0,
                            duration_s: 0.0,
                            feed: Vec::new(),
                        });
                        let origin = *running.origin.get_or_insert(x_now);
                        let mut x = origin;
                        x[0] += contact.feed_at(t);
                        running.forces.push(normal_force);
                        if t >= contact.duration_s {
                            report = Some(Self::report(running, Ending::Completed, now));
                        }
                        let setpoint = Setpoint {
                            force: Vector4::new(contact.force_n, 0.0, 0.0, 0.0),
                            force_axes: Vector4::new(1.0, 0.0, 0.0, 0.0),
                            ..Setpoint::hold(x)
                        };
                        (setpoint, Phase::Contact)
                    }
                }
            }
        };
        self.law.set_learning(phase != Phase::Hold);
        let out = self.law.step(&q, &qd, &tau_e, &setpoint, dt_s);
        let effort = Vector4::from(limits.effort);
        let u = out.u.zip_map(&effort, |u, e| u.clamp(-e, e));
        if !finite(u.as_slice()) || !finite(out.z_q.as_slice()) {
            return self.safe_stop(stop::NON_FINITE, now);
        }
        let segment = self.running.as_ref().map_or(0, |r| r.segment.id);
        if report.is_some() {
            // The segment ended: hold where the robot is, force control off.
            self.running = None;
            self.hold = None;
            self.law.reset_force_filter();
        }
        let command = Command {
            torque: Some(u.into()),
            phase,
            flags: 0,
            z_q: out.z_q.into(),
            force_n: out.force[0],
            force_setpoint_n: setpoint.force[0] * setpoint.force_axes[0],
            task_m: out.x[0],
            task_setpoint_m: setpoint.x[0],
            segment,
        };
        (command, report)
    }
}

/// The set-point of free motion at `t`: the waypoint (the list is sampled evenly), with the
/// start offset fading linearly to zero at the end.
fn free_setpoint(
    law: &AdaptiveImpedance,
    waypoints: &[Waypoint],
    offset: Vector4<f64>,
    t: f64,
    duration: f64,
) -> Setpoint {
    let period = if waypoints.len() > 1 { waypoints[1].t_s - waypoints[0].t_s } else { 1.0 };
    let index = if period > 0.0 { (t / period).round() as usize } else { 0 };
    let w = waypoints[index.min(waypoints.len() - 1)];
    let (fade, fade_rate) = if duration > 0.0 && t < duration {
        (1.0 - t / duration, -1.0 / duration)
    } else {
        (0.0, 0.0)
    };
    let q = Vector4::from(w.q) + offset * fade;
    let qd = Vector4::from(w.qd) + offset * fade_rate;
    let (x, xd, xdd) = law.map().motion(&q, &qd, &Vector4::from(w.qdd));
    Setpoint { x, xd, xdd, ..Setpoint::hold(x) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_feed_is_piecewise_linear_and_held_after_its_last_point() {
        let c = ContactSpec {
            force_n: -25.0,
            duration_s: 45.0,
            feed: vec![(0.0, 0.0), (15.0, 0.5e-3), (30.0, 1.0e-3)],
        };
        assert!((c.feed_at(7.5) - 0.25e-3).abs() < 1e-15);
        assert!((c.feed_at(40.0) - 1.0e-3).abs() < 1e-15);
        assert_eq!(c.feed_at(0.0), 0.0);
    }

    fn inputs(q: [f64; 4], t_ns: u64, force: [f64; 3]) -> Inputs {
        Inputs {
            cell_time_ns: t_ns,
            q,
            qd: [0.0; 4],
            braked: false,
            torque_off: false,
            watchdog: false,
            wrench: Some((force, [0.0; 3], t_ns)),
            sensor_fault: false,
        }
    }

    #[test]
    fn a_sensor_fault_stops_a_segment_but_not_a_hold() {
        let g = CellGeometry::default();
        let mut exec = Executor::new(&g, &ExecutorParams::default()).unwrap();
        let q = [0.2, 0.0, 0.0, 0.0];
        let faulty = |t_ns| Inputs { sensor_fault: true, ..inputs(q, t_ns, [0.0; 3]) };
        let (hold, _) = exec.tick(&faulty(1_000_000), 1e-3);
        assert!(hold.torque.is_some() && hold.phase == Phase::Hold, "holding needs no force");
        let segment = Segment {
            id: 1,
            kind: Kind::Free,
            reference: Point3::origin(),
            waypoints: vec![Waypoint { t_s: 0.0, q, qd: [0.0; 4], qdd: [0.0; 4] }],
            contact: None,
        };
        exec.execute(segment).unwrap();
        let (command, report) = exec.tick(&faulty(2_000_000), 1e-3);
        assert_eq!((command.torque, command.flags), (None, stop::SENSOR_FAULT));
        assert!(matches!(report.map(|r| r.ending), Some(Ending::SafeStopped(_))));
    }

    #[test]
    fn without_a_wrench_an_idle_robot_holds_but_a_segment_stops() {
        let g = CellGeometry::default();
        let mut exec = Executor::new(&g, &ExecutorParams::default()).unwrap();
        let q = [0.2, 0.0, 0.0, 0.0];
        let no_wrench = Inputs { wrench: None, ..inputs(q, 1_000_000, [0.0; 3]) };
        let (command, _) = exec.tick(&no_wrench, 1e-3);
        assert!(command.torque.is_some() && command.phase == Phase::Hold);
        let waypoints = vec![Waypoint { t_s: 0.0, q, qd: [0.0; 4], qdd: [0.0; 4] }];
        let segment = Segment {
            id: 1,
            kind: Kind::Free,
            reference: Point3::origin(),
            waypoints,
            contact: None,
        };
        exec.execute(segment).unwrap();
        let (command, report) = exec.tick(&Inputs { cell_time_ns: 2_000_000, ..no_wrench }, 1e-3);
        assert_eq!((command.torque, command.flags), (None, stop::STALE_WRENCH));
        assert!(matches!(report.map(|r| r.ending), Some(Ending::SafeStopped(_))));
    }

    #[test]
    fn bad_inputs_stop_the_robot_with_the_reason_and_nothing_non_finite_is_sent() {
        let g = CellGeometry::default();
        let params = ExecutorParams::default();
        let q = [0.2, 0.0, 0.0, 0.0];
        let cases: [(Inputs, u32); 5] = [
            (inputs(q, 10_000_000, [-90.0, 0.0, 0.0]), stop::FORCE_LIMIT),
            // Safe torque off stops a hold too.
            (
                Inputs { braked: true, torque_off: true, ..inputs(q, 10_000_000, [0.0; 3]) },
                stop::SAFE_TORQUE_OFF,
            ),
            (inputs([f64::NAN, 0.0, 0.0, 0.0], 10_000_000, [0.0; 3]), stop::NON_FINITE),
            (inputs([0.9, 0.0, 0.0, 0.0], 10_000_000, [0.0; 3]), stop::JOINT_LIMIT),
            (
                Inputs {
                    wrench: Some(([0.0; 3], [0.0; 3], 6_000_000)),
                    ..inputs(q, 10_000_000, [0.0; 3])
                },
                stop::STALE_WRENCH,
            ),
        ];
        for (input, flag) in cases {
            let mut exec = Executor::new(&g, &params).unwrap();
            let (ok, _) = exec.tick(&inputs(q, 9_000_000, [0.0; 3]), 1e-3);
            assert!(ok.torque.is_some());
            let (command, _) = exec.tick(&input, 1e-3);
            assert_eq!(command.torque, None, "brake for {flag:#x}");
            assert_eq!((command.phase, command.flags), (Phase::SafeStop, flag));
            // Stays stopped, refuses segments, until reset.
            let (again, _) = exec.tick(&inputs(q, 11_000_000, [0.0; 3]), 1e-3);
            assert_eq!(again.torque, None);
            let segment = Segment {
                id: 1,
                kind: Kind::Free,
                reference: Point3::origin(),
                waypoints: vec![Waypoint { t_s: 0.0, q, qd: [0.0; 4], qdd: [0.0; 4] }],
                contact: None,
            };
            assert!(
                matches!(exec.execute(segment.clone()), Err(Refused::SafeStopped(f)) if f == flag)
            );
            exec.reset();
            assert!(exec.execute(segment).is_ok());
        }
    }
}
