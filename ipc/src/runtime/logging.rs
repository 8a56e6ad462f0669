//! `tracing` set-up, the same for every process.

use tracing_subscriber::EnvFilter;

/// Environment variable with the log filter (`tracing_subscriber` syntax, e.g.
/// `info,sandcell_ipc=debug`); default `info`.
pub const LOG_ENV: &str = "SANDCELL_LOG";

/// Sends this process's logs to stderr, each line tagged with the process's service name (the
/// supervisor keeps every service's stderr in its own log file). Calling it again is harmless.
pub fn init_logging(service: &str) {
    // Colours only on a terminal: the supervisor keeps a service's stderr in a log file.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    install(service, std::io::stderr, ansi);
}

/// Like [`init_logging`], to the end of the file at `path` (created with its folder) instead of
/// stderr: for a process whose console shows something else (the supervisor's progress).
pub fn init_logging_to_file(service: &str, path: &std::path::Path) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let file = std::fs::OpenOptions::new().create(true).append(true).open(path)?;
    install(service, std::sync::Mutex::new(file), false);
    Ok(())
}

fn install<W>(service: &str, writer: W, ansi: bool)
where
    W: for<'w> tracing_subscriber::fmt::MakeWriter<'w> + Send + Sync + 'static,
{
    let filter = EnvFilter::try_from_env(LOG_ENV).unwrap_or_else(|_| EnvFilter::new("info"));
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        .with_ansi(ansi)
        .with_target(false)
        // A log that cannot be written (a full disk) loses its lines, nothing else: no message
        // per lost line on stderr, which is the same file for a service and the operator's
        // console for the supervisor.
        .log_internal_errors(false)
        .try_init()
        .is_ok();
    // iceoryx2 logs through its own logger; keep it to warnings and above unless asked.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Warn);
    if installed {
        tracing::debug!(service, "logging started");
    }
}
