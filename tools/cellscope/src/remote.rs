//! cellscope across the network: a cell's gateway on Zenoh instead of its shared memory.
//! `state`, `echo` and `hz` read what the gateway publishes; `plant` shows every cell on the
//! network; `command`, `journal` and `cloud` ask a gateway's queryables.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use sandcell_gateway::keys::{self, CellKeys};
use sandcell_gateway::session::ToolSession;
use sandcell_ipc::describe::text;
use sandcell_ipc::msg::Stamp;
use serde_json::{Value, json};
use zenoh::Wait as _;
use zenoh::sample::SampleKind;

use crate::hz::Rate;
use crate::topics::Until;

/// A cell on the network is lost when its token goes or its state is this old (it comes at
/// 2 Hz).
pub const LOST_AFTER: Duration = Duration::from_secs(2);

/// How long a query waits for its replies.
const QUERY_TIMEOUT: Duration = Duration::from_secs(10);

/// The remote side of a command: a session, and the cell it is about.
#[derive(Debug)]
pub struct Remote {
    session: zenoh::Session,
    cell: Option<CellKeys>,
}

impl Remote {
    /// Joins the network; `cell` names the cell the command is about.
    pub fn open(tool: &ToolSession, cell: Option<&str>) -> anyhow::Result<Self> {
        let cell = cell.map(CellKeys::new).transpose().map_err(anyhow::Error::msg)?;
        Ok(Self { session: tool.open()?, cell })
    }

    fn keys(&self) -> anyhow::Result<&CellKeys> {
        self.cell.as_ref().ok_or_else(|| {
            anyhow::anyhow!("name the cell: --cell NAME (`cellscope --zenoh … plant` lists them)")
        })
    }

    fn subscribe(
        &self,
        key: &str,
    ) -> anyhow::Result<
        zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    > {
        self.session
            .declare_subscriber(key.to_owned())
            .wait()
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))
    }

    /// `state`: the cell state as its gateway publishes it.
    pub fn state(&self, once: bool, json: bool, stop: &Arc<AtomicBool>) -> anyhow::Result<()> {
        let keys = self.keys()?;
        let sub = self.subscribe(&keys.cell_state())?;
        let mut out = std::io::stdout().lock();
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut last: Option<Value> = None;
        while !stop.load(Ordering::Relaxed) {
            match sub.recv_timeout(Duration::from_millis(100)) {
                Ok(Some(sample)) => {
                    let value = parse(&sample)?;
                    let mut unstamped = value.clone();
                    unstamped.as_object_mut().map(|o| o.remove("stamp"));
                    // The gateway repeats the state at 2 Hz; print it when it changes.
                    if last.as_ref() == Some(&unstamped) {
                        continue;
                    }
                    last = Some(unstamped);
                    writeln!(out, "{}", if json { value.to_string() } else { state_text(&value) })?;
                    out.flush()?;
                    if once {
                        return Ok(());
                    }
                }
                Ok(None) if once && last.is_none() && Instant::now() > deadline => {
                    anyhow::bail!(
                        "no cell state from cell {:?} within 5 s: is its gateway on this network?",
                        keys.cell()
                    )
                }
                Ok(None) => {}
                Err(e) => anyhow::bail!("the subscription ended: {e}"),
            }
        }
        Ok(())
    }

    /// `echo SERVICE`: a mirrored topic's samples as the gateway forwards them.
    pub fn echo(&self, service: &str, json: bool, until: &Until) -> anyhow::Result<()> {
        let key = self.topic_key(service)?;
        let sub = self.subscribe(&key)?;
        let mut out = std::io::BufWriter::new(std::io::stdout().lock());
        let mut seen = 0;
        while !until.done(seen) {
            let Some(sample) =
                sub.recv_timeout(Duration::from_millis(50)).map_err(anyhow::Error::msg)?
            else {
                continue;
            };
            seen += 1;
            let value = parse(&sample)?;
            let line = if json { value.to_string() } else { text(&value) };
            if writeln!(out, "{line}").and_then(|()| out.flush()).is_err() {
                break;
            }
        }
        Ok(())
    }

    fn topic_key(&self, service: &str) -> anyhow::Result<String> {
        self.keys()?.topic(service).ok_or_else(|| {
            anyhow::anyhow!(
                "{service} is not on the network: a gateway publishes {}",
                keys::MIRRORED.join(", ")
            )
        })
    }

    /// `hz SERVICE`: the rate at which the gateway's samples arrive here (the 1 kHz streams
    /// at the gateway's rate), their periods and the gaps in what it forwarded.
    pub fn hz(
        &self,
        service: &str,
        window: Duration,
        json: bool,
        until: &Until,
    ) -> anyhow::Result<()> {
        let key = self.topic_key(service)?;
        let sub = self.subscribe(&key)?;
        let mut out = std::io::stdout().lock();
        let mut report = |mut value: Value| {
            // Two machines' clocks: the latency is not measured here.
            value.as_object_mut().map(|o| o.remove("latency_ms"));
            value["over"] = json!("zenoh");
            let text = if json { value.to_string() } else { hz_line(&value) };
            let _ = writeln!(out, "{text}");
        };
        let (mut total, mut current) = (Rate::default(), Rate::default());
        let mut window_end = Instant::now() + window;
        let mut seq = 0;
        let started = Instant::now();
        while !until.done(0) {
            if let Some(sample) =
                sub.recv_timeout(Duration::from_millis(5)).map_err(anyhow::Error::msg)?
            {
                seq += 1;
                let now = started.elapsed().as_nanos() as u64;
                let stamp = Stamp { seq, cell_time_ns: 0, publish_mono_ns: now };
                let _ = parse(&sample)?;
                total.add(&stamp, now);
                current.add(&stamp, now);
            }
            if Instant::now() >= window_end {
                report(current.json(service));
                current = current.next_window();
                window_end += window;
            }
        }
        let mut summary = total.json(service);
        summary["total"] = json!(true);
        report(summary);
        Ok(())
    }

    /// `record -o FILE [SERVICES…]`: the mirrored topics (every one if none is named) as the
    /// gateway forwards them, to an MCAP file: one JSON channel per service, as a local
    /// recording's (without the raw channels: the network carries JSON). A message's log and
    /// publish times are its arrival here (the cell's clocks are another machine's).
    pub fn record(&self, output: &Path, services: &[String], until: &Until) -> anyhow::Result<()> {
        let names: Vec<String> = if services.is_empty() {
            keys::MIRRORED.iter().map(|s| (*s).to_owned()).collect()
        } else {
            services.to_vec()
        };
        let (tx, arrivals) = crossbeam_channel::bounded::<(usize, Vec<u8>, u64)>(65_536);
        let file = std::fs::File::create(output)
            .with_context(|| format!("cannot create the recording {}", output.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("sandcell")
            .create(std::io::BufWriter::new(file))?;
        let mut channels = Vec::new();
        let mut subscribers = Vec::new();
        for (index, name) in names.iter().enumerate() {
            let key = self.topic_key(name)?;
            let info = sandcell_ipc::services::lookup(name)
                .ok_or_else(|| anyhow::anyhow!("unknown service {name:?}"))?;
            channels.push(crate::recording::json_channel(
                &mut writer,
                name,
                info.payload,
                &BTreeMap::new(),
            )?);
            let tx = tx.clone();
            subscribers.push(
                self.session
                    .declare_subscriber(key.clone())
                    .callback(move |sample| {
                        let bytes = sample.payload().to_bytes().into_owned();
                        // A full queue (the file cannot keep up) drops the sample.
                        let _ = tx.try_send((index, bytes, crate::recording::wall_now_ns()));
                    })
                    .wait()
                    .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?,
            );
        }
        println!("{}", json!({ "ready": true, "services": names, "over": "zenoh" }));
        let mut written = vec![0u64; names.len()];
        let mut total = 0;
        while !until.done(total) {
            let Ok((index, bytes, at)) = arrivals.recv_timeout(Duration::from_millis(20)) else {
                continue;
            };
            let seq = serde_json::from_slice::<Value>(&bytes)
                .ok()
                .and_then(|v| v["stamp"]["seq"].as_u64())
                .unwrap_or(0);
            let header = mcap::records::MessageHeader {
                channel_id: channels[index],
                sequence: seq as u32,
                log_time: at,
                publish_time: at,
            };
            writer.write_to_known_channel(&header, &bytes)?;
            written[index] += 1;
            total += 1;
        }
        drop(subscribers);
        writer.finish()?;
        let summary: Vec<Value> = names
            .iter()
            .zip(&written)
            .map(|(s, n)| json!({ "service": s, "samples": n }))
            .collect();
        println!(
            "{}",
            json!({ "recorded": total, "file": output.display().to_string(), "services": summary })
        );
        Ok(())
    }

    /// `top`: the dashboard of the cell, from what its gateway publishes: the job, every
    /// service's heartbeat (loop rate from its ticks, missed ticks, longest tick, restarts,
    /// health), the streams as they arrive here (at the gateway's rate).
    pub fn top(
        &self,
        refresh: Duration,
        frames: Option<u32>,
        stop: &Arc<AtomicBool>,
    ) -> anyhow::Result<()> {
        use sandcell_ipc::services::HEARTBEAT;
        let keys = self.keys()?;
        let states = self.subscribe(&keys.cell_state())?;
        let beats = self.subscribe(&self.topic_key(HEARTBEAT.name)?)?;
        let mut streams = Vec::new();
        for name in keys::STREAMS {
            streams.push((name, self.subscribe(&self.topic_key(name)?)?));
        }
        let cell_name = keys.cell().to_owned();
        let mut cell: Option<Value> = None;
        let mut table: BTreeMap<u64, (Value, Instant, f64)> = BTreeMap::new();
        let mut rates: BTreeMap<&str, (Rate, u64)> = BTreeMap::new();
        let started = Instant::now();
        crate::top::show(
            |refresh| {
                for (rate, _) in rates.values_mut() {
                    *rate = rate.next_window();
                }
                let end = Instant::now() + refresh;
                while Instant::now() < end {
                    std::thread::sleep(Duration::from_millis(2));
                    while let Ok(Some(sample)) = states.try_recv() {
                        cell = parse(&sample).ok();
                    }
                    while let Ok(Some(sample)) = beats.try_recv() {
                        let Ok(beat) = parse(&sample) else { continue };
                        let (pid, ticks) = (
                            beat["pid"].as_u64().unwrap_or(0),
                            beat["ticks"].as_u64().unwrap_or(0),
                        );
                        let now = Instant::now();
                        let rate = match table.get(&pid) {
                            Some((old, at, _)) if ticks >= old["ticks"].as_u64().unwrap_or(0) => {
                                (ticks - old["ticks"].as_u64().unwrap_or(0)) as f64
                                    / now.duration_since(*at).as_secs_f64().max(1e-3)
                            }
                            Some((_, _, rate)) => *rate,
                            None => 0.0,
                        };
                        table.insert(pid, (beat, now, rate));
                    }
                    for (name, sub) in &streams {
                        while let Ok(Some(_)) = sub.try_recv() {
                            let (rate, seq) = rates.entry(*name).or_default();
                            *seq += 1;
                            let now = started.elapsed().as_nanos() as u64;
                            rate.add(
                                &Stamp { seq: *seq, cell_time_ns: 0, publish_mono_ns: now },
                                now,
                            );
                        }
                    }
                }
                table.retain(|_, (_, at, _)| at.elapsed() < Duration::from_secs(5));
                Ok(top_screen(&cell_name, cell.as_ref(), &table, &rates))
            },
            refresh,
            frames,
            stop,
        )
    }

    /// `command NAME`: a command to the cell's supervisor, through its gateway.
    pub fn command(&self, command: &str) -> anyhow::Result<String> {
        if !keys::COMMANDS.contains(&command) {
            anyhow::bail!("{command:?} is no command: give one of {}", keys::COMMANDS.join(", "));
        }
        let keys = self.keys()?;
        let key = keys.command(command);
        match self.query(&key)? {
            Some(Ok(bytes)) => {
                let value: Value = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
                Ok(format!(
                    "{} (state {})",
                    value["message"].as_str().unwrap_or_default(),
                    value["state"].as_str().unwrap_or("unknown")
                ))
            }
            Some(Err(reason)) => {
                let value: Value = serde_json::from_str(&reason).unwrap_or(Value::Null);
                match value["message"].as_str() {
                    Some(message) => anyhow::bail!(
                        "refused in state {}: {message}",
                        value["state"].as_str().unwrap_or("unknown")
                    ),
                    None => anyhow::bail!("refused: {reason}"),
                }
            }
            None => anyhow::bail!(
                "no answer from cell {:?} to {command} within {QUERY_TIMEOUT:?}: its gateway is not \
                 on this network, or its access control dropped the command (a command is taken \
                 only from a user the gateway's [commands] allow names, over a link to the \
                 gateway itself)",
                keys.cell()
            ),
        }
    }

    /// `journal`: the cell's whole journal, one record per line.
    pub fn journal(&self) -> anyhow::Result<Vec<u8>> {
        let keys = self.keys()?;
        match self.query(&keys.journal())? {
            Some(Ok(bytes)) => Ok(bytes),
            Some(Err(reason)) => anyhow::bail!("the gateway has no journal: {reason}"),
            None => anyhow::bail!(
                "no answer from cell {:?}: is its gateway on this network?",
                keys.cell()
            ),
        }
    }

    /// `cloud WHICH`: a cloud as PCD bytes.
    pub fn cloud(&self, which: &str, output: &Path) -> anyhow::Result<usize> {
        let keys = self.keys()?;
        match self.query(&keys.cloud(which))? {
            Some(Ok(bytes)) => {
                std::fs::write(output, &bytes)
                    .with_context(|| format!("cannot write {}", output.display()))?;
                Ok(bytes.len())
            }
            Some(Err(reason)) => anyhow::bail!("{reason}"),
            None => anyhow::bail!(
                "no answer from cell {:?}: is its gateway on this network?",
                keys.cell()
            ),
        }
    }

    /// The first reply to a query: its bytes, or the error it was answered with; `None` if
    /// nothing answered.
    fn query(&self, key: &str) -> anyhow::Result<Option<Result<Vec<u8>, String>>> {
        let replies = self
            .session
            .get(key)
            .timeout(QUERY_TIMEOUT)
            .wait()
            .map_err(|e| anyhow::anyhow!("querying {key}: {e}"))?;
        let Ok(reply) = replies.recv() else { return Ok(None) };
        Ok(Some(match reply.result() {
            Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
            Err(error) => Err(error
                .payload()
                .try_to_string()
                .map_or_else(|_| "an error reply that is not text".to_owned(), |s| s.into_owned())),
        }))
    }

    /// `plant`: every cell on the network, redrawn every `refresh`.
    pub fn plant(
        &self,
        refresh: Duration,
        frames: Option<u32>,
        json: bool,
        stop: &Arc<AtomicBool>,
    ) -> anyhow::Result<()> {
        let tokens = self
            .session
            .liveliness()
            .declare_subscriber(keys::ALL_ALIVE)
            .history(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("watching the cells' tokens: {e}"))?;
        let states = self.subscribe(keys::ALL_CELL_STATES)?;
        let journals = self.subscribe(keys::ALL_JOURNALS)?;
        let mut plant = Plant::default();
        let mut out = std::io::stdout().lock();
        let mut drawn = 0;
        let mut next = Instant::now() + refresh;
        while !stop.load(Ordering::Relaxed) && frames.is_none_or(|f| drawn < f) {
            let now = Instant::now();
            while let Ok(Some(sample)) = tokens.try_recv() {
                if let Some(cell) = keys::cell_of(sample.key_expr().as_str()) {
                    plant.token(cell, sample.kind() == SampleKind::Put, now);
                }
            }
            while let Ok(Some(sample)) = states.try_recv() {
                if let (Some(cell), Ok(value)) =
                    (keys::cell_of(sample.key_expr().as_str()), parse(&sample))
                {
                    plant.state(cell, value, now);
                }
            }
            while let Ok(Some(sample)) = journals.try_recv() {
                if let (Some(cell), Ok(value)) =
                    (keys::cell_of(sample.key_expr().as_str()), parse(&sample))
                {
                    plant.record(cell, &value);
                }
            }
            if now >= next {
                let view = plant.view(now);
                if json {
                    writeln!(out, "{view}")?;
                } else {
                    writeln!(out, "{}", plant_text(&view))?;
                }
                out.flush()?;
                drawn += 1;
                next += refresh;
            }
            std::thread::sleep(Duration::from_millis(20).min(refresh));
        }
        Ok(())
    }
}

fn parse(sample: &zenoh::sample::Sample) -> anyhow::Result<Value> {
    serde_json::from_slice(&sample.payload().to_bytes())
        .with_context(|| format!("a sample on {} is not JSON", sample.key_expr()))
}

/// What the plant view knows of one cell.
#[derive(Debug, Default)]
struct CellView {
    alive: bool,
    last_state: Option<(Value, Instant)>,
    lost_since: Option<Instant>,
    faces_done: u64,
    last_incident: Option<String>,
    batch: Option<String>,
}

/// Every cell seen.
#[derive(Debug, Default)]
struct Plant {
    cells: BTreeMap<String, CellView>,
}

impl Plant {
    fn token(&mut self, cell: &str, alive: bool, now: Instant) {
        let view = self.cells.entry(cell.to_owned()).or_default();
        view.alive = alive;
        if !alive {
            view.lost_since.get_or_insert(now);
        }
    }

    fn state(&mut self, cell: &str, value: Value, now: Instant) {
        let view = self.cells.entry(cell.to_owned()).or_default();
        view.last_state = Some((value, now));
    }

    fn record(&mut self, cell: &str, value: &Value) {
        let view = self.cells.entry(cell.to_owned()).or_default();
        match value["record"].as_str() {
            Some("face_done") => view.faces_done += 1,
            Some("incident") => {
                view.last_incident = Some(format!(
                    "{}: {}",
                    value["service"].as_str().unwrap_or("?"),
                    value["what"].as_str().unwrap_or("?")
                ));
            }
            Some("batch_started") => {
                view.faces_done = 0;
                view.batch = Some(format!("{} objects", value["objects"]));
            }
            Some("batch_ended") => {
                view.batch = Some(format!("ended: {}", value["how"].as_str().unwrap_or("?")));
            }
            _ => {}
        }
    }

    fn view(&mut self, now: Instant) -> Value {
        let cells: Vec<Value> = self
            .cells
            .iter_mut()
            .map(|(name, view)| {
                let fresh = view
                    .last_state
                    .as_ref()
                    .is_some_and(|(_, at)| now.duration_since(*at) < LOST_AFTER);
                let up = view.alive && fresh;
                if up {
                    view.lost_since = None;
                } else {
                    view.lost_since.get_or_insert(now);
                }
                let state = view.last_state.as_ref().map(|(s, _)| s);
                let field = |k: &str| state.map_or(Value::Null, |s| s[k].clone());
                let services: Vec<Value> = state
                    .and_then(|s| s["services"].as_array())
                    .map(|list| {
                        list.iter()
                            .map(|s| json!({ "name": s["name"], "health": s["health"], "restarts": s["restarts"] }))
                            .collect()
                    })
                    .unwrap_or_default();
                json!({
                    "cell": name,
                    "status": if up { "up" } else { "lost" },
                    "lost_for_s": view.lost_since.map(|t| now.duration_since(t).as_secs_f64()),
                    "state": field("state"),
                    "object": field("object"), "objects": field("objects"),
                    "face_id": field("face_id"), "face_position": field("face_position"),
                    "faces": field("faces"), "attempt": field("attempt"), "fault": field("fault"),
                    "faces_done": view.faces_done,
                    "batch": view.batch,
                    "last_incident": view.last_incident,
                    "services": services,
                })
            })
            .collect();
        json!({ "cells": cells })
    }
}

fn top_screen(
    cell_name: &str,
    cell: Option<&Value>,
    beats: &BTreeMap<u64, (Value, Instant, f64)>,
    rates: &BTreeMap<&str, (Rate, u64)>,
) -> crate::top::Screen {
    let job = match cell {
        Some(state) => state_text(state).lines().map(str::to_owned).collect(),
        None => {
            vec![format!("no cell state from cell {cell_name:?} (is its gateway on this network?)")]
        }
    };
    let health = |name: &str, key: &str| -> String {
        cell.and_then(|c| c["services"].as_array())
            .and_then(|list| list.iter().find(|s| s["name"] == name))
            .map_or("-".to_owned(), |s| match &s[key] {
                Value::String(text) => text.clone(),
                other => other.to_string(),
            })
    };
    let text = |v: &Value| v.as_str().unwrap_or("?").to_owned();
    let services = beats
        .values()
        .map(|(beat, at, rate)| {
            let name = text(&beat["service"]);
            [
                name.clone(),
                beat["pid"].to_string(),
                text(&beat["state"]),
                health(&name, "health"),
                format!("{rate:.0}"),
                beat["deadline_misses"].to_string(),
                format!("{:.0} µs", beat["max_tick_us"].as_f64().unwrap_or(0.0)),
                health(&name, "restarts"),
                format!("{} ms", at.elapsed().as_millis()),
                text(&beat["fault"]),
            ]
        })
        .collect();
    let streams = rates
        .iter()
        .map(|(name, (rate, _))| crate::top::stream_row(&format!("{name} (Zenoh)"), rate, false))
        .collect();
    crate::top::Screen {
        title: format!(" cellscope top: cell {cell_name} on Zenoh (q quits) "),
        job,
        services,
        streams,
    }
}

fn state_text(value: &Value) -> String {
    let services: Vec<String> = value["services"]
        .as_array()
        .map(|list| {
            list.iter()
                .map(|s| {
                    format!(
                        "{} {}",
                        s["name"].as_str().unwrap_or("?"),
                        s["health"].as_str().unwrap_or("?")
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    format!(
        "{}: object {}/{}, face {} ({}/{}), attempt {}{}\n  services: {}",
        value["state"].as_str().unwrap_or("?"),
        value["object"],
        value["objects"],
        value["face_id"],
        value["face_position"],
        value["faces"],
        value["attempt"],
        match value["fault"].as_str() {
            Some("") | None => String::new(),
            Some(fault) => format!("\n  fault: {fault}"),
        },
        services.join(", ")
    )
}

fn plant_text(view: &Value) -> String {
    let mut lines = vec![format!(
        "{:<16} {:<6} {:<22} {:>8} {:>10} {:>6}  {}",
        "CELL", "", "STATE", "OBJECT", "FACE", "DONE", "SERVICES / LAST INCIDENT"
    )];
    for cell in view["cells"].as_array().into_iter().flatten() {
        let unhealthy: Vec<String> = cell["services"]
            .as_array()
            .into_iter()
            .flatten()
            .filter(|s| s["health"] != "healthy")
            .map(|s| {
                format!(
                    "{} {}",
                    s["name"].as_str().unwrap_or("?"),
                    s["health"].as_str().unwrap_or("?")
                )
            })
            .collect();
        let services = cell["services"].as_array().map_or(0, Vec::len);
        let health = if unhealthy.is_empty() {
            format!("{services} services healthy")
        } else {
            unhealthy.join(", ")
        };
        let status = match cell["status"].as_str() {
            Some("up") => "up".to_owned(),
            _ => format!("LOST {:.0}s", cell["lost_for_s"].as_f64().unwrap_or(0.0)),
        };
        lines.push(format!(
            "{:<16} {:<6} {:<22} {:>8} {:>10} {:>6}  {}{}",
            cell["cell"].as_str().unwrap_or("?"),
            status,
            cell["state"].as_str().unwrap_or("-"),
            format!("{}/{}", cell["object"], cell["objects"]),
            format!("{}/{}", cell["face_position"], cell["faces"]),
            cell["faces_done"],
            health,
            cell["last_incident"]
                .as_str()
                .map_or(String::new(), |i| format!("; last incident: {i}")),
        ));
    }
    lines.join("\n")
}

fn hz_line(value: &Value) -> String {
    let ms = |k: &str| value["period_ms"].get(k).and_then(Value::as_f64).unwrap_or(f64::NAN);
    format!(
        "{} (over Zenoh): {:.1} Hz, {} samples  period {:.3} ms (min {:.3}, max {:.3}, std {:.3})",
        value["service"].as_str().unwrap_or(""),
        value["rate_hz"].as_f64().unwrap_or(0.0),
        value["samples"],
        ms("mean"),
        ms("min"),
        ms("max"),
        ms("std"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cell_is_lost_when_its_token_goes_or_its_state_is_old() {
        let mut plant = Plant::default();
        let t0 = Instant::now();
        plant.token("a", true, t0);
        plant.state("a", json!({ "state": "sanding", "services": [] }), t0);
        assert_eq!(plant.view(t0)["cells"][0]["status"], "up");
        assert_eq!(plant.view(t0 + LOST_AFTER)["cells"][0]["status"], "lost");
        plant.state("a", json!({ "state": "sanding" }), t0 + LOST_AFTER);
        assert_eq!(plant.view(t0 + LOST_AFTER)["cells"][0]["status"], "up");
        plant.token("a", false, t0 + LOST_AFTER);
        assert_eq!(plant.view(t0 + LOST_AFTER)["cells"][0]["status"], "lost");
        plant.record("a", &json!({ "record": "incident", "service": "modeler", "what": "died" }));
        assert_eq!(plant.view(t0)["cells"][0]["last_incident"], "modeler: died");
    }
}
