//! What the simulator's EtherCAT segment is (the `[ethercat]` table of its config): the
//! interface it answers on, distributed clocks, and one drive per axis in line order.

use serde::{Deserialize, Serialize};

use super::drive::DriveSpec;
use super::sii::Identity;
use crate::cia402::AxisScale;

/// The vendor id the emulated drives report (the emulator's own; a real drive reports its
/// maker's ETG vendor id).
pub const EMULATED_VENDOR: u32 = 0x0000_0ABC;
/// Their product code.
pub const EMULATED_PRODUCT: u32 = 0x5343_0402;

/// The emulated segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct SegmentConfig {
    /// The network interface the drives answer on; empty: the robot is served over iceoryx2.
    pub interface: String,
    /// Whether the drives offer distributed clocks.
    pub distributed_clocks: bool,
    /// One drive per axis, in line order (x, y, θ1, θ2).
    pub drives: Vec<DriveSpec>,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self { interface: String::new(), distributed_clocks: true, drives: cell_axes() }
    }
}

impl SegmentConfig {
    /// Checks what a file may get wrong: four drives, positive scales.
    pub fn validate(&self) -> Result<(), String> {
        if self.drives.len() != 4 {
            return Err(format!(
                "ethercat.drives has {} entries: the robot has 4 axes (x, y, θ1, θ2), one drive each",
                self.drives.len()
            ));
        }
        for (i, drive) in self.drives.iter().enumerate() {
            let s = drive.scale;
            let positive = [s.counts_per_unit, s.rated_torque_nm, s.effort_per_motor_torque];
            if positive.iter().any(|v| !v.is_finite() || *v <= 0.0) {
                return Err(format!(
                    "ethercat.drives[{i}].scale: counts-per-unit, rated-torque-nm and \
                     effort-per-motor-torque must be positive"
                ));
            }
        }
        Ok(())
    }
}

/// The cell's four axes as servo drives: x and y on ball screws of 10 mm lead (628.3 N per
/// N·m), θ1 and θ2 through 50:1 gears; 20-bit motor encoders; rated torques that make the
/// torque limit (0x6072, 1000 ‰) the joint's effort limit of CELL.md: 400 N, 400 N, 40 N·m,
/// 10 N·m.
pub fn cell_axes() -> Vec<DriveSpec> {
    let counts_per_rev = f64::from(1u32 << 20);
    let screw = 2.0 * std::f64::consts::PI / 0.010;
    let gear = 50.0;
    let axis = |serial: u32, limit: f64, per_motor: f64, counts_per_unit: f64| DriveSpec {
        identity: Identity {
            vendor: EMULATED_VENDOR,
            product: EMULATED_PRODUCT,
            revision: 1,
            serial,
        },
        alias: 0,
        name: "sandcell servo drive".to_owned(),
        scale: AxisScale {
            counts_per_unit,
            rated_torque_nm: limit / per_motor,
            effort_per_motor_torque: per_motor,
        },
        max_torque_per_mille: 1000,
    };
    let linear = counts_per_rev / 0.010;
    let rotary = counts_per_rev * gear / (2.0 * std::f64::consts::PI);
    vec![
        axis(1, 400.0, screw, linear),
        axis(2, 400.0, screw, linear),
        axis(3, 40.0, gear, rotary),
        axis(4, 10.0, gear, rotary),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_cell_axes_limit_at_the_joints_effort_limits_and_a_file_is_checked() {
        let axes = cell_axes();
        let limits: Vec<f64> = axes.iter().map(|d| d.scale.effort(1000)).collect();
        for (got, want) in limits.iter().zip([400.0, 400.0, 40.0, 10.0]) {
            assert!((got - want).abs() < 1e-9, "{limits:?}");
        }
        let mut config = SegmentConfig::default();
        assert_eq!(config.validate(), Ok(()));
        let text = toml::to_string(&config).unwrap();
        assert_eq!(toml::from_str::<SegmentConfig>(&text).unwrap(), config);
        config.drives.pop();
        assert!(config.validate().unwrap_err().contains("4 axes"));
    }
}
