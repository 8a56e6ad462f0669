//! How the job works the machine's own devices (`[machine]`): the gripper at the dock, the back
//! plate and the belt, and how long it waits for each (CELL.md §8).

use serde::Deserialize;

/// The job's limits and set-points for the gripper, the back plate and the belt. Each limit is
/// cell time: in lockstep the simulator's clock, in realtime the wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct MachineConfig {
    /// The gripper reports closed (on a part) or open within this, ms (its cylinder travels in
    /// 150 ms).
    pub gripper_timeout_ms: u64,
    /// The back plate reports extended within this, ms (its cylinder travels in 150 ms).
    pub back_plate_timeout_ms: u64,
    /// The belt runs at speed within this of its start, ms (the converter ramps 0 → 50 Hz in
    /// 2 s).
    pub belt_start_timeout_ms: u64,
    /// The belt's set-point, Hz (50 Hz: the belt's rated 10 m/s).
    pub belt_speed_hz: f64,
    /// A part on the dock and cycle start pressed within this, s: the operator's (or the
    /// feeder's) time to load the next part.
    pub part_timeout_s: f64,
    /// Stop the belt between two objects (else it runs from the first contact to the end of
    /// the batch).
    pub stop_belt_between_objects: bool,
}

impl Default for MachineConfig {
    fn default() -> Self {
        Self {
            gripper_timeout_ms: 1000,
            back_plate_timeout_ms: 1000,
            belt_start_timeout_ms: 5000,
            belt_speed_hz: 50.0,
            part_timeout_s: 60.0,
            stop_belt_between_objects: false,
        }
    }
}

impl MachineConfig {
    /// Checks every value; the key and what is allowed when one is out of range.
    pub fn check(&self) -> Result<(), (String, String)> {
        for (key, ms) in [
            ("machine.gripper-timeout-ms", self.gripper_timeout_ms),
            ("machine.back-plate-timeout-ms", self.back_plate_timeout_ms),
            ("machine.belt-start-timeout-ms", self.belt_start_timeout_ms),
        ] {
            if !(1..=600_000).contains(&ms) {
                return Err((key.to_owned(), format!("{ms}: give 1 to 600000 ms")));
            }
        }
        if !(self.part_timeout_s.is_finite() && self.part_timeout_s > 0.0) {
            return Err((
                "machine.part-timeout-s".to_owned(),
                format!("{}: give a positive number of seconds", self.part_timeout_s),
            ));
        }
        if !(self.belt_speed_hz.is_finite() && self.belt_speed_hz > 0.0) {
            return Err((
                "machine.belt-speed-hz".to_owned(),
                format!("{}: give a positive frequency", self.belt_speed_hz),
            ));
        }
        Ok(())
    }
}
