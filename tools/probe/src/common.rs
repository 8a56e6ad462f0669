//! What every probe command does the same way: start its process runtime and print its results
//! as JSON lines.

/// Prints one JSON line on stdout and flushes it (the reader may be waiting for it).
pub(crate) fn emit(value: &serde_json::Value) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{value}")?;
    out.flush()?;
    Ok(())
}

/// The process's runtime in the domain named by the environment.
pub(crate) fn start(service: &str) -> anyhow::Result<sandcell_ipc::runtime::Runtime> {
    let domain = sandcell_ipc::Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    Ok(sandcell_ipc::runtime::Runtime::start(sandcell_ipc::runtime::RuntimeOptions::new(
        service, domain,
    ))?)
}
