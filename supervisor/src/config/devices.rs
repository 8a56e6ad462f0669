//! The devices of a cell and the backend that serves each (`[devices.*]`).

use std::path::PathBuf;

use sandcell_ipc::msg::{IoInput, IoOutput};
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
    /// `netft` (sensor), `files` (scanner).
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
    /// The I/O module's input channels in order: channel k carries the input named k-th
    /// (`gripper_closed`, …, as `sandcell/io/state` names them; `""` for a spare channel).
    /// Every input on exactly one channel; [`IoInput`]'s order if not given.
    #[serde(default)]
    pub inputs: Option<Vec<String>>,
    /// The I/O module's output channels in order, likewise ([`IoOutput`]'s order if not given).
    #[serde(default)]
    pub outputs: Option<Vec<String>>,
}

impl DeviceConfig {
    /// A device served by the simulator, with no hardware settings.
    pub fn sim() -> Self {
        Self {
            backend: Backend::Sim,
            ethercat: None,
            netft: None,
            files: None,
            inputs: None,
            outputs: None,
        }
    }

    /// The I/O module's channel of every input and output (the config's, or the signals'
    /// order), or what is wrong, naming the key.
    pub fn io_channels(&self, key: &str) -> Result<IoChannels, (String, String)> {
        let inputs = channels(
            &format!("{key}.inputs"),
            self.inputs.as_deref(),
            IoInput::ALL.iter().map(|i| i.name()),
        )?;
        let outputs = channels(
            &format!("{key}.outputs"),
            self.outputs.as_deref(),
            IoOutput::ALL.iter().map(|o| o.name()),
        )?;
        Ok(IoChannels { inputs, outputs })
    }
}

/// Which channel of the I/O module carries each signal, in the signals' code order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IoChannels {
    /// The channel of each [`IoInput`], by its code.
    pub inputs: Vec<usize>,
    /// The channel of each [`IoOutput`], by its code.
    pub outputs: Vec<usize>,
}

/// The channel of each of `signals` in `named` (channel k named k-th), refused naming the key:
/// an unknown name, a name given twice, a signal on no channel.
fn channels<'a>(
    key: &str,
    named: Option<&[String]>,
    signals: impl Iterator<Item = &'a str> + Clone,
) -> Result<Vec<usize>, (String, String)> {
    let Some(named) = named else {
        return Ok((0..signals.count()).collect());
    };
    let known: Vec<&str> = signals.clone().collect();
    let mut channel_of: Vec<Option<usize>> = vec![None; known.len()];
    for (channel, name) in named.iter().enumerate() {
        if name.is_empty() {
            continue;
        }
        let Some(signal) = known.iter().position(|k| k == name) else {
            return Err((
                format!("{key}[{channel}]"),
                format!(
                    "{name:?} is not a signal of the I/O module: use one of {}",
                    known.join(", ")
                ),
            ));
        };
        if let Some(first) = channel_of[signal] {
            return Err((
                key.to_owned(),
                format!(
                    "{name} is named twice, on channels {first} and {channel}: give each signal one channel"
                ),
            ));
        }
        channel_of[signal] = Some(channel);
    }
    known
        .iter()
        .zip(&channel_of)
        .map(|(name, channel)| {
            channel.ok_or_else(|| {
                (
                    key.to_owned(),
                    format!("{name} is on no channel: add it (\"\" marks a spare channel)"),
                )
            })
        })
        .collect()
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
}

impl Backend {
    /// The name in the config.
    pub fn name(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Ethercat => "ethercat",
            Self::Netft => "netft",
            Self::Files => "files",
        }
    }

    /// The builtin service (and role) that serves a device by this backend.
    pub fn driver(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::Ethercat => "ethercat",
            Self::Netft => "netft",
            Self::Files => "scanner-files",
        }
    }

    /// The backend of this name.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::Sim, Self::Ethercat, Self::Netft, Self::Files].into_iter().find(|b| b.name() == name)
    }
}
