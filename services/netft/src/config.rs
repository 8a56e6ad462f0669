//! The Net F/T driver's configuration (`sandcell service netft --config FILE`, or the
//! `[devices.sensor.settings]` of a cell config).

use std::net::SocketAddr;
use std::path::Path;

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Where the driver finds the sensor and how it turns counts into a wrench in the tool frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct NetFtConfig {
    /// The Net F/T's address and RDT port (the box ships as 192.168.1.1).
    pub address: SocketAddr,
    /// The local address to receive on (port 0: any free port).
    pub bind: SocketAddr,
    /// Counts per newton of the sensor's calibration. Not given: read from the box
    /// (`netftapi2.xml`, converted from the units it is configured for). Given: it overrides the
    /// box's, and a difference is reported.
    pub counts_per_force: Option<f64>,
    /// Counts per newton-metre; as `counts_per_force`.
    pub counts_per_torque: Option<f64>,
    /// The box's web server port, where it serves its configuration.
    pub http_port: u16,
    /// The sensor's mounting, from the sensor frame S to the tool frame T.
    pub tool: ToolTransform,
    /// No record for this long means the sensor is silent, ms.
    pub silence_ms: f64,
    /// While silent, a new start request this often, ms (a sensor that rebooted streams again
    /// only when asked).
    pub restart_interval_ms: u64,
    /// Records averaged for a bias (tare).
    pub bias_samples: u32,
    /// Measuring range of the forces, N; a component at or beyond it sets the saturated flag
    /// (0: not checked).
    pub force_range_n: f64,
    /// Measuring range of the torques, N·m (0: not checked).
    pub torque_range_nm: f64,
}

/// The sensor's mounting: T's axes from S's by roll, pitch, yaw (about x, then y, then z of S),
/// and where S's origin sits in T.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct ToolTransform {
    /// Rotation of S relative to T as roll, pitch, yaw, degrees.
    pub rotation_rpy_deg: [f64; 3],
    /// S's origin in T, m (the sensor sits between flange and gripper, below the object's
    /// origin, e.g. [0, 0, -0.08]).
    pub sensor_origin_m: [f64; 3],
}

impl Default for ToolTransform {
    fn default() -> Self {
        Self { rotation_rpy_deg: [0.0; 3], sensor_origin_m: [0.0; 3] }
    }
}

impl Default for NetFtConfig {
    fn default() -> Self {
        Self {
            address: SocketAddr::from(([192, 168, 1, 1], crate::rdt::DEFAULT_PORT)),
            bind: SocketAddr::from(([0, 0, 0, 0], 0)),
            counts_per_force: None,
            counts_per_torque: None,
            http_port: 80,
            tool: ToolTransform::default(),
            silence_ms: 3.0,
            restart_interval_ms: 100,
            bias_samples: 32,
            force_range_n: 0.0,
            torque_range_nm: 0.0,
        }
    }
}

/// A driver config could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read the Net F/T config: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not a valid config.
    #[error("{path}: {message}")]
    Invalid {
        /// The file (or `devices.sensor.settings`).
        path: String,
        /// What is wrong, with the key.
        message: String,
    },
}

impl NetFtConfig {
    /// Loads and checks a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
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

    /// Checks the values' ranges.
    pub fn validate(&self) -> Result<(), String> {
        for (key, value) in [
            ("counts-per-force", self.counts_per_force),
            ("counts-per-torque", self.counts_per_torque),
        ] {
            if let Some(value) = value
                && !(value.is_finite() && value > 0.0)
            {
                return Err(format!(
                    "{key} = {value} must be a positive number (counts per newton or \
                     newton-metre), or left out to read the calibration from the box"
                ));
            }
        }
        if self.http_port == 0 {
            return Err("http-port = 0: give the box's web server port (80)".into());
        }
        if !(self.silence_ms.is_finite() && (0.5..=1000.0).contains(&self.silence_ms)) {
            return Err(format!("silence-ms = {} must be within 0.5..=1000", self.silence_ms));
        }
        if !(10..=60_000).contains(&self.restart_interval_ms) {
            return Err(format!(
                "restart-interval-ms = {} must be within 10..=60000",
                self.restart_interval_ms
            ));
        }
        if !(1..=10_000).contains(&self.bias_samples) {
            return Err(format!("bias-samples = {} must be within 1..=10000", self.bias_samples));
        }
        for (key, value) in
            [("force-range-n", self.force_range_n), ("torque-range-nm", self.torque_range_nm)]
        {
            if !(value.is_finite() && value >= 0.0) {
                return Err(format!("{key} = {value} must be 0 (unchecked) or a positive range"));
            }
        }
        let finite = self.tool.rotation_rpy_deg.iter().chain(&self.tool.sensor_origin_m);
        if finite.into_iter().any(|v| !v.is_finite()) {
            return Err("tool.rotation-rpy-deg and tool.sensor-origin-m must be finite".into());
        }
        if self.address.port() == 0 {
            return Err(format!("address = \"{}\" needs the sensor's port (49152)", self.address));
        }
        Ok(())
    }
}

impl ToolTransform {
    /// The rotation taking vectors in S to T.
    pub fn rotation(&self) -> Rotation3<f64> {
        let [r, p, y] = self.rotation_rpy_deg.map(f64::to_radians);
        Rotation3::from_euler_angles(r, p, y)
    }

    /// S's origin in T.
    pub fn origin(&self) -> Vector3<f64> {
        Vector3::from(self.sensor_origin_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_are_named() {
        assert!(NetFtConfig::default().validate().is_ok());
        let cases = [
            ("counts-per-force = 0", "counts-per-force"),
            ("http-port = 0", "http-port"),
            ("silence-ms = 0.1", "silence-ms"),
            ("bias-samples = 0", "bias-samples"),
            ("address = \"127.0.0.1:0\"", "port"),
            ("colour = 3", "unknown field `colour`"),
            ("address = \"sensor\"", "address"),
        ];
        for (text, expected) in cases {
            let error = NetFtConfig::parse(text, "netft.toml").unwrap_err().to_string();
            assert!(error.contains("netft.toml") && error.contains(expected), "{text}: {error}");
        }
    }
}
