//! The gateway's config file (`[services.gateway] config = "…"`): the Zenoh session, the
//! cell's name on the network, the streams and their rate, who may send commands, the ROS 2
//! mirror.

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// The 1 kHz streams' default forwarding rate, Hz.
pub const DEFAULT_STREAM_RATE_HZ: f64 = 100.0;
/// The fastest forwarding rate: every sample of a 1 kHz stream.
pub const MAX_STREAM_RATE_HZ: f64 = 1000.0;

/// The whole file.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct GatewayConfig {
    /// The cell's name on the network, the second part of every key (default: its domain).
    #[serde(default)]
    pub name: Option<String>,
    /// The Zenoh session.
    #[serde(default)]
    pub zenoh: ZenohConfig,
    /// What is forwarded, and how often.
    #[serde(default)]
    pub streams: StreamsConfig,
    /// Pause, resume, abort and reset from the network.
    #[serde(default)]
    pub commands: CommandsConfig,
    /// The standard streams as ROS 2 topics, in rmw_zenoh's conventions.
    #[serde(default)]
    pub ros2: Ros2Config,
}

/// Zenoh's role for this session.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// Talks to peers and routers it connects to or that connect to it.
    #[default]
    Peer,
    /// Talks through one router (or peer) it connects to.
    Client,
    /// Routes for others (a cell PC that is also the plant's router).
    Router,
}

impl Mode {
    /// Zenoh's name of the mode.
    pub fn name(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

/// The Zenoh session.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ZenohConfig {
    /// peer, client or router.
    #[serde(default)]
    pub mode: Mode,
    /// Endpoints to listen on (`tcp/0.0.0.0:7447`, `tls/…`).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Endpoints to connect to (the plant's router).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Multicast scouting (off: the session talks to the endpoints named, nothing else).
    #[serde(default)]
    pub multicast_scouting: bool,
    /// A link silent this long is dead, ms: a cell whose network goes away is seen lost by the
    /// plant within it (Zenoh's own default is 10 s).
    #[serde(default = "defaults::lease_ms")]
    pub lease_ms: u64,
    /// A whole Zenoh config (JSON5) to start from; the keys above override it.
    #[serde(default)]
    pub config_file: Option<PathBuf>,
    /// User and password authentication.
    #[serde(default)]
    pub auth: Option<AuthConfig>,
    /// TLS links (endpoints `tls/…`), with client certificates.
    #[serde(default)]
    pub tls: Option<TlsConfig>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            mode: Mode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: false,
            lease_ms: defaults::lease_ms(),
            config_file: None,
            auth: None,
            tls: None,
        }
    }
}

/// User and password authentication of Zenoh links.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct AuthConfig {
    /// The user this session presents when it connects.
    #[serde(default)]
    pub user: Option<String>,
    /// A file holding this session's password (one line).
    #[serde(default)]
    pub password_file: Option<PathBuf>,
    /// Who may open a link to this session: `user:password` lines. A listener with this file
    /// refuses a session that presents no credentials or wrong ones.
    #[serde(default)]
    pub users_file: Option<PathBuf>,
}

/// TLS on Zenoh links.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct TlsConfig {
    /// The certificate authority that signed the other side's certificates (PEM).
    pub root_ca: PathBuf,
    /// This session's certificate (PEM).
    pub certificate: PathBuf,
    /// This session's private key (PEM).
    pub private_key: PathBuf,
    /// Ask every session that connects for a certificate signed by `root-ca`; its common name
    /// is then who it is for `[commands] allow`.
    #[serde(default)]
    pub client_auth: bool,
}

/// The 1 kHz streams and what else is forwarded.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct StreamsConfig {
    /// Samples of each 1 kHz stream forwarded per second of cell time (1 … 1000).
    #[serde(default = "defaults::stream_rate_hz")]
    pub rate_hz: f64,
    /// The force sensor's wrench.
    #[serde(default = "defaults::yes")]
    pub wrench: bool,
    /// The robot's joint state.
    #[serde(default = "defaults::yes")]
    pub joint_state: bool,
    /// The controller's status.
    #[serde(default = "defaults::yes")]
    pub controller_status: bool,
    /// Keep the recent clouds for queries (and ROS 2's PointCloud2 topics).
    #[serde(default = "defaults::yes")]
    pub clouds: bool,
}

impl Default for StreamsConfig {
    fn default() -> Self {
        Self {
            rate_hz: DEFAULT_STREAM_RATE_HZ,
            wrench: true,
            joint_state: true,
            controller_status: true,
            clouds: true,
        }
    }
}

/// Commands from the network.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct CommandsConfig {
    /// Who may send them: users (`[zenoh.auth]`) or certificate common names
    /// (`[zenoh.tls] client-auth`). Empty: commands are off.
    #[serde(default)]
    pub allow: Vec<String>,
}

/// The ROS 2 mirror.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Ros2Config {
    /// Publish the standard streams as ROS 2 topics.
    #[serde(default)]
    pub enabled: bool,
    /// The ROS 2 domain id (`ROS_DOMAIN_ID`).
    #[serde(default)]
    pub domain_id: u32,
    /// The node's namespace (default: `/sandcell/<name>`).
    #[serde(default)]
    pub namespace: Option<String>,
}

mod defaults {
    pub fn lease_ms() -> u64 {
        1000
    }
    pub fn stream_rate_hz() -> f64 {
        super::DEFAULT_STREAM_RATE_HZ
    }
    pub fn yes() -> bool {
        true
    }
}

/// A config file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {message}")]
pub struct ConfigError {
    /// The file.
    pub file: String,
    /// What is wrong, and what to do.
    pub message: String,
}

impl GatewayConfig {
    /// Reads and checks a file; relative paths in it are taken from the file's folder.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let error = |message: String| ConfigError { file: path.display().to_string(), message };
        let text = std::fs::read_to_string(path).map_err(|e| error(format!("cannot read: {e}")))?;
        let mut config = Self::parse(&text).map_err(error)?;
        let base = path.parent().unwrap_or(Path::new("."));
        config.resolve(base);
        Ok(config)
    }

    /// Parses and checks the text of a file.
    pub fn parse(text: &str) -> Result<Self, String> {
        let config: Self = toml::from_str(text).map_err(|e| e.to_string())?;
        config.check()?;
        Ok(config)
    }

    fn check(&self) -> Result<(), String> {
        let rate = self.streams.rate_hz;
        if !(1.0..=MAX_STREAM_RATE_HZ).contains(&rate) {
            return Err(format!(
                "streams.rate-hz = {rate}: give 1 … {MAX_STREAM_RATE_HZ} (samples per second of \
                 cell time; 1000 forwards every sample)"
            ));
        }
        if let Some(name) = &self.name {
            crate::keys::check_cell_name(name).map_err(|e| format!("name: {e}"))?;
        }
        if self.zenoh.lease_ms < 100 {
            return Err(format!(
                "zenoh.lease-ms = {}: give at least 100 (a shorter lease drops links on a busy host)",
                self.zenoh.lease_ms
            ));
        }
        if let Some(auth) = &self.zenoh.auth
            && auth.user.is_some() != auth.password_file.is_some()
        {
            return Err("zenoh.auth: give user and password-file together".into());
        }
        if self.ros2.domain_id > 232 {
            return Err(format!("ros2.domain-id = {}: ROS 2 takes 0 … 232", self.ros2.domain_id));
        }
        if let Some(ns) = &self.ros2.namespace
            && !(ns.starts_with('/') && !ns.ends_with('/') || ns == "/")
        {
            return Err(format!(
                "ros2.namespace = {ns:?}: a ROS 2 namespace starts with '/' and does not end with one"
            ));
        }
        Ok(())
    }

    fn resolve(&mut self, base: &Path) {
        let resolve = |p: &mut PathBuf| {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        };
        if let Some(file) = &mut self.zenoh.config_file {
            resolve(file);
        }
        if let Some(auth) = &mut self.zenoh.auth {
            auth.password_file.as_mut().map(resolve);
            auth.users_file.as_mut().map(resolve);
        }
        if let Some(tls) = &mut self.zenoh.tls {
            resolve(&mut tls.root_ca);
            resolve(&mut tls.certificate);
            resolve(&mut tls.private_key);
        }
    }

    /// Why commands are refused, or `None` when they are on: someone is named, and the
    /// session authenticates who connects to it.
    pub fn commands_off_reason(&self) -> Option<String> {
        if self.commands.allow.is_empty() {
            return Some(
                "commands are off on this gateway: its [commands] allow names no one".into(),
            );
        }
        let users = self.zenoh.auth.as_ref().is_some_and(|a| a.users_file.is_some());
        let certificates = self.zenoh.tls.as_ref().is_some_and(|t| t.client_auth);
        if !(users || certificates) {
            return Some(
                "commands are off on this gateway: its Zenoh session authenticates no one \
                 (give [zenoh.auth] users-file, or [zenoh.tls] with client-auth = true)"
                    .into(),
            );
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_empty_file_is_a_peer_at_100_hz_with_commands_off() {
        let config = GatewayConfig::parse("").unwrap();
        assert_eq!(config.zenoh.mode, Mode::Peer);
        assert_eq!(config.streams.rate_hz, 100.0);
        assert!(config.commands_off_reason().unwrap().contains("names no one"));
    }

    #[test]
    fn commands_need_someone_named_and_an_authenticating_session() {
        let named = GatewayConfig::parse("[commands]\nallow = [\"operator\"]\n").unwrap();
        assert!(named.commands_off_reason().unwrap().contains("authenticates no one"));
        let on = GatewayConfig::parse(
            "[commands]\nallow = [\"operator\"]\n[zenoh.auth]\nusers-file = \"users.txt\"\n",
        )
        .unwrap();
        assert_eq!(on.commands_off_reason(), None);
    }

    #[test]
    fn bad_values_are_refused_naming_the_key() {
        for (text, key) in [
            ("[streams]\nrate-hz = 2000.0\n", "streams.rate-hz"),
            ("[zenoh]\nmode = \"master\"\n", "mode"),
            ("[zenoh]\nlease-ms = 10\n", "zenoh.lease-ms"),
            ("[zenoh.auth]\nuser = \"a\"\n", "zenoh.auth"),
            ("[ros2]\nnamespace = \"cell\"\n", "ros2.namespace"),
            ("name = \"a/b\"\n", "name"),
            ("[streams]\nwrenches = true\n", "wrenches"),
        ] {
            let error = GatewayConfig::parse(text).unwrap_err();
            assert!(error.contains(key), "{text}: {error}");
        }
    }
}
