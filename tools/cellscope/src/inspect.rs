//! `nodes`, `services` and `state`.

use std::io::Write as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use sandcell_ipc::Domain;
use sandcell_ipc::nodes::Liveness;
use sandcell_ipc::port::port_counts;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{CELL_STATE, Pattern, catalogue};
use serde_json::json;

use sandcell_ipc::describe::Describe;

/// `nodes`: every node of the domain.
pub fn nodes(domain: &Domain, json: bool) -> anyhow::Result<()> {
    let mut nodes = sandcell_ipc::nodes::list(domain)?;
    nodes.sort_by(|a, b| a.name.cmp(&b.name).then(a.pid.cmp(&b.pid)));
    let mut out = std::io::stdout().lock();
    if !json {
        writeln!(out, "{:<28} {:>8}  {:<6}  executable", "node", "pid", "state")?;
    }
    for node in &nodes {
        let state = match node.liveness {
            Liveness::Alive => "alive",
            Liveness::Dead => "dead",
            Liveness::Inaccessible => "no access",
            Liveness::Undefined => "undefined",
        };
        if json {
            let line = json!({ "name": node.name, "pid": node.pid, "state": state, "executable": node.executable });
            writeln!(out, "{line}")?;
        } else {
            writeln!(out, "{:<28} {:>8}  {:<6}  {}", node.name, node.pid, state, node.executable)?;
        }
    }
    if !json && nodes.is_empty() {
        writeln!(out, "(no node in domain {:?}: is the cell running there?)", domain.name())?;
    }
    Ok(())
}

/// `services`: the catalogue with the ports each service has now.
pub fn services(domain: &Domain, json: bool) -> anyhow::Result<()> {
    let node = create_node(&format!("cellscope-services-{}", std::process::id()), domain)?;
    let mut out = std::io::stdout().lock();
    if !json {
        writeln!(out, "{:<34} {:<8} {:<44} {:>9}  qos", "service", "pattern", "payload", "ports")?;
    }
    for info in catalogue() {
        let counts = port_counts(&node, info.name)?;
        let (pattern, ports) = match info.pattern {
            Pattern::PublishSubscribe => {
                ("pub-sub", counts.map(|(p, s)| format!("{p} pub {s} sub")))
            }
            Pattern::RequestResponse => {
                ("req-rep", counts.map(|(c, s)| format!("{c} cli {s} srv")))
            }
        };
        let types = if info.element.is_empty() {
            info.payload.to_owned()
        } else if info.pattern == Pattern::PublishSubscribe {
            format!("{} + [{}]", info.payload, info.element)
        } else {
            format!("{} → {}", info.payload, info.element)
        };
        if json {
            let (a, b) = counts.unwrap_or((0, 0));
            let (ka, kb) = if info.pattern == Pattern::PublishSubscribe {
                ("publishers", "subscribers")
            } else {
                ("clients", "servers")
            };
            let line = json!({
                "name": info.name, "pattern": pattern, "payload": info.payload,
                "element": info.element, "qos": info.qos.to_string(), "open": counts.is_some(),
                ka: a, kb: b,
            });
            writeln!(out, "{line}")?;
        } else {
            let ports = ports.unwrap_or_else(|| "not open".into());
            writeln!(
                out,
                "{:<34} {:<8} {:<44} {:>9}  {}",
                info.name, pattern, types, ports, info.qos
            )?;
        }
    }
    Ok(())
}

/// `state`: the cell state, each time it changes (or once).
pub fn state(
    domain: &Domain,
    once: bool,
    json: bool,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<()> {
    let node = create_node(&format!("cellscope-state-{}", std::process::id()), domain)?;
    let rx = CELL_STATE.receiver(&node, 4)?;
    let mut out = std::io::stdout().lock();
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    let mut seen = false;
    while !stop.load(Ordering::Relaxed) {
        rx.wait(Duration::from_millis(100))?;
        while let Some(sample) = rx.receive()? {
            seen = true;
            let state = *sample.payload();
            if json {
                writeln!(out, "{}", state.json())?;
            } else {
                writeln!(out, "{}", state.describe())?;
            }
            out.flush()?;
            if once {
                return Ok(());
            }
        }
        if once && !seen && std::time::Instant::now() > deadline {
            anyhow::bail!(
                "no cell state in domain {:?} within 3 s: is `sandcell run` running there?",
                domain.name()
            );
        }
    }
    Ok(())
}
