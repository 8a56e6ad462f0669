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
    /// The digital I/O module (gripper, back plate, safety circuit, operator panel); the
    /// simulator's if not given.
    #[serde(default = "DeviceConfig::sim")]
    pub io: DeviceConfig,
    /// The belt motor's frequency converter; the simulator's if not given.
    #[serde(default = "DeviceConfig::sim")]
    pub belt: DeviceConfig,
}

impl Devices {
    /// The devices with their config keys.
    pub fn all(&self) -> [(&'static str, &DeviceConfig); 5] {
        [
            ("robot", &self.robot),
            ("sensor", &self.sensor),
            ("scanner", &self.scanner),
            ("io", &self.io),
            ("belt", &self.belt),
        ]
    }
}

/// One device: which backend serves it, and the settings of its hardware backends (the one in
/// use, and any a run-time swap may switch to).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct DeviceConfig {
    /// `sim` (the simulator, served by the service whose role is `sim`), `ethercat` (robot),
    /// `netft` (sensor), `files` or `ros2` (scanner), `modbus` (io, belt).
    pub backend: Backend,
    /// The robot's EtherCAT driver settings (`EthercatConfig`'s keys: the interface, the
    /// cycle, the axes; its defaults for every key not given).
    #[serde(default)]
    pub ethercat: Option<toml::Table>,
    /// The sensor's Net F/T driver settings (`NetFtConfig`'s keys; its defaults if not given).
    #[serde(default)]
    pub netft: Option<toml::Table>,
    /// The scanner's files backend settings: `folder`, the scan folder to replay.
    #[serde(default)]
    pub files: Option<toml::Table>,
    /// The I/O module's or the converter's Modbus TCP endpoint and register map (the keys of
    /// `sandcell_modbus::config::IoMap` or `BeltMap`).
    #[serde(default)]
    pub modbus: Option<toml::Table>,
    /// The scanner's ROS 2 backend settings: the driver's `PointCloud2` topic, the Zenoh
    /// endpoints, the settle time (the keys of `sandcell_gateway::scanner::Ros2ScannerConfig`).
    #[serde(default)]
    pub ros2: Option<toml::Table>,
}

impl DeviceConfig {
    /// A device served by the simulator, with no hardware settings.
    pub fn sim() -> Self {
        Self {
            backend: Backend::Sim,
            ethercat: None,
            netft: None,
            files: None,
            modbus: None,
            ros2: None,
        }
    }
}

/// A device's checked settings.
#[derive(Debug, Clone, PartialEq)]
pub enum DeviceSettings {
    /// Served by the simulator.
    Sim,
    /// The EtherCAT driver's config, as TOML.
    Ethercat(String),
    /// The Net F/T driver's config, as TOML.
    Netft(String),
    /// The scan folder.
    Files(PathBuf),
    /// The device's Modbus map, as TOML.
    Modbus(String),
    /// The ROS 2 scanner's settings, as TOML.
    Ros2(String),
}

/// What serves a device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Backend {
    /// The simulator.
    Sim,
    /// Servo drives over EtherCAT (CiA 402, cyclic synchronous torque).
    Ethercat,
    /// An ATI Net F/T sensor over UDP.
    Netft,
    /// Scans replayed from PCD/PLY files.
    Files,
    /// The I/O module or the belt's converter over Modbus TCP.
    Modbus,
    /// Captures from a ROS 2 `PointCloud2` topic (rmw_zenoh).
    Ros2,
}

impl Backend {
    /// The name in the config.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Ethercat => "ethercat",
            Self::Netft => "netft",
            Self::Files => "files",
            Self::Modbus => "modbus",
            Self::Ros2 => "ros2",
        }
    }

    /// The builtin service (and role) that serves a device by this backend.
    pub fn driver(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Ethercat => "ethercat",
            Self::Netft => "netft",
            Self::Files => "scanner-files",
            Self::Modbus => "modbus",
            Self::Ros2 => "scanner-ros2",
        }
    }

    /// The backend of this name.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Sim, Self::Ethercat, Self::Netft, Self::Files, Self::Modbus, Self::Ros2]
            .into_iter()
            .find(|b| b.name() == name)
    }
}
