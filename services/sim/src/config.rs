//! The simulator's configuration: one TOML file, every key documented, unknown keys refused.

use std::path::{Path, PathBuf};

use sandcell_cell::CellGeometry;
use sandcell_ipc::runtime::{ClockMode, RealtimeConfig};
use serde::{Deserialize, Serialize};

use sandcell_ethercat::emulator::SegmentConfig;

use crate::devices::{ConverterParams, CylinderParams, DeviceParams, FeederParams};
use crate::dynamics::RobotParams;
use crate::scanner::ScannerParams;

/// Material removal (Preston's law).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct WearParams {
    /// Preston coefficient K_p, 1/Pa: coat removed per second = K_p · pressure · sliding speed.
    /// The default clears the box's top face (77 cm²) at 25 N in about 31 s.
    pub preston_per_pa: f64,
    /// Edge length of the coat cells, m.
    pub cell_m: f64,
}

impl Default for WearParams {
    fn default() -> Self {
        Self { preston_per_pa: 2.0e-10, cell_m: 0.005 }
    }
}

/// The simulated force/torque sensor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct SensorParams {
    /// Force noise σ per axis, N.
    pub force_noise_n: f64,
    /// Torque noise σ per axis, N·m.
    pub torque_noise_n_m: f64,
    /// Offset of the raw reading before the first bias (gripper weight, drift), [N; 3] then
    /// [N·m; 3].
    pub raw_offset: [f64; 6],
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            force_noise_n: 0.2,
            torque_noise_n_m: 0.01,
            raw_offset: [0.8, -0.3, 6.5, 0.02, -0.05, 0.0],
        }
    }
}

/// The simulated servo drives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct DriveParams {
    /// No command for this long (cell time) brakes the drives, ms.
    pub watchdog_ms: u64,
    /// Integration sub-steps per 1 ms tick.
    pub substeps: u32,
    /// Position gains of the brake's hold [N/m, N/m, N·m/rad, N·m/rad].
    pub hold_kp: [f64; 4],
    /// Damping gains of the brake's hold [N·s/m, N·s/m, N·m·s/rad, N·m·s/rad].
    pub hold_kd: [f64; 4],
    /// Joint positions at power-on [m, m, rad, rad].
    pub start: [f64; 4],
}

impl Default for DriveParams {
    fn default() -> Self {
        Self {
            watchdog_ms: sandcell_ipc::clock::limits::DRIVE_WATCHDOG_NS / 1_000_000,
            substeps: 4,
            hold_kp: [2.0e5, 2.0e5, 4000.0, 1000.0],
            hold_kd: [4000.0, 4000.0, 19.0, 3.2],
            start: [0.0, 0.0, 0.0, 0.0],
        }
    }
}

/// The simulator's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct SimConfig {
    /// Seed of every random draw (noise, outliers): same seed, same run in lockstep mode.
    pub seed: u64,
    /// How time advances.
    pub clock: ClockMode,
    /// The object description (`.toml` half-spaces or `.ply` convex mesh).
    pub object: PathBuf,
    /// In lockstep mode: how long to wait (wall clock) for the command of a tick before the tick
    /// runs without it (and the watchdog counts it), ms; 0 waits as long as it takes, which keeps
    /// a run deterministic however loaded the machine is (the default).
    pub lockstep_wait_ms: u64,
    /// Real-time scheduling of the tick loop (realtime mode).
    pub realtime: RealtimeConfig,
    /// The cell's geometry.
    pub geometry: CellGeometry,
    /// Robot dynamics (unknown to the controller).
    pub robot: RobotParams,
    /// Drives.
    pub drive: DriveParams,
    /// Force/torque sensor.
    pub sensor: SensorParams,
    /// Scanner.
    pub scanner: ScannerParams,
    /// Material removal.
    pub wear: WearParams,
    /// The gripper's cylinder (travel time).
    pub gripper: CylinderParams,
    /// The back plate behind the belt.
    pub back_plate: BackPlateParams,
    /// The belt motor's frequency converter.
    pub converter: ConverterParams,
    /// The part feeder at the dock.
    pub feeder: FeederParams,
    /// The robot's drives as EtherCAT SubDevices on a network interface (`interface` empty:
    /// the robot is served over iceoryx2).
    pub ethercat: SegmentConfig,
    /// The force sensor also as a Net F/T box on UDP (`bind` empty: not), for the cell's Net
    /// F/T driver.
    pub netft: NetFtBoxConfig,
    /// The I/O module and the belt's converter also as Modbus TCP servers (`cell` empty:
    /// not), for the cell's Modbus driver.
    pub modbus: ModbusServersConfig,
}

/// The I/O module and the converter as Modbus TCP servers, laid out as a cell config's maps
/// say: the simulator stands for the devices that config drives over Modbus.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct ModbusServersConfig {
    /// The cell config whose `[devices.io.modbus]` and `[devices.belt.modbus]` maps are
    /// served, each at its `address` (a relative path is taken from this file's folder);
    /// empty: none.
    pub cell: PathBuf,
}

/// The simulated sensor as a Net F/T box: RDT on `bind`, its configuration page on
/// `http-port` of the same address, 1,000,000 counts per N and per N·m, the sensor frame the
/// tool frame.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct NetFtBoxConfig {
    /// The RDT address (`host:port`; the real box's port is 49152); empty: no box.
    pub bind: String,
    /// The web server's port (the real box's is 80; 0: any free port).
    pub http_port: u16,
}

impl NetFtBoxConfig {
    /// The RDT address, if the box is on.
    pub fn address(&self) -> Result<Option<std::net::SocketAddr>, String> {
        if self.bind.is_empty() {
            return Ok(None);
        }
        self.bind.parse().map(Some).map_err(|e| {
            format!("netft.bind = {:?}: {e}: give host:port, e.g. \"127.0.0.1:49152\"", self.bind)
        })
    }
}

/// The back plate behind the belt: a pneumatic cylinder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct BackPlateParams {
    /// Time for a full stroke, ms.
    pub travel_ms: u64,
    /// How far the retracted plate sits behind the belt, m: a face pressed against the
    /// unbacked belt meets no stiffness until it is this deep.
    pub stroke_m: f64,
}

impl Default for BackPlateParams {
    fn default() -> Self {
        Self { travel_ms: CylinderParams::default().travel_ms, stroke_m: 0.01 }
    }
}

impl SimConfig {
    /// The parameters of the machine's devices besides the robot.
    pub fn devices(&self) -> DeviceParams {
        DeviceParams {
            gripper: self.gripper.clone(),
            back_plate: CylinderParams { travel_ms: self.back_plate.travel_ms },
            back_plate_stroke_m: self.back_plate.stroke_m,
            converter: self.converter.clone(),
            feeder: self.feeder.clone(),
        }
    }
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            clock: ClockMode::Lockstep,
            object: PathBuf::from("objects/watch_box.toml"),
            lockstep_wait_ms: 0,
            realtime: RealtimeConfig::default(),
            geometry: CellGeometry::default(),
            robot: RobotParams::default(),
            drive: DriveParams::default(),
            sensor: SensorParams::default(),
            scanner: ScannerParams::default(),
            wear: WearParams::default(),
            gripper: CylinderParams::default(),
            back_plate: BackPlateParams::default(),
            converter: ConverterParams::default(),
            feeder: FeederParams::default(),
            ethercat: SegmentConfig::default(),
            netft: NetFtBoxConfig::default(),
            modbus: ModbusServersConfig::default(),
        }
    }
}

/// A configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("sim config {path}: cannot read it")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not valid, has unknown keys, or a value is out of range.
    #[error("sim config {path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong (key and allowed values).
        message: String,
    },
}

impl SimConfig {
    /// Reads and validates a configuration file; missing keys take their defaults.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        let mut config: Self = toml::from_str(&text)
            .map_err(|e| ConfigError::Invalid { path: path.to_owned(), message: e.to_string() })?;
        let cell = &config.modbus.cell;
        if !cell.as_os_str().is_empty() && cell.is_relative() {
            let folder = path.parent().unwrap_or(Path::new("."));
            config.modbus.cell = folder.join(cell);
        }
        config
            .validate()
            .map_err(|message| ConfigError::Invalid { path: path.to_owned(), message })?;
        Ok(config)
    }

    /// Checks ranges and consistency; the message names the key.
    pub fn validate(&self) -> Result<(), String> {
        self.geometry.validate().map_err(|e| e.to_string())?;
        let positive = |key: &str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(format!("{key} = {value}: give a positive number"))
            }
        };
        positive("wear.preston-per-pa", self.wear.preston_per_pa)?;
        positive("wear.cell-m", self.wear.cell_m)?;
        positive("robot.mass-x-kg", self.robot.mass_x_kg)?;
        positive("robot.mass-y-kg", self.robot.mass_y_kg)?;
        positive("robot.mass-stage-kg", self.robot.mass_stage_kg)?;
        positive("robot.mass-head-kg", self.robot.mass_head_kg)?;
        positive("robot.stage-inertia-kg-m2", self.robot.stage_inertia_kg_m2)?;
        let [ixx, iyy, izz, ixz] = self.robot.head_inertia_kg_m2;
        if !(ixx > 0.0 && iyy > 0.0 && izz > 0.0 && ixx * izz > ixz * ixz) {
            return Err(format!(
                "robot.head-inertia-kg-m2 = {:?}: the tensor must be positive definite",
                self.robot.head_inertia_kg_m2
            ));
        }
        if !(1..=64).contains(&self.drive.substeps) {
            return Err(format!("drive.substeps = {}: give 1..=64", self.drive.substeps));
        }
        self.ethercat.validate()?;
        self.netft.address()?;
        if self.drive.watchdog_ms == 0 {
            return Err("drive.watchdog-ms = 0: give at least 1".into());
        }
        for (key, ms) in [
            ("gripper.travel-ms", self.gripper.travel_ms),
            ("back-plate.travel-ms", self.back_plate.travel_ms),
            ("feeder.start-press-ms", self.feeder.start_press_ms),
        ] {
            if ms == 0 {
                return Err(format!("{key} = 0: give at least 1"));
            }
        }
        positive("back-plate.stroke-m", self.back_plate.stroke_m)?;
        let c = &self.converter;
        positive("converter.rated-hz", c.rated_hz)?;
        positive("converter.ramp-s", c.ramp_s)?;
        positive("converter.coast-s", c.coast_s)?;
        positive("converter.at-speed-band-hz", c.at_speed_band_hz)?;
        if !(c.max_hz.is_finite() && c.max_hz >= c.rated_hz) {
            return Err(format!(
                "converter.max-hz = {}: give at least converter.rated-hz ({})",
                c.max_hz, c.rated_hz
            ));
        }
        if !(0.0..0.5).contains(&self.scanner.outlier_fraction) {
            return Err(format!(
                "scanner.outlier-fraction = {}: give 0..0.5",
                self.scanner.outlier_fraction
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        let error = toml::from_str::<SimConfig>("[wear]\npreston = 1").unwrap_err().to_string();
        assert!(error.contains("preston"), "{error}");
        let config: SimConfig = toml::from_str("[drive]\nsubsteps = 0").unwrap();
        assert!(config.validate().unwrap_err().contains("drive.substeps"));
        let config: SimConfig = toml::from_str("[gripper]\ntravel-ms = 0").unwrap();
        assert!(config.validate().unwrap_err().contains("gripper.travel-ms"));
        let config: SimConfig = toml::from_str("[converter]\nramp-s = -1.0").unwrap();
        assert!(config.validate().unwrap_err().contains("converter.ramp-s"));
        let config: SimConfig = toml::from_str("[converter]\nmax-hz = 40.0").unwrap();
        assert!(config.validate().unwrap_err().contains("converter.max-hz"));
        let config: SimConfig = toml::from_str("clock = \"lockstep\"\nseed = 7").unwrap();
        assert_eq!(config.seed, 7);
        assert!(config.validate().is_ok());
        assert!(
            toml::from_str::<SimConfig>("clock = \"sometimes\"")
                .unwrap_err()
                .to_string()
                .contains("sometimes")
        );
    }
}
