//! `record` and `replay`: MCAP files.
//!
//! Every recorded service has two channels:
//! - `<service>`: JSON (`message_encoding = "json"`, a JSON Schema), every message decoded as
//!   `echo --json` prints it, so Foxglove plots any field; the clouds as `foxglove.PointCloud`
//!   (x, y, z, intensity as float32, 16 bytes a point), so Foxglove's 3D panel shows them;
//! - `<service>/raw`: the sample's bytes as they crossed shared memory
//!   (`message_encoding = "sandcell/raw"`, schema = the wire type's name), which `replay`
//!   publishes again byte for byte, stamps (sequence numbers and times) included.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant, SystemTime};

use anyhow::Context;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{Point, Stamped, Wire, slice_bytes, slice_from_bytes};
use sandcell_ipc::runtime::{create_node, mono_now_ns};
use serde_json::{Value, json};

use crate::topics::{Until, with_topic};
use sandcell_ipc::describe::{Describe, DescribeSlice, point_cloud_schema};

/// The message encoding of the raw channels.
pub const RAW_ENCODING: &str = "sandcell/raw";

fn wall_ns() -> u64 {
    SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// A recorded sample on its way to the file.
struct Entry {
    service: &'static str,
    seq: u64,
    publish_mono_ns: u64,
    received_mono_ns: u64,
    json: Value,
    raw: Vec<u8>,
}

/// Drains one subscription into the batch to write.
type Source = Box<dyn FnMut(&mut Vec<Entry>) -> anyhow::Result<()>>;

/// Channel ids of one service.
struct Channels {
    json: u16,
    raw: u16,
}

fn channels<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
    service: &str,
    wire_type: &str,
    element_type: Option<&str>,
) -> anyhow::Result<Channels> {
    let json = json_channel(writer, service, wire_type, element_type)?;
    let layout = match element_type {
        Some(element) => format!(
            "little-endian repr(C): u32 header length, the {wire_type} header, then [{element}]"
        ),
        None => format!("little-endian repr(C) {wire_type}"),
    };
    let raw_schema = writer.add_schema(wire_type, "sandcell/layout", layout.as_bytes())?;
    let mut metadata = BTreeMap::new();
    metadata.insert("sandcell.service".to_owned(), service.to_owned());
    metadata.insert("sandcell.type".to_owned(), wire_type.to_owned());
    if let Some(element) = element_type {
        metadata.insert("sandcell.element".to_owned(), element.to_owned());
    }
    let raw = writer.add_channel(raw_schema, &format!("{service}/raw"), RAW_ENCODING, &metadata)?;
    Ok(Channels { json, raw })
}

/// The JSON channel of a service (what `echo --json` prints, a cloud as `foxglove.PointCloud`).
pub(crate) fn json_channel<W: std::io::Write + std::io::Seek>(
    writer: &mut mcap::Writer<W>,
    service: &str,
    wire_type: &str,
    element_type: Option<&str>,
) -> anyhow::Result<u16> {
    let (schema_name, schema) = if element_type == Some(Point::wire_name()) {
        ("foxglove.PointCloud".to_owned(), point_cloud_schema())
    } else {
        let name = wire_type.replace('/', ".");
        let schema = json!({ "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": name, "type": "object" });
        (name, schema)
    };
    let json_schema =
        writer.add_schema(&schema_name, "jsonschema", schema.to_string().as_bytes())?;
    Ok(writer.add_channel(json_schema, service, "json", &BTreeMap::new())?)
}

/// Wall-clock time, ns since the Unix epoch.
pub(crate) fn wall_now_ns() -> u64 {
    wall_ns()
}

/// `record -o FILE [SERVICES…]`.
pub fn record(
    domain: &Domain,
    output: &Path,
    services: &[String],
    duration: Option<Duration>,
    count: Option<u64>,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<()> {
    let names: Vec<String> = if services.is_empty() {
        crate::topics::all().into_iter().map(str::to_owned).collect()
    } else {
        services.to_vec()
    };
    let node = create_node(&format!("cellscope-record-{}", std::process::id()), domain)?;
    let file = std::fs::File::create(output)
        .with_context(|| format!("cannot create the recording {}", output.display()))?;
    let mut writer = mcap::WriteOptions::new()
        .compression(None)
        .profile("sandcell")
        .create(std::io::BufWriter::new(file))?;
    let mut sources: Vec<Source> = Vec::new();
    let mut ids: BTreeMap<&'static str, Channels> = BTreeMap::new();
    for name in &names {
        with_topic!(
            name,
            |topic| {
                let rx = topic.receiver(&node, 1024)?;
                let service = topic.name;
                ids.insert(service, channels(&mut writer, service, topic_type(topic), None)?);
                sources.push(Box::new(move |out: &mut Vec<Entry>| {
                    while let Some(sample) = rx.receive()? {
                        let value = *sample.payload();
                        out.push(Entry {
                            service,
                            seq: value.stamp().seq,
                            publish_mono_ns: value.stamp().publish_mono_ns,
                            received_mono_ns: mono_now_ns(),
                            json: value.json(),
                            raw: value.as_bytes().to_vec(),
                        });
                    }
                    Ok(())
                }));
            },
            |topic| {
                let rx = topic.receiver(&node, 4)?;
                let service = topic.name;
                let (header_type, element_type) = slice_types(topic);
                ids.insert(
                    service,
                    channels(&mut writer, service, header_type, Some(element_type))?,
                );
                sources.push(Box::new(move |out: &mut Vec<Entry>| {
                    while let Some(sample) = rx.receive()? {
                        let header = *sample.user_header();
                        let elements = sample.payload();
                        let header_bytes = header.as_bytes();
                        let mut raw =
                            Vec::with_capacity(4 + header_bytes.len() + size_of_val(elements));
                        raw.extend_from_slice(&(header_bytes.len() as u32).to_le_bytes());
                        raw.extend_from_slice(header_bytes);
                        raw.extend_from_slice(slice_bytes(elements));
                        out.push(Entry {
                            service,
                            seq: header.stamp().seq,
                            publish_mono_ns: header.stamp().publish_mono_ns,
                            received_mono_ns: mono_now_ns(),
                            json: header.record_json(elements),
                            raw,
                        });
                    }
                    Ok(())
                }));
            }
        )?;
    }
    println!("{}", json!({ "ready": true, "services": names }));
    std::io::stdout().flush()?;
    let until = Until::new(count, duration, stop);
    let (mono0, wall0) = (mono_now_ns(), wall_ns());
    let mut written: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut total = 0u64;
    let mut batch = Vec::new();
    while !until.done(total) {
        std::thread::sleep(Duration::from_millis(1));
        for source in &mut sources {
            source(&mut batch)?;
        }
        for entry in batch.drain(..) {
            let Some(ch) = ids.get(entry.service) else { continue };
            let log_time = wall0 + entry.received_mono_ns.saturating_sub(mono0);
            let publish_time = log_time
                .saturating_sub(entry.received_mono_ns.saturating_sub(entry.publish_mono_ns));
            let header = |channel_id| mcap::records::MessageHeader {
                channel_id,
                sequence: entry.seq as u32,
                log_time,
                publish_time,
            };
            writer.write_to_known_channel(&header(ch.json), entry.json.to_string().as_bytes())?;
            writer.write_to_known_channel(&header(ch.raw), &entry.raw)?;
            *written.entry(entry.service).or_default() += 1;
            total += 1;
        }
    }
    writer.finish()?;
    let summary: Vec<Value> =
        written.iter().map(|(s, n)| json!({ "service": s, "samples": n })).collect();
    println!(
        "{}",
        json!({ "recorded": total, "file": output.display().to_string(), "services": summary })
    );
    Ok(())
}

fn topic_type<T: Wire>(_topic: &sandcell_ipc::services::Topic<T>) -> &'static str {
    T::wire_name()
}

fn slice_types<H: Wire, P: Wire>(
    _topic: &sandcell_ipc::services::SliceTopic<H, P>,
) -> (&'static str, &'static str) {
    (H::wire_name(), P::wire_name())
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
    let bad = |e: &dyn std::fmt::Display| {
        anyhow::anyhow!("{} is not a readable MCAP recording: {e}", file.display())
    };
    let node = create_node(&format!("cellscope-replay-{}", std::process::id()), domain)?;
    let services = recorded_services(&bytes, only).map_err(|e| bad(&e))?;
    check_replay_target(domain, &node, &services, into_live_cell)?;
    let mut publishers: BTreeMap<String, Publish> = BTreeMap::new();
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    let mut first: Option<(u64, Instant)> = None;
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| bad(&e))?;
    for message in stream {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            break;
        }
        let message = message.map_err(|e| bad(&e))?;
        if message.channel.message_encoding != RAW_ENCODING {
            continue;
        }
        let Some(service) = message.channel.metadata.get("sandcell.service") else { continue };
        if !only.is_empty() && !only.iter().any(|s| s == service) {
            continue;
        }
        let recorded_type =
            message.channel.metadata.get("sandcell.type").cloned().unwrap_or_default();
        if !publishers.contains_key(service) {
            let publish = publisher(&node, service, &recorded_type)?;
            publishers.insert(service.clone(), publish);
        }
        let (t0, wall0) = *first.get_or_insert((message.log_time, Instant::now()));
        if speed > 0.0 {
            let due = wall0
                + Duration::from_secs_f64(
                    message.log_time.saturating_sub(t0) as f64 * 1e-9 / speed,
                );
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let publish = publishers.get_mut(service).expect("inserted above");
        publish(&message.data).with_context(|| {
            format!("{}: a {service} message at {} ns", file.display(), message.log_time)
        })?;
        *counts.entry(service.clone()).or_default() += 1;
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

/// The services of a recording's raw channels that `only` (if not empty) names.
fn recorded_services(bytes: &[u8], only: &[String]) -> Result<Vec<String>, mcap::McapError> {
    let mut services = std::collections::BTreeSet::new();
    for message in mcap::MessageStream::new(bytes)? {
        let message = message?;
        if message.channel.message_encoding != RAW_ENCODING {
            continue;
        }
        if let Some(service) = message.channel.metadata.get("sandcell.service")
            && (only.is_empty() || only.contains(service))
        {
            services.insert(service.clone());
        }
    }
    Ok(services.into_iter().collect())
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
            if recorded_type != topic_type(topic) {
                return Err(mismatch(topic_type(topic)));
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
            let (header_type, _) = slice_types(topic);
            if recorded_type != header_type {
                return Err(mismatch(header_type));
            }
            let mut tx = topic.sender(node)?;
            let service = topic.name;
            Box::new(move |bytes: &[u8]| {
                let corrupt =
                    || anyhow::anyhow!("a damaged {service} sample ({} bytes)", bytes.len());
                let len = bytes.get(..4).ok_or_else(corrupt)?;
                let len = u32::from_le_bytes([len[0], len[1], len[2], len[3]]) as usize;
                let header =
                    bytes.get(4..4 + len).and_then(Wire::from_bytes).ok_or_else(corrupt)?;
                let elements = slice_from_bytes(&bytes[4 + len..]).ok_or_else(corrupt)?;
                tx.send_verbatim(header, &elements)?;
                Ok(())
            }) as Publish
        }
    )
}
