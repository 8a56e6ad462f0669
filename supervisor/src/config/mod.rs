//! The cell config: one TOML file per cell (`cells/sim.toml` is the default).
//!
//! It names the domain, the clock, the processes to run and how to restart them, the devices and
//! the backend that serves each, the batch and the quality thresholds. Unknown keys and bad
//! values are refused with the key named and the values allowed; relative paths are taken from
//! the config file's folder. [`CellConfig::load`] also checks every file the config points at
//! (the simulator's object, the services' own configs), so `sandcell config check` finds what
//! `sandcell run` would trip on.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use sandcell_ipc::Domain;
use sandcell_ipc::runtime::ClockMode;
use serde::Deserialize;

mod devices;
mod digest;
mod machine;
mod record;
mod services;

pub use devices::{Backend, DeviceConfig, DeviceSettings, Devices};
pub use digest::{CellDigest, FileDigest};
pub use machine::MachineConfig;
pub use record::RecordConfig;
pub use services::{BUILTINS, REQUIRED_ROLES, RestartPolicy, ServiceConfig};

/// A cell config.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct CellConfig {
    /// The iceoryx2 domain (`$SANDCELL_DOMAIN` overrides it).
    #[serde(default = "default_domain")]
    pub domain: String,
    /// The iceoryx2 root directory (`$SANDCELL_IPC_ROOT` overrides it); iceoryx2's default if
    /// not given.
    #[serde(default)]
    pub ipc_root: Option<PathBuf>,
    /// `lockstep` (the simulator waits for every command; as fast as the machine allows) or
    /// `realtime` (1 kHz wall clock).
    #[serde(default)]
    pub clock: Clock,
    /// Where the journal and the services' logs go.
    #[serde(default = "default_state_dir")]
    pub state_dir: PathBuf,
    /// The batch.
    pub batch: BatchConfig,
    /// The pass thresholds of the inspection.
    #[serde(default)]
    pub quality: QualityConfig,
    /// The devices and their backends.
    pub devices: Devices,
    /// How the job works the gripper, the back plate and the belt.
    #[serde(default)]
    pub machine: MachineConfig,
    /// Recording every batch.
    #[serde(default)]
    pub record: RecordConfig,
    /// The processes of the cell, by name.
    pub services: BTreeMap<String, ServiceConfig>,
    /// The folder relative paths are taken from (the config file's).
    #[serde(skip)]
    pub base_dir: PathBuf,
}

fn default_domain() -> String {
    sandcell_ipc::domain::DEFAULT_DOMAIN.to_owned()
}

fn default_state_dir() -> PathBuf {
    PathBuf::from("state")
}

/// The clock mode of the cell.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Clock {
    /// The simulator steps when the controller has answered.
    #[default]
    Lockstep,
    /// 1 kHz wall clock.
    Realtime,
}

impl Clock {
    /// The runtime's clock mode.
    pub fn mode(self) -> ClockMode {
        match self {
            Self::Lockstep => ClockMode::Lockstep,
            Self::Realtime => ClockMode::Realtime,
        }
    }

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        self.mode().name()
    }
}

/// The batch to sand.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct BatchConfig {
    /// Number of objects.
    pub objects: u32,
    /// The object the simulator mounts (a half-space TOML or convex PLY file); needed when the
    /// robot's backend is `sim`.
    #[serde(default)]
    pub object_file: Option<PathBuf>,
    /// Safe stops per object whose only cause is the host (a joint command or state late or
    /// missing: the drives' watchdog, a stale state; see `sandcell probe rt`) that are
    /// recovered before the cell faults. They do not count towards the safe stops in a row
    /// on one face.
    #[serde(default = "default_host_stalls")]
    pub host_stalls_per_object: u32,
}

fn default_host_stalls() -> u32 {
    25
}

/// When a face passes inspection (CELL.md §6), and how often it is sanded at most.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct QualityConfig {
    /// The overexposed (glossy coat) fraction of the face must be below this, 0..1.
    pub max_overexposed_fraction: f64,
    /// The surface must have moved inwards by at least this, mm.
    pub min_displacement_mm: f64,
    /// Sanding attempts per face before it is marked for rework.
    pub max_attempts: u32,
}

impl Default for QualityConfig {
    fn default() -> Self {
        Self { max_overexposed_fraction: 0.02, min_displacement_mm: 0.15, max_attempts: 3 }
    }
}

/// A cell config cannot be used; the message names the file, the key and what to do.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read the cell config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not valid TOML, an unknown key, or a value of the wrong type (toml names the key, the
    /// line and the values allowed).
    #[error("the cell config {path} is invalid: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// toml's message.
        message: String,
    },
    /// A value is out of range or inconsistent with another.
    #[error("the cell config {path}: {key}: {message}")]
    Value {
        /// The file.
        path: PathBuf,
        /// The key.
        key: String,
        /// What is wrong and what is allowed.
        message: String,
    },
}

impl CellConfig {
    /// Reads and checks a cell config and every file it points at.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.to_owned(), source })?;
        let base_dir = path.parent().map_or_else(|| PathBuf::from("."), Path::to_owned);
        let base_dir = if base_dir.as_os_str().is_empty() { PathBuf::from(".") } else { base_dir };
        Self::parse(&text, &base_dir)
            .map_err(|e| e.in_file(path))
            .and_then(|config| config.check().map(|()| config).map_err(|e| e.in_file(path)))
    }

    /// Parses a config whose relative paths are taken from `base_dir`, without checking values.
    pub fn parse(text: &str, base_dir: &Path) -> Result<Self, ConfigError> {
        let mut config: Self = toml::from_str(text)
            .map_err(|e| ConfigError::Parse { path: PathBuf::new(), message: e.to_string() })?;
        config.base_dir = base_dir.to_owned();
        Ok(config)
    }

    /// A path of the config, resolved against the config file's folder.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        if path.is_absolute() { path.to_owned() } else { self.base_dir.join(path) }
    }

    /// What a batch begun now is begun in: every key of the config `file` this was loaded from
    /// and every file it names (the object, the services' configs, a scan folder's manifest).
    pub fn digest(&self, file: &Path) -> Result<CellDigest, ConfigError> {
        let text = std::fs::read_to_string(file)
            .map_err(|source| ConfigError::Read { path: file.to_owned(), source })?;
        let table: toml::Table = toml::from_str(&text)
            .map_err(|e| ConfigError::Parse { path: file.to_owned(), message: e.to_string() })?;
        let mut files = BTreeMap::new();
        if let Some(object) = &self.batch.object_file {
            files.insert("batch.object-file".to_owned(), self.resolve(object));
        }
        for (name, service) in &self.services {
            if let Some(own) = &service.config {
                files.insert(format!("services.{name}.config"), self.resolve(own));
            }
        }
        let scanner = &self.devices.scanner;
        if let Ok(DeviceSettings::Files(folder)) =
            self.device_settings("scanner", scanner, Backend::Files)
        {
            files.insert("devices.scanner.files.folder".to_owned(), folder.join("views.toml"));
            // And every scan the manifest lists (checked to exist by `check`).
            if let Ok(manifest) = sandcell_pointcloud::scanset::Manifest::read(&folder) {
                for view in &manifest.view {
                    files.insert(
                        format!("devices.scanner.files.folder/{}", view.file.display()),
                        folder.join(&view.file),
                    );
                }
            }
        }
        Ok(CellDigest::new(&table, &files))
    }

    /// The domain in effect: `$SANDCELL_DOMAIN` and `$SANDCELL_IPC_ROOT` over the config's.
    pub fn domain(&self) -> Result<Domain, sandcell_ipc::domain::DomainError> {
        let name =
            std::env::var(sandcell_ipc::domain::DOMAIN_ENV).unwrap_or_else(|_| self.domain.clone());
        let domain = Domain::new(&name)?;
        match std::env::var(sandcell_ipc::domain::IPC_ROOT_ENV) {
            Ok(root) if !root.is_empty() => domain.with_root(root),
            _ => match &self.ipc_root {
                Some(root) => domain.with_root(self.resolve(root)),
                None => Ok(domain),
            },
        }
    }

    /// The folder of the journal and the logs.
    pub fn state_dir(&self) -> PathBuf {
        self.resolve(&self.state_dir)
    }

    /// The name of the service with `role`.
    pub fn service_with_role(&self, role: &str) -> Option<&str> {
        self.services.iter().find(|(_, s)| s.role() == Some(role)).map(|(name, _)| name.as_str())
    }

    /// True when recording adds a `recorder` service to those the config names.
    fn recorder_added(&self) -> bool {
        self.record.enabled && self.service_with_role("recorder").is_none()
    }

    /// The services with the recorder as recording asks: a `recorder` service added when
    /// `record` (the config's `[record] enabled`, and not `--no-record`) and none is named,
    /// every recorder removed otherwise.
    pub fn set_recording(&mut self, record: bool) {
        self.record.enabled &= record;
        if self.recorder_added() {
            let recorder: ServiceConfig =
                toml::from_str("builtin = \"recorder\"").expect("a valid service table");
            self.services.insert("recorder".to_owned(), recorder);
        } else if !self.record.enabled {
            self.services.retain(|_, s| s.role() != Some("recorder"));
        }
    }

    /// Checks ranges, consistency, and every file the config points at.
    pub fn check(&self) -> Result<(), ConfigError> {
        let bad = |key: &str, message: String| {
            Err(ConfigError::Value { path: PathBuf::new(), key: key.to_owned(), message })
        };
        if let Err(e) = Domain::new(&self.domain) {
            return bad("domain", e.to_string());
        }
        if self.batch.host_stalls_per_object > 100_000 {
            return bad(
                "batch.host-stalls-per-object",
                format!("{}: give 0 to 100000", self.batch.host_stalls_per_object),
            );
        }
        if !(1..=10_000).contains(&self.batch.objects) {
            return bad("batch.objects", format!("{}: give 1 to 10000", self.batch.objects));
        }
        let q = &self.quality;
        if !(q.max_overexposed_fraction.is_finite()
            && (0.0..=1.0).contains(&q.max_overexposed_fraction))
        {
            return bad(
                "quality.max-overexposed-fraction",
                format!("{}: give a fraction from 0 to 1", q.max_overexposed_fraction),
            );
        }
        if !(q.min_displacement_mm.is_finite() && (0.0..=5.0).contains(&q.min_displacement_mm)) {
            return bad(
                "quality.min-displacement-mm",
                format!("{}: give 0 to 5 mm", q.min_displacement_mm),
            );
        }
        if !(1..=20).contains(&q.max_attempts) {
            return bad("quality.max-attempts", format!("{}: give 1 to 20", q.max_attempts));
        }
        if let Err((key, message)) = self.record.check() {
            return bad(&key, message);
        }
        let count = self.services.len() + usize::from(self.recorder_added());
        if count > sandcell_ipc::msg::MAX_SERVICES {
            return bad(
                "services",
                format!(
                    "{count} services{}: a cell runs at most {}",
                    if self.recorder_added() { " with the recorder" } else { "" },
                    sandcell_ipc::msg::MAX_SERVICES
                ),
            );
        }
        for (name, service) in &self.services {
            self.check_service(name, service)?;
        }
        for role in REQUIRED_ROLES {
            if self.service_with_role(role).is_none() {
                return bad(
                    "services",
                    format!(
                        "no service has the role {role:?}: add [services.{role}] with \
                         builtin = \"{role}\""
                    ),
                );
            }
        }
        for (device, config) in self.devices.all() {
            let key = format!("devices.{device}.backend");
            let allowed: &[Backend] = match device {
                "robot" => &[Backend::Sim, Backend::Ethercat],
                "sensor" => &[Backend::Sim, Backend::Netft],
                "scanner" => &[Backend::Sim, Backend::Files, Backend::Ros2],
                _ => &[Backend::Sim, Backend::Modbus],
            };
            if !allowed.contains(&config.backend) {
                let names: Vec<&str> = allowed.iter().map(|b| b.name()).collect();
                return bad(
                    &key,
                    format!(
                        "{:?} cannot serve the {device}: use {}",
                        config.backend.name(),
                        names.join(" or ")
                    ),
                );
            }
            for (backend, table) in [
                (Backend::Ethercat, &config.ethercat),
                (Backend::Netft, &config.netft),
                (Backend::Files, &config.files),
                (Backend::Modbus, &config.modbus),
                (Backend::Ros2, &config.ros2),
            ] {
                if table.is_some() && !allowed.contains(&backend) {
                    return bad(
                        &format!("devices.{device}.{}", backend.name()),
                        format!("the {device} has no {} backend", backend.name()),
                    );
                }
                if (table.is_some() || config.backend == backend)
                    && let Err(message) = self.device_settings(device, config, backend)
                {
                    return bad(&format!("devices.{device}.{}", backend.name()), message);
                }
            }
            let driver = config.backend.driver();
            if self.service_with_role(driver).is_none() {
                let hint = if config.backend == Backend::Sim {
                    "\"sim\" needs the simulator: add [services.sim] with builtin = \"sim\""
                        .to_owned()
                } else {
                    format!(
                        "{:?} needs its driver: add [services.{device}] with builtin = \"{driver}\"",
                        config.backend.name()
                    )
                };
                return bad(&key, hint);
            }
        }
        if let Err((key, message)) = self.machine.check() {
            return bad(&key, message);
        }
        if self.devices.sensor.backend == Backend::Netft && self.clock == Clock::Lockstep {
            return bad(
                "clock",
                "\"lockstep\" with a Net F/T: a real sensor streams in real time, so the cell \
                 must too; set clock = \"realtime\""
                    .to_owned(),
            );
        }
        if let Err((key, message)) = self.check_ethercat_robot() {
            return bad(&key, message);
        }
        if self.service_with_role("sim").is_some() {
            let Some(object) = &self.batch.object_file else {
                return bad(
                    "batch.object-file",
                    "missing: the simulator needs the object its robot holds (for example \
                     \"../objects/watch_box.toml\")"
                        .to_owned(),
                );
            };
            let path = self.resolve(object);
            if let Err(e) = sandcell_sim::object::Object::load(&path) {
                return bad("batch.object-file", e.to_string());
            }
        }
        Ok(())
    }

    /// A robot on EtherCAT: in lockstep only behind the simulator's emulated drives, and with
    /// the simulator in the cell, it must serve its robot as those drives (its config's
    /// `[ethercat] interface`), never over iceoryx2 beside the driver.
    fn check_ethercat_robot(&self) -> Result<(), (String, String)> {
        if self.devices.robot.backend != Backend::Ethercat {
            return Ok(());
        }
        let Some(sim) = self.service_with_role("sim") else {
            if self.clock == Clock::Lockstep {
                return Err((
                    "clock".to_owned(),
                    "\"lockstep\" with EtherCAT drives: real drives run in real time, so the \
                     cell must too (only the simulator's emulated drives step in lockstep); \
                     set clock = \"realtime\""
                        .to_owned(),
                ));
            }
            return Ok(());
        };
        let service = &self.services[sim];
        let interface = match &service.config {
            Some(file) => sandcell_sim::config::SimConfig::load(&self.resolve(file))
                .map(|c| c.ethercat.interface)
                .map_err(|e| (format!("services.{sim}.config"), e.to_string()))?,
            None => String::new(),
        };
        if interface.is_empty() {
            return Err((
                "devices.robot.backend".to_owned(),
                format!(
                    "\"ethercat\" beside the simulator: the simulator must serve its robot as \
                     EtherCAT drives for the driver to drive; set [ethercat] interface (the \
                     drives' end of the link) in its config (services.{sim}.config), or use \
                     backend = \"sim\""
                ),
            ));
        }
        Ok(())
    }

    /// The settings of `device`'s `backend`, checked: the EtherCAT driver's config (every key
    /// of `EthercatConfig`), the Net F/T driver's (every key of `NetFtConfig`), or the
    /// scanner's `folder` of scans (its manifest and every file it lists).
    pub fn device_settings(
        &self,
        device: &str,
        config: &DeviceConfig,
        backend: Backend,
    ) -> Result<DeviceSettings, String> {
        match backend {
            Backend::Ethercat => {
                let table = config.ethercat.clone().unwrap_or_default();
                let text = toml::to_string(&table).map_err(|e| e.to_string())?;
                sandcell_ethercat::driver::EthercatConfig::parse(
                    &text,
                    &format!("devices.{device}.ethercat"),
                )
                .map(|_| DeviceSettings::Ethercat(text))
                .map_err(|e| e.to_string())
            }
            Backend::Netft => {
                let table = config.netft.clone().unwrap_or_default();
                let text = toml::to_string(&table).map_err(|e| e.to_string())?;
                sandcell_netft::NetFtConfig::parse(&text, &format!("devices.{device}.netft"))
                    .map(|_| DeviceSettings::Netft(text))
                    .map_err(|e| e.to_string())
            }
            Backend::Files => {
                let mut settings = config.files.clone().unwrap_or_default();
                let folder = match settings.remove("folder") {
                    Some(toml::Value::String(folder)) => self.resolve(Path::new(&folder)),
                    Some(other) => {
                        return Err(format!("folder = {other}: give the scan folder as a string"));
                    }
                    None => {
                        return Err("missing folder: the scan folder to replay (PCD/PLY files \
                                    and their views.toml, as `sandcell scans record` writes it)"
                            .to_owned());
                    }
                };
                if let Some(key) = settings.keys().next() {
                    return Err(format!("unknown key {key:?}: the files backend takes folder"));
                }
                let manifest = sandcell_pointcloud::scanset::Manifest::read(&folder)
                    .map_err(|e| e.to_string())?;
                if let Some(missing) =
                    manifest.view.iter().map(|v| folder.join(&v.file)).find(|f| !f.is_file())
                {
                    return Err(format!("{}: listed in views.toml but missing", missing.display()));
                }
                Ok(DeviceSettings::Files(folder))
            }
            Backend::Ros2 => {
                let table = config.ros2.clone().ok_or_else(|| {
                    "missing: the scanner driver's topic (topic = \"/scanner/points\") and where \
                     to reach it"
                        .to_owned()
                })?;
                let text = toml::to_string(&table).map_err(|e| e.to_string())?;
                let key = format!("devices.{device}.ros2");
                sandcell_gateway::scanner::Ros2ScannerConfig::parse(&text, &key)
                    .map(|_| DeviceSettings::Ros2(text))
            }
            Backend::Modbus => {
                let table = config.modbus.clone().ok_or_else(|| {
                    format!(
                        "missing: the {device}'s Modbus endpoint and register map (address, \
                         unit, and its points; cells/modbus.toml is an example)"
                    )
                })?;
                let text = toml::to_string(&table).map_err(|e| e.to_string())?;
                let key = format!("devices.{device}.modbus");
                let checked = match device {
                    "io" => sandcell_modbus::config::IoMap::parse(&text, &key).map(|_| ()),
                    _ => sandcell_modbus::config::BeltMap::parse(&text, &key).map(|_| ()),
                };
                checked.map(|()| DeviceSettings::Modbus(text)).map_err(|e| match e {
                    sandcell_modbus::config::ConfigError::Invalid { message, .. } => message,
                    other => other.to_string(),
                })
            }
            Backend::Sim => Ok(DeviceSettings::Sim),
        }
    }

    /// Checks one service's settings.
    fn check_service(&self, name: &str, service: &ServiceConfig) -> Result<(), ConfigError> {
        let key = |k: &str| format!("services.{name}.{k}");
        let bad = |k: &str, message: String| {
            Err(ConfigError::Value { path: PathBuf::new(), key: key(k), message })
        };
        let valid_name = !name.is_empty()
            && name.len() <= 32
            && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !valid_name {
            return Err(ConfigError::Value {
                path: PathBuf::new(),
                key: format!("services.{name}"),
                message: "a service name has 1 to 32 characters from A-Z, a-z, 0-9, '-', '_'"
                    .to_owned(),
            });
        }
        match (&service.builtin, &service.command) {
            (Some(builtin), None) => {
                if !BUILTINS.contains(&builtin.as_str()) {
                    return bad(
                        "builtin",
                        format!(
                            "{builtin:?} is not a builtin service: use one of {}",
                            BUILTINS.join(", ")
                        ),
                    );
                }
                if let Some(role) = &service.role
                    && role != builtin
                {
                    return bad(
                        "role",
                        format!("{role:?}: a builtin's role is its name, {builtin:?}"),
                    );
                }
            }
            (None, Some(_)) => {}
            (Some(_), Some(_)) => {
                return bad("builtin", "give either builtin or command, not both".to_owned());
            }
            (None, None) => {
                return bad(
                    "builtin",
                    format!("missing: give builtin (one of {}) or command", BUILTINS.join(", ")),
                );
            }
        }
        if let Some(role) = &service.role
            && !BUILTINS.contains(&role.as_str())
        {
            return bad("role", format!("{role:?}: use one of {}", BUILTINS.join(", ")));
        }
        if let Some(role) = service.role()
            && self.services.iter().filter(|(_, s)| s.role() == Some(role)).count() > 1
        {
            return bad("role", format!("two services have the role {role:?}: give it to one"));
        }
        let positive = [
            ("restart-window-s", service.restart_window_s),
            ("ready-timeout-s", service.ready_timeout_s),
            ("busy-timeout-s", service.busy_timeout_s),
        ];
        for (k, value) in positive {
            if !(value.is_finite() && value > 0.0 && value <= 86_400.0) {
                return bad(k, format!("{value}: give a positive number of seconds up to a day"));
            }
        }
        if service.heartbeat_timeout_ms < 200 {
            return bad(
                "heartbeat-timeout-ms",
                format!(
                    "{}: services beat every 100 ms, give at least 200",
                    service.heartbeat_timeout_ms
                ),
            );
        }
        if service.backoff_initial_ms == 0 || service.backoff_max_ms < service.backoff_initial_ms {
            return bad(
                "backoff-initial-ms",
                format!(
                    "{} (max {}): give 1 ms or more, and backoff-max-ms at least as much",
                    service.backoff_initial_ms, service.backoff_max_ms
                ),
            );
        }
        if let Some(file) = &service.config {
            let path = self.resolve(file);
            let checked = match service.builtin.as_deref() {
                Some("sim") => {
                    sandcell_sim::SimConfig::load(&path).map(drop).map_err(|e| e.to_string())
                }
                Some("planner") => sandcell_planner::config::PlannerConfig::load(&path)
                    .map(drop)
                    .map_err(|e| e.to_string()),
                Some("controller") => sandcell_controller::service::load_config(&path)
                    .map_err(|e| e.to_string())
                    .and_then(|params| {
                        sandcell_controller::executor::Executor::new(
                            &sandcell_cell::CellGeometry::default(),
                            &params,
                        )
                        .map(drop)
                        .map_err(|e| format!("{}: {e}", path.display()))
                    }),
                Some("gateway") => sandcell_gateway::GatewayConfig::load(&path)
                    .map(drop)
                    .map_err(|e| e.to_string()),
                Some(
                    driver @ ("netft" | "ethercat" | "scanner-files" | "scanner-ros2" | "modbus"),
                ) => Err(format!(
                    "the {driver} driver takes its settings from its device (devices.robot.ethercat, \
                     devices.sensor.netft, devices.scanner.files, devices.scanner.ros2, \
                     devices.io.modbus, devices.belt.modbus)"
                )),
                Some(other) => Err(format!("the {other} service has no config file")),
                None => std::fs::metadata(&path)
                    .map(drop)
                    .map_err(|e| format!("{}: {e}", path.display())),
            };
            if let Err(message) = checked {
                return bad("config", message);
            }
        }
        Ok(())
    }
}

impl ConfigError {
    fn in_file(self, file: &Path) -> Self {
        match self {
            Self::Parse { message, .. } => Self::Parse { path: file.to_owned(), message },
            Self::Value { key, message, .. } => Self::Value { path: file.to_owned(), key, message },
            other => other,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str = r#"
        [batch]
        objects = 2
        object-file = "../objects/watch_box.toml"
        [devices.robot]
        backend = "sim"
        [devices.sensor]
        backend = "sim"
        [devices.scanner]
        backend = "sim"
        [services.sim]
        builtin = "sim"
        [services.modeler]
        builtin = "modeler"
        [services.planner]
        builtin = "planner"
        [services.controller]
        builtin = "controller"
        [services.inspector]
        builtin = "inspector"
    "#;

    fn base() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../cells")
    }

    /// The minimal config with its lines unindented.
    fn minimal() -> String {
        MINIMAL.lines().map(str::trim).collect::<Vec<_>>().join("\n")
    }

    fn check(text: &str) -> Result<CellConfig, String> {
        let config = CellConfig::parse(text, &base()).map_err(|e| e.to_string())?;
        config.check().map_err(|e| e.to_string())?;
        Ok(config)
    }

    #[test]
    fn every_batch_is_recorded_unless_the_config_or_the_run_says_not() {
        let mut config = check(&minimal()).unwrap();
        assert_eq!(config.record, RecordConfig::default());
        config.set_recording(true);
        assert_eq!(config.services["recorder"].role(), Some("recorder"));
        config.set_recording(false);
        assert!(!config.services.contains_key("recorder") && !config.record.enabled);
        let mut off = check(&format!("{}\n[record]\nenabled = false\n", minimal())).unwrap();
        off.set_recording(true);
        assert!(!off.services.contains_key("recorder"));
        // A recorder the config names is kept, with its own restart policy.
        let named = format!(
            "{}\n[services.rec]\nbuiltin = \"recorder\"\nrestart = \"always\"\n",
            minimal()
        );
        let mut named = check(&named).unwrap();
        named.set_recording(true);
        assert!(named.services.contains_key("rec") && !named.services.contains_key("recorder"));
        for (bad, key) in [
            ("keep-gb = 0", "record.keep-gb"),
            ("file-mb = 0", "record.file-mb"),
            ("compression = \"brotli\"", "record.compression"),
            ("services = [\"sandcell/robot/command\"]", "record.services"),
        ] {
            let error = check(&format!("{}\n[record]\n{bad}\n", minimal())).unwrap_err();
            assert!(error.contains(key), "{bad}: {error}");
        }
    }

    #[test]
    fn a_minimal_config_takes_the_defaults() {
        let config = check(&minimal()).unwrap();
        assert_eq!(config.domain, "cell");
        assert_eq!(config.clock, Clock::Lockstep);
        assert_eq!(config.quality, QualityConfig::default());
        assert_eq!(config.services["planner"].restart, RestartPolicy::OnFailure);
        assert_eq!(config.service_with_role("controller"), Some("controller"));
    }

    #[test]
    fn the_shipped_cell_configs_pass_the_check() {
        for entry in std::fs::read_dir(base()).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                CellConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            }
        }
    }

    #[test]
    fn bad_configs_are_refused_with_the_key_named() {
        let cases: &[(&str, &str, &[&str])] = &[
            (
                "[batch]\nobjects = 2",
                "[batch]\nobjects = 2\ncolour = 1",
                &["unknown field `colour`", "objects", "object-file"],
            ),
            ("objects = 2", "objects = \"two\"", &["objects", "invalid type"]),
            ("objects = 2", "objects = 0", &["batch.objects", "1 to 10000"]),
            (
                "builtin = \"planner\"",
                "builtin = \"planer\"",
                &["services.planner.builtin", "not a builtin", "planner"],
            ),
            ("[services.inspector]\nbuiltin = \"inspector\"", "", &["role \"inspector\""]),
            ("watch_box.toml", "no_such_box.toml", &["batch.object-file", "no_such_box.toml"]),
            (
                "builtin = \"modeler\"",
                "builtin = \"modeler\"\nrestart = \"sometimes\"",
                &["unknown variant `sometimes`", "never", "on-failure", "always"],
            ),
            (
                "[devices.sensor]\nbackend = \"sim\"",
                "[devices.sensor]\nbackend = \"netft\"",
                &["devices.sensor.backend", "add [services.sensor] with builtin = \"netft\""],
            ),
            (
                "[devices.robot]\nbackend = \"sim\"",
                "[devices.robot]\nbackend = \"files\"",
                &["devices.robot.backend", "use sim"],
            ),
            (
                "builtin = \"controller\"",
                "builtin = \"controller\"\nheartbeat-timeout-ms = 50",
                &["heartbeat-timeout-ms", "at least 200"],
            ),
        ];
        for (from, to, expected) in cases {
            assert!(minimal().contains(from), "{from}");
            let text = minimal().replacen(from, to, 1);
            let error = check(&text).expect_err(to);
            for part in *expected {
                assert!(error.contains(part), "{to:?}: {error:?} lacks {part:?}");
            }
        }
    }

    #[test]
    fn the_ros2_scanner_and_the_gateway_config_are_checked_naming_the_key() {
        let ros2 = minimal().replacen(
            "[devices.scanner]\nbackend = \"sim\"",
            "[devices.scanner]\nbackend = \"ros2\"\n[devices.scanner.ros2]\ntopic = \"/scanner/points\"",
            1,
        );
        let with_driver = format!("{ros2}\n[services.scanner]\nbuiltin = \"scanner-ros2\"\n");
        let config = check(&with_driver).unwrap();
        let settings =
            config.device_settings("scanner", &config.devices.scanner, Backend::Ros2).unwrap();
        assert!(matches!(settings, DeviceSettings::Ros2(text) if text.contains("/scanner/points")));
        assert!(check(&ros2).unwrap_err().contains("builtin = \"scanner-ros2\""));
        let relative = with_driver.replace("\"/scanner/points\"", "\"points\"");
        assert!(check(&relative).unwrap_err().contains("devices.scanner.ros2.topic"));
        let robot = minimal().replacen(
            "[devices.robot]\nbackend = \"sim\"",
            "[devices.robot]\nbackend = \"ros2\"",
            1,
        );
        assert!(check(&robot).unwrap_err().contains("cannot serve the robot"));
        // The gateway's own file, checked by the gateway's config type.
        let dir =
            std::env::temp_dir().join(format!("sandcell-gateway-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("gateway.toml");
        std::fs::write(&file, "[streams]\nrate-hz = 5000.0\n").unwrap();
        let gateway = format!(
            "{}\n[services.gateway]\nbuiltin = \"gateway\"\nconfig = {:?}\n",
            minimal(),
            file.display().to_string()
        );
        let error = check(&gateway).unwrap_err();
        assert!(error.contains("streams.rate-hz") && error.contains("gateway.toml"), "{error}");
        std::fs::write(&file, "name = \"cell-a\"\n").unwrap();
        check(&gateway).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_machine_limits_and_the_modbus_maps_are_checked_naming_the_key() {
        let config = check(&minimal()).unwrap();
        assert_eq!(config.machine, MachineConfig::default());
        assert_eq!(config.devices.io.backend, Backend::Sim);
        // The example cell with its I/O module and converter on Modbus.
        let example = std::fs::read_to_string(base().join("modbus.toml")).unwrap();
        let modbus = check(&example).unwrap();
        assert_eq!(modbus.devices.io.backend, Backend::Modbus);
        let settings =
            modbus.device_settings("belt", &modbus.devices.belt, Backend::Modbus).unwrap();
        assert!(matches!(settings, DeviceSettings::Modbus(text) if text.contains("control-word")));
        let cases = [
            ("gripper_closed = {", "gripper_shut = {", "devices.io.modbus"),
            ("fault-code = { register = 400 }", "fault-code = { register = 50 }", "status-word"),
            ("[services.modbus]\nbuiltin = \"modbus\"\n", "", "add [services.io]"),
        ];
        for (from, to, expected) in cases {
            assert!(example.contains(from), "{from}");
            let error = check(&example.replacen(from, to, 1)).unwrap_err();
            assert!(error.contains(expected), "{to:?}: {error}");
        }
        let no_map = format!(
            "{}\n[devices.io]\nbackend = \"modbus\"\n[services.modbus]\nbuiltin = \"modbus\"\n",
            minimal()
        );
        let error = check(&no_map).unwrap_err();
        assert!(error.contains("devices.io.modbus") && error.contains("missing"), "{error}");
        let robot = minimal().replacen(
            "[devices.robot]\nbackend = \"sim\"",
            "[devices.robot]\nbackend = \"modbus\"",
            1,
        );
        assert!(check(&robot).unwrap_err().contains("cannot serve the robot"));
        for (key, value, expected) in [
            ("gripper-timeout-ms", "0", "machine.gripper-timeout-ms"),
            ("back-plate-timeout-ms", "0", "machine.back-plate-timeout-ms"),
            ("belt-start-timeout-ms", "0", "machine.belt-start-timeout-ms"),
            ("part-timeout-s", "-1.0", "machine.part-timeout-s"),
            ("part-timeout-s", "0.0", "machine.part-timeout-s"),
            ("belt-speed-hz", "0.0", "machine.belt-speed-hz"),
        ] {
            let text = format!("{}\n[machine]\n{key} = {value}\n", minimal());
            let error = check(&text).expect_err(key);
            assert!(error.contains(expected), "{key} = {value}: {error}");
        }
        let negative = format!("{}\n[machine]\ngripper-timeout-ms = -5\n", minimal());
        assert!(check(&negative).unwrap_err().contains("gripper-timeout-ms"));
    }

    #[test]
    fn a_robot_on_ethercat_needs_its_settings_and_the_simulators_drives_or_the_real_clock() {
        let robot = |table: &str| {
            minimal().replacen(
                "[devices.robot]\nbackend = \"sim\"",
                &format!("[devices.robot]\nbackend = \"ethercat\"\nethercat = {{ {table} }}"),
                1,
            ) + "\n[services.robot]\nbuiltin = \"ethercat\"\n"
        };
        // Beside the simulator: only if it serves its robot as EtherCAT drives.
        let error = check(&robot("interface = \"ecm0\"")).unwrap_err();
        assert!(
            error.contains("devices.robot.backend") && error.contains("[ethercat] interface"),
            "{error}"
        );
        let drives =
            std::env::temp_dir().join(format!("sandcell-drives-{}.toml", std::process::id()));
        std::fs::write(&drives, "[ethercat]\ninterface = \"ecd0\"\n").unwrap();
        let beside = robot("interface = \"ecm0\"").replacen(
            "[services.sim]\nbuiltin = \"sim\"",
            &format!(
                "[services.sim]\nbuiltin = \"sim\"\nconfig = {:?}",
                drives.display().to_string()
            ),
            1,
        );
        let config = check(&beside).unwrap();
        let settings =
            config.device_settings("robot", &config.devices.robot, Backend::Ethercat).unwrap();
        assert!(matches!(settings, DeviceSettings::Ethercat(text) if text.contains("ecm0")));
        let _ = std::fs::remove_file(&drives);
        // The driver's own settings, checked naming the key.
        let error = check(&robot("")).unwrap_err();
        assert!(error.contains("devices.robot.ethercat") && error.contains("interface"), "{error}");
        let error = check(&robot("interface = \"ecm0\", cycle-us = 5")).unwrap_err();
        assert!(error.contains("cycle-us"), "{error}");
    }

    #[test]
    fn hardware_backends_need_their_driver_their_settings_and_the_real_clock() {
        let netft = minimal().replacen(
            "[devices.sensor]\nbackend = \"sim\"",
            "[devices.sensor]\nbackend = \"netft\"\nnetft = { address = \"127.0.0.1:49152\" }",
            1,
        ) + "\n[services.sensor]\nbuiltin = \"netft\"\n";
        let error = check(&netft).unwrap_err();
        assert!(error.contains("clock") && error.contains("realtime"), "{error}");
        let realtime = format!("clock = \"realtime\"\n{netft}");
        let config = check(&realtime).unwrap();
        let settings =
            config.device_settings("sensor", &config.devices.sensor, Backend::Netft).unwrap();
        assert!(
            matches!(settings, DeviceSettings::Netft(text) if text.contains("127.0.0.1:49152"))
        );
        let bad = realtime.replace("127.0.0.1:49152", "127.0.0.1:0");
        let error = check(&bad).unwrap_err();
        assert!(error.contains("devices.sensor.netft") && error.contains("port"), "{error}");
        let unknown = realtime.replace("address = ", "colour = 1, address = ");
        assert!(check(&unknown).unwrap_err().contains("colour"));

        // A driver whose device the simulator serves waits for a swap; its settings are
        // checked all the same.
        let standby = minimal()
            + "\n[services.sensor]\nbuiltin = \"netft\"\n"
            + "[devices.sensor.netft]\ncounts-per-force = 0\n";
        let standby = standby.replacen("[devices.sensor]\nbackend = \"sim\"\n", "", 1).replacen(
            "[devices.sensor.netft]",
            "[devices.sensor]\nbackend = \"sim\"\n[devices.sensor.netft]",
            1,
        );
        let error = check(&standby).unwrap_err();
        assert!(
            error.contains("devices.sensor.netft") && error.contains("counts-per-force"),
            "{error}"
        );
        assert!(check(&standby.replace("counts-per-force = 0", "counts-per-force = 1e6")).is_ok());
        let robot = minimal().replacen(
            "[devices.robot]\nbackend = \"sim\"",
            "[devices.robot]\nbackend = \"sim\"\nnetft = {}",
            1,
        );
        assert!(check(&robot).unwrap_err().contains("the robot has no netft backend"));

        let files = minimal().replacen(
            "[devices.scanner]\nbackend = \"sim\"",
            "[devices.scanner]\nbackend = \"files\"\nfiles = { folder = \"no-such-scans\" }",
            1,
        ) + "\n[services.scanner]\nbuiltin = \"scanner-files\"\n";
        let error = check(&files).unwrap_err();
        assert!(
            error.contains("devices.scanner.files") && error.contains("no-such-scans"),
            "{error}"
        );
        let no_folder = files.replace("folder = \"no-such-scans\"", "path = \"x\"");
        assert!(check(&no_folder).unwrap_err().contains("missing folder"));
    }

    #[test]
    fn a_missing_file_and_a_bad_service_config_are_named() {
        let error = CellConfig::load(Path::new("/nonexistent/cell.toml")).unwrap_err().to_string();
        assert!(error.contains("/nonexistent/cell.toml"), "{error}");
        let text = minimal().replacen(
            "builtin = \"planner\"",
            "builtin = \"planner\"\nconfig = \"no-such-planner.toml\"",
            1,
        );
        let error = check(&text).unwrap_err();
        assert!(
            error.contains("services.planner.config") && error.contains("no-such-planner.toml"),
            "{error}"
        );
    }
}
