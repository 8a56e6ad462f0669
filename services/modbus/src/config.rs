//! The Modbus driver's configuration: each device's endpoint and register map.
//!
//! In a cell config they are `[devices.io.modbus]` and `[devices.belt.modbus]`; the supervisor
//! hands them to `sandcell service modbus --config FILE` as `[io]` and `[belt]`. The map is the
//! one thing to adapt to a machine: which discrete input carries which of the cell's inputs (and
//! whether its contact is normally closed), which coil drives which output, and which holding
//! registers are the converter's control word, set-point, status word, output frequency and
//! fault code. `cells/modbus.toml` is a documented example for a common bus coupler and a
//! converter in the ABB Drives profile.

use std::collections::BTreeMap;
use std::path::Path;

use sandcell_ipc::msg::{IoInput, IoOutput};
use serde::{Deserialize, Serialize};

/// The devices the driver serves; a device not given is served by another backend.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ModbusConfig {
    /// The I/O module (a bus coupler).
    #[serde(default)]
    pub io: Option<IoMap>,
    /// The belt motor's frequency converter.
    #[serde(default)]
    pub belt: Option<BeltMap>,
}

/// Where a device is and how often it is asked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint {
    /// `host:port` (Modbus TCP's port is 502).
    pub address: String,
    /// The unit identifier the device answers to (1 for most couplers and converters; 255 for
    /// some that ignore it).
    pub unit: u8,
    /// The poll period, ms.
    pub poll_ms: u64,
    /// How long an exchange may take before it counts as missed, ms.
    pub timeout_ms: u64,
    /// Missed polls in a row after which the device is reported lost.
    pub lost_after_polls: u32,
}

/// A discrete input of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct InputPoint {
    /// Its discrete-input address (function 2), 0-based.
    pub discrete_input: u16,
    /// True for a contact that reads 0 when the signal is on (a normally-closed contact).
    #[serde(default)]
    pub inverted: bool,
}

/// A digital output of the cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct OutputPoint {
    /// Its coil address (functions 5 and 15), 0-based.
    pub coil: u16,
    /// Where the module shows the output it drives (function 1), if not at `coil`: some
    /// couplers mirror their output image at an offset (0x0200 on WAGO's).
    #[serde(default)]
    pub read_back: Option<u16>,
    /// True for an output whose terminal is on when the coil is 0.
    #[serde(default)]
    pub inverted: bool,
}

impl OutputPoint {
    /// The coil read to confirm the output.
    pub fn read_back_coil(&self) -> u16 {
        self.read_back.unwrap_or(self.coil)
    }
}

/// The I/O module: its endpoint and which point is which signal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct IoMap {
    /// `host:port`.
    pub address: String,
    /// Unit identifier.
    #[serde(default = "default_unit")]
    pub unit: u8,
    /// Poll period, ms.
    #[serde(default = "default_poll_ms")]
    pub poll_ms: u64,
    /// Exchange timeout, ms.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// Missed polls in a row that make the device lost.
    #[serde(default = "default_lost_after")]
    pub lost_after_polls: u32,
    /// Every input of the cell by its name (`gripper_closed`, `estop_closed`, …).
    pub inputs: BTreeMap<String, InputPoint>,
    /// Every output of the cell by its name (`gripper_close`, `back_plate_extend`, …).
    pub outputs: BTreeMap<String, OutputPoint>,
}

/// The control word's values for each command (the converter's profile).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ControlWord {
    /// Holding register, 0-based.
    pub register: u16,
    /// The word that runs the motor.
    pub run: u16,
    /// The word that stops it.
    pub stop: u16,
    /// The word that resets a fault (written, then `stop`: converters reset on the edge).
    pub reset: u16,
}

/// A frequency held in a register, in counts of `scale-hz`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct FrequencyRegister {
    /// Holding register, 0-based.
    pub register: u16,
    /// Hertz per count (0.01: the register holds centihertz).
    pub scale_hz: f64,
}

/// The status word's bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StatusWord {
    /// Holding register, 0-based.
    pub register: u16,
    /// The bit set while the converter drives the motor.
    pub running_bit: u8,
    /// The bit set while the output frequency is at the set-point.
    pub at_speed_bit: u8,
    /// The bit set while the converter has tripped.
    pub fault_bit: u8,
}

/// A plain register.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Register {
    /// Holding register, 0-based.
    pub register: u16,
}

/// The belt's frequency converter: its endpoint and registers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct BeltMap {
    /// `host:port`.
    pub address: String,
    /// Unit identifier.
    #[serde(default = "default_unit")]
    pub unit: u8,
    /// Poll period, ms.
    #[serde(default = "default_poll_ms")]
    pub poll_ms: u64,
    /// Exchange timeout, ms.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// Missed polls in a row that make the device lost.
    #[serde(default = "default_lost_after")]
    pub lost_after_polls: u32,
    /// The highest set-point the driver writes, Hz.
    #[serde(default = "default_max_hz")]
    pub max_hz: f64,
    /// Run, stop, reset.
    pub control_word: ControlWord,
    /// The speed set-point (the converter's reference).
    pub setpoint: FrequencyRegister,
    /// Running, at speed, tripped.
    pub status_word: StatusWord,
    /// The output frequency now.
    pub frequency: FrequencyRegister,
    /// The converter's fault code (its own numbering; 0: none).
    pub fault_code: Register,
}

fn default_unit() -> u8 {
    1
}
fn default_poll_ms() -> u64 {
    10
}
fn default_timeout_ms() -> u64 {
    20
}
fn default_lost_after() -> u32 {
    3
}
fn default_max_hz() -> f64 {
    60.0
}

/// A driver config could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: cannot read the Modbus config: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The config is not valid.
    #[error("{origin}: {message}")]
    Invalid {
        /// The file, or the cell config's table.
        origin: String,
        /// What is wrong, with the key.
        message: String,
    },
}

impl ModbusConfig {
    /// Loads and checks a driver config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.display().to_string(), source })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks a driver config; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let invalid = |message: String| ConfigError::Invalid { origin: origin.into(), message };
        let config: Self = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        if let Some(io) = &config.io {
            io.check().map_err(|m| invalid(format!("io.{m}")))?;
        }
        if let Some(belt) = &config.belt {
            belt.check().map_err(|m| invalid(format!("belt.{m}")))?;
        }
        if config.io.is_none() && config.belt.is_none() {
            return Err(invalid("neither [io] nor [belt]: give the devices to drive".into()));
        }
        Ok(config)
    }
}

/// A device map's endpoint and its parsing, the same for both maps.
macro_rules! device_map {
    ($map:ty, $table:literal) => {
        impl $map {
            #[doc = concat!("Parses and checks one device's table (`", $table, "`); errors name `key`.")]
            pub fn parse(text: &str, key: &str) -> Result<Self, ConfigError> {
                let invalid = |message: String| ConfigError::Invalid { origin: key.into(), message };
                let map: Self = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
                map.check().map_err(invalid)?;
                Ok(map)
            }

            /// The endpoint.
            pub fn endpoint(&self) -> Endpoint {
                Endpoint {
                    address: self.address.clone(),
                    unit: self.unit,
                    poll_ms: self.poll_ms,
                    timeout_ms: self.timeout_ms,
                    lost_after_polls: self.lost_after_polls,
                }
            }
        }
    };
}

device_map!(IoMap, "[devices.io.modbus]");
device_map!(BeltMap, "[devices.belt.modbus]");

impl IoMap {
    /// Every input with its point, in the inputs' code order.
    pub fn input_points(&self) -> Vec<(IoInput, InputPoint)> {
        IoInput::ALL.iter().filter_map(|i| self.inputs.get(i.name()).map(|p| (*i, *p))).collect()
    }

    /// Every output with its point, in the outputs' code order.
    pub fn output_points(&self) -> Vec<(IoOutput, OutputPoint)> {
        IoOutput::ALL.iter().filter_map(|o| self.outputs.get(o.name()).map(|p| (*o, *p))).collect()
    }

    /// The map's mistakes, naming the key: a name that is no signal, a signal left out, two
    /// signals on one point.
    pub fn check(&self) -> Result<(), String> {
        check_endpoint(&self.endpoint())?;
        let inputs: Vec<&str> = IoInput::ALL.iter().map(|i| i.name()).collect();
        let outputs: Vec<&str> = IoOutput::ALL.iter().map(|o| o.name()).collect();
        for (table, names, given) in [
            ("inputs", &inputs, self.inputs.keys().collect::<Vec<_>>()),
            ("outputs", &outputs, self.outputs.keys().collect::<Vec<_>>()),
        ] {
            if let Some(unknown) = given.iter().find(|g| !names.contains(&g.as_str())) {
                return Err(format!(
                    "{table}.{unknown}: not a signal of the cell; the {table} are {}",
                    names.join(", ")
                ));
            }
            if let Some(missing) = names.iter().find(|n| !given.iter().any(|g| g == *n)) {
                return Err(format!(
                    "{table}: {missing} is not mapped: give it its point (every signal of the \
                     cell must be wired)"
                ));
            }
        }
        let mut seen: BTreeMap<u16, &str> = BTreeMap::new();
        for (input, point) in self.input_points() {
            if let Some(other) = seen.insert(point.discrete_input, input.name()) {
                return Err(format!(
                    "inputs.{}: discrete input {} is {other}'s already: give each input its own",
                    input.name(),
                    point.discrete_input
                ));
            }
        }
        let mut coils: BTreeMap<u16, &str> = BTreeMap::new();
        for (output, point) in self.output_points() {
            if let Some(other) = coils.insert(point.coil, output.name()) {
                return Err(format!(
                    "outputs.{}: coil {} is {other}'s already: give each output its own",
                    output.name(),
                    point.coil
                ));
            }
        }
        Ok(())
    }
}

impl BeltMap {
    /// The registers by their keys, in the map's order.
    pub fn registers(&self) -> [(&'static str, u16); 5] {
        [
            ("control-word", self.control_word.register),
            ("setpoint", self.setpoint.register),
            ("status-word", self.status_word.register),
            ("frequency", self.frequency.register),
            ("fault-code", self.fault_code.register),
        ]
    }

    /// The map's mistakes, naming the key.
    pub fn check(&self) -> Result<(), String> {
        check_endpoint(&self.endpoint())?;
        if !(self.max_hz.is_finite() && self.max_hz > 0.0) {
            return Err(format!("max-hz = {}: give the highest set-point in Hz", self.max_hz));
        }
        for (key, scale) in
            [("setpoint", self.setpoint.scale_hz), ("frequency", self.frequency.scale_hz)]
        {
            if !(scale.is_finite() && scale > 0.0) {
                return Err(format!(
                    "{key}.scale-hz = {scale}: give the hertz one count stands for (0.01 for a \
                     register in centihertz)"
                ));
            }
        }
        if self.max_hz / self.setpoint.scale_hz > f64::from(u16::MAX) {
            return Err(format!(
                "setpoint.scale-hz = {}: max-hz = {} would need {:.0} counts, more than a \
                 register holds (65535)",
                self.setpoint.scale_hz,
                self.max_hz,
                self.max_hz / self.setpoint.scale_hz
            ));
        }
        let status = &self.status_word;
        for (key, bit) in [
            ("running-bit", status.running_bit),
            ("at-speed-bit", status.at_speed_bit),
            ("fault-bit", status.fault_bit),
        ] {
            if bit > 15 {
                return Err(format!("status-word.{key} = {bit}: a register's bits are 0 to 15"));
            }
        }
        let words = &self.control_word;
        if words.run == words.stop || words.reset == words.stop || words.reset == words.run {
            return Err(format!(
                "control-word: run = {:#06x}, stop = {:#06x} and reset = {:#06x} must differ",
                words.run, words.stop, words.reset
            ));
        }
        let registers = self.registers();
        for (i, (key, register)) in registers.iter().enumerate() {
            if let Some((other, _)) = registers[..i].iter().find(|(_, r)| r == register) {
                return Err(format!(
                    "{key}.register = {register} is {other}'s already: give each its own"
                ));
            }
        }
        Ok(())
    }
}

fn check_endpoint(endpoint: &Endpoint) -> Result<(), String> {
    let port = endpoint.address.rsplit_once(':').map(|(host, port)| (host, port.parse::<u16>()));
    match port {
        Some((host, Ok(port))) if !host.is_empty() && port != 0 => {}
        _ => {
            return Err(format!(
                "address = {:?}: give host:port (Modbus TCP listens on port 502), for example \
                 \"192.168.1.10:502\"",
                endpoint.address
            ));
        }
    }
    if !(1..=10_000).contains(&endpoint.poll_ms) {
        return Err(format!("poll-ms = {}: give 1 to 10000", endpoint.poll_ms));
    }
    if !(1..=10_000).contains(&endpoint.timeout_ms) {
        return Err(format!("timeout-ms = {}: give 1 to 10000", endpoint.timeout_ms));
    }
    if !(1..=1000).contains(&endpoint.lost_after_polls) {
        return Err(format!("lost-after-polls = {}: give 1 to 1000", endpoint.lost_after_polls));
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The example cell's maps.
    pub(crate) fn example() -> ModbusConfig {
        let cell: toml::Table =
            toml::from_str(include_str!("../../../cells/modbus.toml")).expect("cells/modbus.toml");
        let devices = cell["devices"].as_table().unwrap();
        let table = |device: &str| toml::to_string(&devices[device]["modbus"]).unwrap();
        ModbusConfig {
            io: Some(IoMap::parse(&table("io"), "devices.io.modbus").unwrap()),
            belt: Some(BeltMap::parse(&table("belt"), "devices.belt.modbus").unwrap()),
        }
    }

    #[test]
    fn the_example_maps_are_valid_and_every_mistake_is_named() {
        let config = example();
        let io = config.io.unwrap();
        assert_eq!(io.input_points().len(), IoInput::ALL.len());
        assert_eq!(io.poll_ms, 10);
        let text = toml::to_string(&io).unwrap();
        let cases = [
            (text.replace("gripper_closed", "gripper_shut"), "inputs.gripper_shut: not a signal"),
            (text.replacen("[inputs.door_closed]", "[inputs.unused]", 1), "not a signal"),
            (text.replace(":1502\"", "\""), "give host:port"),
        ];
        for (text, expected) in cases {
            let error = IoMap::parse(&text, "devices.io.modbus").unwrap_err().to_string();
            assert!(error.contains("devices.io.modbus") && error.contains(expected), "{error}");
        }
        let mut twice = io.clone();
        twice.inputs.get_mut("door_closed").unwrap().discrete_input =
            twice.inputs["air_ok"].discrete_input;
        assert!(twice.check().unwrap_err().contains("air_ok's already"));
        let mut missing = io.clone();
        missing.outputs.remove("cycle_lamp");
        assert!(missing.check().unwrap_err().contains("cycle_lamp is not mapped"));

        let belt = config.belt.unwrap();
        let mut same = belt.clone();
        same.fault_code.register = same.status_word.register;
        assert!(same.check().unwrap_err().contains("status-word's already"), "{same:?}");
        let mut bit = belt.clone();
        bit.status_word.fault_bit = 16;
        assert!(bit.check().unwrap_err().contains("fault-bit"));
        let mut scale = belt.clone();
        scale.setpoint.scale_hz = 0.0001;
        assert!(scale.check().unwrap_err().contains("65535"));
        let none = ModbusConfig::parse("", "modbus.toml").unwrap_err().to_string();
        assert!(none.contains("neither"), "{none}");
    }
}
