//! Zenoh sessions: the gateway's, from its config file, and a tool's, from the command line.

use std::path::Path;

use serde_json::json;

use crate::config::GatewayConfig;
use crate::keys::CellKeys;

/// A session that cannot be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A file the config names cannot be read.
    #[error("cannot read {file}: {detail}")]
    File {
        /// The file.
        file: String,
        /// Why.
        detail: String,
    },
    /// Zenoh refused a setting.
    #[error("Zenoh refused the setting {key} = {value}: {detail}")]
    Setting {
        /// Zenoh's key.
        key: String,
        /// The value.
        value: String,
        /// Zenoh's reason.
        detail: String,
    },
    /// The session did not open (an endpoint taken or unreachable, credentials refused).
    #[error("cannot open the Zenoh session ({what}): {detail}")]
    Open {
        /// Mode and endpoints.
        what: String,
        /// Zenoh's reason.
        detail: String,
    },
}

fn set(
    config: &mut zenoh::Config,
    key: &str,
    value: serde_json::Value,
) -> Result<(), SessionError> {
    let text = value.to_string();
    config.insert_json5(key, &text).map_err(|e| SessionError::Setting {
        key: key.to_owned(),
        value: text,
        detail: e.to_string(),
    })
}

fn read_secret(path: &Path) -> Result<String, SessionError> {
    let text = std::fs::read_to_string(path).map_err(|e| SessionError::File {
        file: path.display().to_string(),
        detail: e.to_string(),
    })?;
    Ok(text.trim_end_matches(['\n', '\r']).to_owned())
}

fn path_text(path: &Path) -> serde_json::Value {
    json!(path.display().to_string())
}

/// The gateway's session config: mode, endpoints, lease, authentication, TLS, and the access
/// control that keeps the cell's commands to the names `[commands] allow` lists.
pub fn gateway_config(
    config: &GatewayConfig,
    keys: &CellKeys,
) -> Result<zenoh::Config, SessionError> {
    let z = &config.zenoh;
    let mut session = match &z.config_file {
        Some(file) => zenoh::Config::from_file(file).map_err(|e| SessionError::File {
            file: file.display().to_string(),
            detail: e.to_string(),
        })?,
        None => zenoh::Config::default(),
    };
    set(&mut session, "mode", json!(z.mode.name()))?;
    if !z.listen.is_empty() {
        set(&mut session, "listen/endpoints", json!(z.listen))?;
    }
    if !z.connect.is_empty() {
        set(&mut session, "connect/endpoints", json!(z.connect))?;
    }
    set(&mut session, "scouting/multicast/enabled", json!(z.multicast_scouting))?;
    set(&mut session, "transport/link/tx/lease", json!(z.lease_ms))?;
    if let Some(auth) = &z.auth {
        if let (Some(user), Some(file)) = (&auth.user, &auth.password_file) {
            set(&mut session, "transport/auth/usrpwd/user", json!(user))?;
            set(&mut session, "transport/auth/usrpwd/password", json!(read_secret(file)?))?;
        }
        if let Some(file) = &auth.users_file {
            // Read here so that a missing file is named at start, not at the first link.
            read_secret(file)?;
            set(&mut session, "transport/auth/usrpwd/dictionary_file", path_text(file))?;
        }
    }
    if let Some(tls) = &z.tls {
        for file in [&tls.root_ca, &tls.certificate, &tls.private_key] {
            read_secret(file)?;
        }
        set(&mut session, "transport/link/tls/root_ca_certificate", path_text(&tls.root_ca))?;
        set(&mut session, "transport/link/tls/listen_certificate", path_text(&tls.certificate))?;
        set(&mut session, "transport/link/tls/listen_private_key", path_text(&tls.private_key))?;
        set(&mut session, "transport/link/tls/connect_certificate", path_text(&tls.certificate))?;
        set(&mut session, "transport/link/tls/connect_private_key", path_text(&tls.private_key))?;
        set(&mut session, "transport/link/tls/enable_mtls", json!(tls.client_auth))?;
    }
    if config.commands_off_reason().is_none() {
        set(&mut session, "access_control", command_access(config, keys))?;
    }
    Ok(session)
}

/// The access control of a gateway whose commands are on: every message is allowed but a
/// command query, which only the subjects `[commands] allow` names may send. Zenoh judges the
/// neighbour that hands a query on: a command must come over a link to the gateway itself (or
/// a router must carry the same rule).
fn command_access(config: &GatewayConfig, keys: &CellKeys) -> serde_json::Value {
    let commands = keys.command("**");
    let mut subjects = vec![json!({ "id": "everyone" })];
    if config.zenoh.auth.as_ref().is_some_and(|a| a.users_file.is_some()) {
        subjects.push(json!({ "id": "commanders-by-user", "usernames": config.commands.allow }));
    }
    if config.zenoh.tls.as_ref().is_some_and(|t| t.client_auth) {
        subjects.push(
            json!({ "id": "commanders-by-certificate", "cert_common_names": config.commands.allow }),
        );
    }
    let commanders: Vec<_> =
        subjects.iter().skip(1).map(|s| s["id"].as_str().unwrap_or_default().to_owned()).collect();
    json!({
        "enabled": true,
        "default_permission": "allow",
        "rules": [
            { "id": "commands-denied", "messages": ["query"], "flows": ["ingress"],
              "permission": "deny", "key_exprs": [commands] },
            { "id": "commands-allowed", "messages": ["query"], "flows": ["ingress"],
              "permission": "allow", "key_exprs": [commands] },
        ],
        "subjects": subjects,
        "policies": [
            { "id": "others", "rules": ["commands-denied"], "subjects": ["everyone"] },
            { "id": "commanders", "rules": ["commands-allowed"], "subjects": commanders },
        ],
    })
}

/// A session of `mode` to `connect`, listening on `listen`, no scouting.
pub fn plain_config(
    mode: crate::config::Mode,
    connect: &[String],
    listen: &[String],
) -> Result<zenoh::Config, SessionError> {
    let mut session = zenoh::Config::default();
    set(&mut session, "mode", json!(mode.name()))?;
    if !connect.is_empty() {
        set(&mut session, "connect/endpoints", json!(connect))?;
    }
    if !listen.is_empty() {
        set(&mut session, "listen/endpoints", json!(listen))?;
    }
    set(&mut session, "scouting/multicast/enabled", json!(false))?;
    Ok(session)
}

/// How long a tool tries to reach its endpoint, ms.
pub const CONNECT_TIMEOUT_MS: u64 = 5000;

/// How a tool joins the network.
#[derive(Debug, Clone, Default)]
pub struct ToolSession {
    /// Endpoints to connect to (a router, or a gateway's listen endpoint).
    pub connect: Vec<String>,
    /// The user to present (with `password_file`).
    pub user: Option<String>,
    /// The file holding the user's password.
    pub password_file: Option<std::path::PathBuf>,
}

impl ToolSession {
    /// A client session to the endpoints, with the credentials if given.
    pub fn config(&self) -> Result<zenoh::Config, SessionError> {
        let mut session = plain_config(crate::config::Mode::Client, &self.connect, &[])?;
        // A router starting or restarting is waited for a few seconds, tried every 200 ms.
        set(&mut session, "connect/timeout_ms", json!(CONNECT_TIMEOUT_MS))?;
        set(
            &mut session,
            "connect/retry",
            json!({ "period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2 }),
        )?;
        if let (Some(user), Some(file)) = (&self.user, &self.password_file) {
            set(&mut session, "transport/auth/usrpwd/user", json!(user))?;
            set(&mut session, "transport/auth/usrpwd/password", json!(read_secret(file)?))?;
        }
        Ok(session)
    }

    /// Opens the session.
    pub fn open(&self) -> Result<zenoh::Session, SessionError> {
        let what = format!(
            "a client of {}, tried for {} s: is a router or a gateway listening there, and \
             are the credentials right?",
            self.connect.join(", "),
            CONNECT_TIMEOUT_MS / 1000
        );
        open(self.config()?, &what)
    }
}

/// Opens a session, naming `what` (mode and endpoints) in the error.
pub fn open(config: zenoh::Config, what: &str) -> Result<zenoh::Session, SessionError> {
    use zenoh::Wait as _;
    zenoh::open(config)
        .wait()
        .map_err(|e| SessionError::Open { what: what.to_owned(), detail: e.to_string() })
}

/// Runs a Zenoh router on `listen` until SIGTERM/SIGINT.
pub fn run_router(listen: &[String]) -> anyhow::Result<()> {
    sandcell_ipc::runtime::init_logging("router");
    let stop = sandcell_ipc::runtime::install_shutdown_flag()
        .map_err(|e| anyhow::anyhow!("installing the SIGINT/SIGTERM handlers: {e}"))?;
    let config = plain_config(crate::config::Mode::Router, &[], listen)?;
    let what = format!("router listening on [{}]", listen.join(", "));
    let session = open(config, &what)?;
    tracing::info!(zid = %session.zid(), "{what}");
    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    use zenoh::Wait as _;
    session.close().wait().map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
    Ok(())
}
