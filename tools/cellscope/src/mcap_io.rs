//! `record`, `replay` and `info`: MCAP files (the format is [`crate::recording`]'s).

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use anyhow::Context;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{Wire, slice_from_bytes};
use serde_json::{Value, json};

use crate::recording::{self, Compression, Drain, RecordingFile};
use crate::topics::{Until, with_topic};

/// `record -o FILE [SERVICES…]`.
pub fn record(
    domain: &Domain,
    output: &Path,
    services: &[String],
    compression: Compression,
    until: &Until,
) -> anyhow::Result<()> {
    let mut metadata = BTreeMap::new();
    metadata.insert("domain".to_owned(), domain.name().to_owned());
    metadata.insert("recorder".to_owned(), "cellscope record".to_owned());
    metadata.insert("compression".to_owned(), compression.name().to_owned());
    let mut file = RecordingFile::create(output, compression, &metadata)?;
    let mut drain =
        Drain::start(domain, &format!("cellscope-record-{}", std::process::id()), services)?;
    let names: Vec<String> = if services.is_empty() {
        crate::topics::all().into_iter().map(str::to_owned).collect()
    } else {
        services.to_vec()
    };
    println!("{}", json!({ "ready": true, "services": names }));
    std::io::stdout().flush()?;
    let taken = recording::write_until(&mut drain, &mut file, |total| until.done(total))?;
    let path = file.path().display().to_string();
    let written = file.finish()?;
    let total: u64 = written.values().sum();
    let summary: Vec<Value> = written
        .iter()
        .map(|(s, n)| {
            let missing = taken.get(s).map_or(0, |t| t.missing);
            json!({ "service": s, "samples": n, "missing": missing })
        })
        .collect();
    let bytes = std::fs::metadata(output).map_or(0, |m| m.len());
    println!("{}", json!({ "recorded": total, "file": path, "bytes": bytes, "services": summary }));
    Ok(())
}

/// `info FILE`: the file's metadata, per channel its messages and bytes, and how much of a
/// cut file was recovered.
pub fn info(file: &Path, as_json: bool) -> anyhow::Result<()> {
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let recovered = recording::read(file, &bytes)?;
    let mut channels: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
    for message in &recovered.messages {
        let c = channels.entry(message.channel.topic.as_str()).or_default();
        c.0 += 1;
        c.1 += message.data.len() as u64;
    }
    let span = match (recovered.messages.first(), recovered.messages.last()) {
        (Some(a), Some(b)) => b.log_time.saturating_sub(a.log_time) as f64 * 1e-9,
        _ => 0.0,
    };
    let complete = recovered.cut.is_none();
    if as_json {
        let list: Vec<Value> = channels
            .iter()
            .map(|(t, (n, b))| json!({ "channel": t, "messages": n, "bytes": b }))
            .collect();
        println!(
            "{}",
            json!({ "file": file.display().to_string(), "bytes": bytes.len(),
                "complete": complete, "cut": recovered.cut, "messages": recovered.messages.len(),
                "span_s": span, "metadata": recovered.metadata, "channels": list })
        );
        return Ok(());
    }
    println!(
        "{}: {} bytes, {} messages over {span:.1} s",
        file.display(),
        bytes.len(),
        recovered.messages.len()
    );
    match &recovered.cut {
        None => println!("complete"),
        Some(why) => println!(
            "cut short ({why}): recovered {} messages up to its last complete chunk",
            recovered.messages.len()
        ),
    }
    for (key, value) in &recovered.metadata {
        println!("  {key}: {value}");
    }
    println!("{:<44} {:>10} {:>14}", "channel", "messages", "bytes (raw)");
    for (topic, (n, b)) in &channels {
        println!("{topic:<44} {n:>10} {b:>14}");
    }
    Ok(())
}

/// Publishes one recorded sample.
type Publish = Box<dyn FnMut(&[u8]) -> anyhow::Result<()>>;

/// `replay FILE`.
pub fn replay(
    domain: &Domain,
    file: &Path,
    speed: f64,
    only: &[String],
    into_live_cell: bool,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<()> {
    if !(speed.is_finite() && speed >= 0.0) {
        anyhow::bail!("--speed {speed}: give a factor ≥ 0 (0: as fast as possible)");
    }
    let bytes = std::fs::read(file).with_context(|| format!("cannot read {}", file.display()))?;
    let recovered = recording::read(file, &bytes)?;
    recording::say_recovered(file, &recovered);
    let node = sandcell_ipc::runtime::create_node(
        &format!("cellscope-replay-{}", std::process::id()),
        domain,
    )?;
    let mut samples = Vec::new();
    for message in &recovered.messages {
        let sample = recording::raw_sample(message)
            .with_context(|| format!("{}: at {} ns", file.display(), message.log_time))?;
        if let Some(sample) = sample
            && (only.is_empty() || only.iter().any(|s| s == sample.service))
        {
            samples.push(sample);
        }
    }
    let services: Vec<String> = samples
        .iter()
        .map(|s| s.service.to_owned())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    check_replay_target(domain, &node, &services, into_live_cell)?;
    let mut publishers: BTreeMap<String, Publish> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut first: Option<(u64, Instant)> = None;
    for sample in &samples {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        let service = sample.service;
        if !publishers.contains_key(service) {
            let publish = publisher(&node, service, sample.wire_type)?;
            publishers.insert(service.to_owned(), publish);
        }
        let (t0, wall0) = *first.get_or_insert((sample.log_time, Instant::now()));
        if speed > 0.0 {
            let due = wall0
                + Duration::from_secs_f64(sample.log_time.saturating_sub(t0) as f64 * 1e-9 / speed);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let publish = publishers.get_mut(service).expect("inserted above");
        publish(&sample.bytes).with_context(|| {
            format!("{}: a {service} message at {} ns", file.display(), sample.log_time)
        })?;
        *counts.entry(service.to_owned()).or_default() += 1;
    }
    if counts.is_empty() {
        anyhow::bail!(
            "{} holds no sandcell samples to replay{}",
            file.display(),
            if only.is_empty() { String::new() } else { format!(" of {}", only.join(", ")) }
        );
    }
    for (service, n) in &counts {
        println!("{}", json!({ "service": service, "replayed": n }));
    }
    Ok(())
}

/// Refuses a replay into a live cell: one whose supervisor is alive, or where a recorded
/// service has a publisher already. With `into_live_cell` a live cell is accepted, but never
/// for a command topic.
fn check_replay_target(
    domain: &Domain,
    node: &sandcell_ipc::port::CellNode,
    services: &[String],
    into_live_cell: bool,
) -> anyhow::Result<()> {
    use sandcell_ipc::nodes::{self, Liveness};
    let me = std::process::id() as i32;
    let alive: Vec<_> = nodes::list(domain)?
        .into_iter()
        .filter(|n| n.liveness == Liveness::Alive && n.pid != me)
        .collect();
    let mut published = Vec::new();
    for service in services {
        let counts = with_topic!(service, |t| t.port_counts(node)?, |t| t.port_counts(node)?);
        if let Ok(Some((publishers, _))) = counts
            && publishers > 0
        {
            published.push(service.as_str());
        }
    }
    let supervisor = alive.iter().find(|n| n.name == "supervisor");
    if supervisor.is_none() && published.is_empty() {
        return Ok(());
    }
    let cell = match supervisor {
        Some(s) => format!("cell {:?} runs there (its supervisor is pid {})", domain.name(), s.pid),
        None => format!(
            "{} already has a publisher there ({})",
            published.join(", "),
            alive
                .iter()
                .map(|n| format!("{} pid {}", n.name, n.pid))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let commands: Vec<&str> = services
        .iter()
        .map(String::as_str)
        .filter(|s| sandcell_ipc::services::COMMAND_TOPICS.contains(s))
        .collect();
    if !into_live_cell {
        anyhow::bail!(
            "domain {:?} is live: {cell}; a replay there would feed a running cell recorded \
             samples{}. Replay into a domain of its own (--domain NAME), or give \
             --into-live-cell to replay observations only",
            domain.name(),
            if commands.is_empty() {
                String::new()
            } else {
                format!(" and commands ({})", commands.join(", "))
            }
        );
    }
    if !commands.is_empty() {
        anyhow::bail!(
            "{} command the cell: never replayed into a live cell (domain {:?}: {cell}), \
             whatever the flags; name the services to replay with --service",
            commands.join(", "),
            domain.name()
        );
    }
    Ok(())
}

/// A publisher of `service` that checks the recorded type against this build's.
fn publisher(
    node: &sandcell_ipc::port::CellNode,
    service: &str,
    recorded_type: &str,
) -> anyhow::Result<Publish> {
    let mismatch = |expected: &str| {
        anyhow::anyhow!(
            "the recording's {service} carries {recorded_type:?}, this build's carries {expected:?}: \
             it cannot be replayed byte for byte"
        )
    };
    with_topic!(
        service,
        |topic| {
            if recorded_type != recording::topic_type(topic) {
                return Err(mismatch(recording::topic_type(topic)));
            }
            let mut tx = topic.sender(node)?;
            let service = topic.name;
            Box::new(move |bytes: &[u8]| {
                let value = Wire::from_bytes(bytes).ok_or_else(|| {
                    anyhow::anyhow!("{} bytes, not one {service} sample", bytes.len())
                })?;
                tx.send_verbatim(value)?;
                Ok(())
            }) as Publish
        },
        |topic| {
            let (header_type, _) = recording::slice_types(topic);
            if recorded_type != header_type {
                return Err(mismatch(header_type));
            }
            let mut tx = topic.sender(node)?;
            let service = topic.name;
            Box::new(move |bytes: &[u8]| {
                let corrupt =
                    || anyhow::anyhow!("a damaged {service} sample ({} bytes)", bytes.len());
                let (header, elements) = recording::split_slice(bytes).ok_or_else(corrupt)?;
                let header = Wire::from_bytes(header).ok_or_else(corrupt)?;
                let elements = slice_from_bytes(elements).ok_or_else(corrupt)?;
                tx.send_verbatim(header, &elements)?;
                Ok(())
            }) as Publish
        }
    )
}
