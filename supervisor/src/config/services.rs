//! The processes of a cell and how they are restarted (`[services.*]`).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

use serde::Deserialize;

/// The services built into the `sandcell` binary, as `builtin = "…"` names them.
pub const BUILTINS: &[&str] = &[
    "sim",
    "modeler",
    "planner",
    "controller",
    "inspector",
    "netft",
    "ethercat",
    "scanner-files",
    "scanner-ros2",
    "modbus",
    "gateway",
    "recorder",
];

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
