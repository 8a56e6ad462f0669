//! The processes of a cell and how they are restarted (`[services.*]`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use serde::Deserialize;

use super::{CellConfig, ConfigError};

/// The services built into the `sandcell` binary, as `builtin = "…"` names them.
pub const BUILTINS: &[&str] =
    &["sim", "modeler", "planner", "controller", "inspector", "netft", "scanner-files"];

/// The roles the job needs a service for.
pub const REQUIRED_ROLES: &[&str] = &["modeler", "planner", "controller", "inspector"];

/// When a process is restarted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Never: a process that ends stays ended (a failure faults the cell).
    Never,
    /// When it fails: exits with an error, is killed by a signal, hangs, or its node dies.
    #[default]
    OnFailure,
    /// Whenever it ends, even cleanly.
    Always,
}

/// One process of the cell.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ServiceConfig {
    /// A service of the `sandcell` binary (one of [`BUILTINS`]); or give `command`.
    #[serde(default)]
    pub builtin: Option<String>,
    /// Any other program (a path, or a name looked up on `PATH`).
    #[serde(default)]
    pub command: Option<PathBuf>,
    /// What the process does for the job (a builtin's name by default); external commands
    /// without a role are auxiliary processes that are only kept running.
    #[serde(default)]
    pub role: Option<String>,
    /// Arguments after the builtin's own (clock, object, config) or the command.
    #[serde(default)]
    pub args: Vec<String>,
    /// The service's own config file (builtins: passed as `--config`).
    #[serde(default)]
    pub config: Option<PathBuf>,
    /// Extra environment variables.
    #[serde(default)]
    pub env: BTreeMap<String, String>,
    /// When to restart it.
    #[serde(default)]
    pub restart: RestartPolicy,
    /// Restarts allowed within `restart-window-s`; one more faults the cell.
    #[serde(default = "defaults::max_restarts")]
    pub max_restarts: u32,
    /// The window the restart budget counts in, s.
    #[serde(default = "defaults::restart_window_s")]
    pub restart_window_s: f64,
    /// Wait before the first restart, ms; doubled for every further restart in the window.
    #[serde(default = "defaults::backoff_initial_ms")]
    pub backoff_initial_ms: u64,
    /// Longest wait before a restart, ms.
    #[serde(default = "defaults::backoff_max_ms")]
    pub backoff_max_ms: u64,
    /// Time to report ready after start, s.
    #[serde(default = "defaults::ready_timeout_s")]
    pub ready_timeout_s: f64,
    /// A process whose newest heartbeat is older than this is hung, ms.
    #[serde(default = "defaults::heartbeat_timeout_ms")]
    pub heartbeat_timeout_ms: u64,
    /// The same while its newest heartbeat says it is busy with a request, s.
    #[serde(default = "defaults::busy_timeout_s")]
    pub busy_timeout_s: f64,
    /// Time between SIGTERM and SIGKILL when stopping it, ms.
    #[serde(default = "defaults::stop_grace_ms")]
    pub stop_grace_ms: u64,
}

mod defaults {
    pub fn max_restarts() -> u32 {
        5
    }
    pub fn restart_window_s() -> f64 {
        300.0
    }
    pub fn backoff_initial_ms() -> u64 {
        200
    }
    pub fn backoff_max_ms() -> u64 {
        5_000
    }
    pub fn ready_timeout_s() -> f64 {
        30.0
    }
    pub fn heartbeat_timeout_ms() -> u64 {
        1_000
    }
    pub fn busy_timeout_s() -> f64 {
        300.0
    }
    pub fn stop_grace_ms() -> u64 {
        2_000
    }
}

impl ServiceConfig {
    /// A service running `builtin` with every other setting at its default.
    pub fn builtin(name: &str) -> Self {
        Self {
            builtin: Some(name.to_owned()),
            command: None,
            role: None,
            args: Vec::new(),
            config: None,
            env: BTreeMap::new(),
            restart: RestartPolicy::OnFailure,
            max_restarts: defaults::max_restarts(),
            restart_window_s: defaults::restart_window_s(),
            backoff_initial_ms: defaults::backoff_initial_ms(),
            backoff_max_ms: defaults::backoff_max_ms(),
            ready_timeout_s: defaults::ready_timeout_s(),
            heartbeat_timeout_ms: defaults::heartbeat_timeout_ms(),
            busy_timeout_s: defaults::busy_timeout_s(),
            stop_grace_ms: defaults::stop_grace_ms(),
        }
    }

    /// The service's role: its `role`, else its builtin's name.
    pub fn role(&self) -> Option<&str> {
        self.role.as_deref().or(self.builtin.as_deref())
    }

    /// The restart window.
    pub fn restart_window(&self) -> Duration {
        Duration::from_secs_f64(self.restart_window_s)
    }

    /// Time to report ready.
    pub fn ready_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.ready_timeout_s)
    }

    /// Heartbeat deadline while ready.
    pub fn heartbeat_timeout(&self) -> Duration {
        Duration::from_millis(self.heartbeat_timeout_ms)
    }

    /// Heartbeat deadline while busy.
    pub fn busy_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.busy_timeout_s)
    }

    /// SIGTERM → SIGKILL grace.
    pub fn stop_grace(&self) -> Duration {
        Duration::from_millis(self.stop_grace_ms)
    }
}

impl CellConfig {
    /// Checks one service's settings.
    pub(super) fn check_service(
        &self,
        name: &str,
        service: &ServiceConfig,
    ) -> Result<(), ConfigError> {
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
                Some(driver @ ("netft" | "scanner-files")) => Err(format!(
                    "the {driver} driver takes its settings from its device (devices.sensor.netft, \
                     devices.scanner.files)"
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
