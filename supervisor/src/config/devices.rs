//! The devices of a cell and the backend that serves each (`[devices.*]`).

use std::path::PathBuf;

use serde::Deserialize;

/// The devices of the cell.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Devices {
    /// The robot drives and the fixture.
    pub robot: DeviceConfig,
    /// The force/torque sensor.
    pub sensor: DeviceConfig,
    /// The scanner.
    pub scanner: DeviceConfig,
}

impl Devices {
    /// The devices with their config keys.
    pub fn all(&self) -> [(&'static str, &DeviceConfig); 3] {
        [("robot", &self.robot), ("sensor", &self.sensor), ("scanner", &self.scanner)]
    }
}

/// One device: which backend serves it, and the settings of its hardware backends (the one in
/// use, and any a run-time swap may switch to).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DeviceConfig {
    /// `sim` (the simulator, served by the service whose role is `sim`), `netft` (sensor),
    /// `files` (scanner).
    pub backend: Backend,
    /// The sensor's Net F/T driver settings (`NetFtConfig`'s keys; its defaults if not given).
    #[serde(default)]
    pub netft: Option<toml::Table>,
    /// The scanner's files backend settings: `folder`, the scan folder to replay.
    #[serde(default)]
    pub files: Option<toml::Table>,
}

/// A device's checked settings.
#[derive(Debug, Clone, PartialEq)]
pub enum DeviceSettings {
    /// Served by the simulator.
    Sim,
    /// The Net F/T driver's config, as TOML.
    Netft(String),
    /// The scan folder.
    Files(PathBuf),
}

/// What serves a device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// The simulator.
    Sim,
    /// An ATI Net F/T sensor over UDP.
    Netft,
    /// Scans replayed from PCD/PLY files.
    Files,
}

impl Backend {
    /// The name in the config.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Netft => "netft",
            Self::Files => "files",
        }
    }

    /// The builtin service (and role) that serves a device by this backend.
    pub fn driver(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Netft => "netft",
            Self::Files => "scanner-files",
        }
    }

    /// The backend of this name.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Sim, Self::Netft, Self::Files].into_iter().find(|b| b.name() == name)
    }
}
