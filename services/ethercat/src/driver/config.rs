//! The EtherCAT driver's configuration (`sandcell service ethercat --config FILE`, or the
//! `[devices.robot.settings]` of a cell config): the interface, the cycle, and one axis per
//! drive with the identity it must have and the units it speaks.

use serde::{Deserialize, Serialize};

use crate::cia402::AxisScale;
use crate::emulator::config::cell_axes;
use crate::emulator::sii::Identity;

/// Where the drives are and what they are.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct EthercatConfig {
    /// The network interface of the EtherCAT segment (a port of its own: the driver sends raw
    /// frames on it).
    pub interface: String,
    /// The process-data cycle, µs (the drives' cyclic synchronous torque mode runs at 1 kHz).
    pub cycle_us: u64,
    /// Whether the drives' distributed clocks are synchronised at start.
    pub distributed_clocks: bool,
    /// No joint command for this long stops the drives (quick stop, brake), ms.
    pub command_timeout_ms: u64,
    /// The drives' sync manager watchdog: no process data for this long turns their torque
    /// off, ms.
    pub sm_watchdog_ms: u64,
    /// A frame not back within this is lost (a cut cable, a segment that stopped), ms: two
    /// cycles, so that a loss stops the drives within two cycles. In lockstep at least 500:
    /// there a slow simulator is not a lost frame.
    pub frame_timeout_ms: u64,
    /// How long the start-up waits for the segment to answer (drives that power up after the
    /// cell PC), ms.
    pub start_timeout_ms: u64,
    /// One axis per drive, in joint order (x, y, θ1, θ2).
    pub axes: Vec<AxisConfig>,
}

/// One axis: which SubDevice drives it and how its units relate to the joint's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct AxisConfig {
    /// Its SubDevice by position on the line (0: next to the MainDevice).
    #[serde(default)]
    pub position: Option<u16>,
    /// Or by its configured station alias.
    #[serde(default)]
    pub alias: Option<u16>,
    /// The identity it must report: vendor, product, revision (serial: any; 0 here).
    pub identity: Identity,
    /// Its units.
    pub scale: AxisScale,
    /// Its torque limit (written to 0x6072), per mille of the rated torque.
    pub max_torque_per_mille: u16,
    /// The error code (0x603F) its drive reports when its safe torque off input is open: a
    /// maker's own code (0xFF10 is the emulated drives'). The joint state then says safe
    /// torque off, which the cell treats as the emergency stop it is.
    #[serde(default = "default_safe_torque_off_code")]
    pub safe_torque_off_code: u16,
}

fn default_safe_torque_off_code() -> u16 {
    crate::cia402::error_code::SAFE_TORQUE_OFF
}

impl Default for EthercatConfig {
    fn default() -> Self {
        let axes = cell_axes()
            .into_iter()
            .enumerate()
            .map(|(i, drive)| AxisConfig {
                position: Some(i as u16),
                alias: None,
                identity: Identity { serial: 0, ..drive.identity },
                scale: drive.scale,
                max_torque_per_mille: drive.max_torque_per_mille,
                safe_torque_off_code: default_safe_torque_off_code(),
            })
            .collect();
        Self {
            interface: String::new(),
            cycle_us: 1000,
            distributed_clocks: true,
            command_timeout_ms: 3,
            sm_watchdog_ms: 10,
            frame_timeout_ms: 2,
            start_timeout_ms: 10_000,
            axes,
        }
    }
}

/// An EtherCAT config cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// It cannot be read.
    #[error("cannot read the EtherCAT config {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// It is not a valid EtherCAT config.
    #[error("the EtherCAT config {path} is invalid: {message}")]
    Invalid {
        /// The file (or the cell config's key).
        path: String,
        /// What is wrong.
        message: String,
    },
}

impl EthercatConfig {
    /// Reads and checks a config file (defaults for every key not given).
    pub fn load(path: &std::path::Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks a config; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let config: Self = toml::from_str(text)
            .map_err(|e| ConfigError::Invalid { path: origin.into(), message: e.to_string() })?;
        config
            .validate()
            .map_err(|message| ConfigError::Invalid { path: origin.into(), message })?;
        Ok(config)
    }

    /// Checks what a file may get wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.interface.is_empty() {
            return Err("interface is empty: name the EtherCAT port (`ip link`)".to_owned());
        }
        if self.axes.len() != 4 {
            return Err(format!(
                "axes has {} entries: the robot has 4 (x, y, θ1, θ2), one drive each",
                self.axes.len()
            ));
        }
        if !(125..=10_000).contains(&self.cycle_us) {
            return Err(format!("cycle-us = {}: give 125..=10000", self.cycle_us));
        }
        if self.command_timeout_ms == 0 || self.sm_watchdog_ms == 0 || self.frame_timeout_ms == 0 {
            return Err(
                "command-timeout-ms, sm-watchdog-ms and frame-timeout-ms must be at least 1"
                    .to_owned(),
            );
        }
        for (i, axis) in self.axes.iter().enumerate() {
            match (axis.position, axis.alias) {
                (Some(_), None) | (None, Some(_)) => {}
                _ => {
                    return Err(format!(
                        "axes[{i}]: give its SubDevice by position or by alias (exactly one)"
                    ));
                }
            }
            let s = axis.scale;
            if [s.counts_per_unit, s.rated_torque_nm, s.effort_per_motor_torque]
                .iter()
                .any(|v| !v.is_finite() || *v <= 0.0)
            {
                return Err(format!(
                    "axes[{i}].scale: counts-per-unit, rated-torque-nm and effort-per-motor-torque \
                     must be positive"
                ));
            }
            if axis.max_torque_per_mille == 0 {
                return Err(format!("axes[{i}].max-torque-per-mille = 0: the axis could not move"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_matches_the_simulators_drives_and_a_file_is_checked() {
        let mut config = EthercatConfig { interface: "eth1".into(), ..EthercatConfig::default() };
        assert_eq!(config.validate(), Ok(()));
        for (axis, drive) in config.axes.iter().zip(cell_axes()) {
            assert_eq!((axis.scale, axis.identity.product), (drive.scale, drive.identity.product));
        }
        let text = toml::to_string(&config).unwrap();
        assert_eq!(toml::from_str::<EthercatConfig>(&text).unwrap(), config);
        config.axes[2].alias = Some(7);
        assert!(config.validate().unwrap_err().contains("axes[2]"));
        config.axes[2].position = None;
        assert_eq!(config.validate(), Ok(()));
        assert!(EthercatConfig::default().validate().unwrap_err().contains("interface"));
    }
}
