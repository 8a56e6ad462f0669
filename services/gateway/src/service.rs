//! The gateway process: reads the cell's topics over iceoryx2 and publishes them on Zenoh,
//! answers queries for the journal, the model and clouds, and hands authorised commands to the
//! supervisor. It only reads the cell's shared memory: the 1 kHz loop never waits on it, and it
//! never waits on the network (every Zenoh publisher drops what a congested link cannot take).

use std::collections::{HashMap, VecDeque};
use std::io::{Read as _, Seek as _};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use clap::Args;
use sandcell_ipc::Domain;
use sandcell_ipc::describe::Describe;
use sandcell_ipc::msg::{
    CellState, CloudHeader, JobState, Point, ServiceState, ShortText, SupervisorOp,
    SupervisorRequest,
};
use sandcell_ipc::port::Pending;
use sandcell_ipc::runtime::{Runtime, RuntimeOptions};
use sandcell_ipc::services::{
    CELL_STATE, CONTROLLER_STATUS, HEARTBEAT, INSPECTION, JOINT_STATE, MERGED_CLOUD, OBJECT_MODEL,
    SCANNER_CLOUD, SUPERVISOR_COMMAND, WRENCH,
};
use serde_json::{Value, json};
use zenoh::Wait as _;
use zenoh::bytes::Encoding;
use zenoh::qos::CongestionControl;
use zenoh::query::Query;

use crate::config::GatewayConfig;
use crate::keys::{COMMANDS, CellKeys};
use crate::ros2::Ros2Mirror;
use crate::session;

/// The cell state is published again at least this often, unchanged or not.
const STATE_REPEAT: Duration = Duration::from_millis(500);
/// Clouds kept for queries (the newest captures; the merged cloud beside them).
const KEPT_CLOUDS: usize = 4;
/// How long a command waits for the supervisor's answer.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(5);
/// How often the journal file is looked at for new records.
const JOURNAL_POLL: Duration = Duration::from_millis(100);

/// Arguments of `sandcell service gateway`.
#[derive(Debug, Args, Clone)]
pub struct GatewayArgs {
    /// The gateway's config file (without one: a Zenoh peer on Zenoh's default listen
    /// endpoint, connecting to nothing, the cell named by its domain).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The cell's journal, whose records are published as they are written and given whole on
    /// a query.
    #[arg(long)]
    pub journal: Option<PathBuf>,
}

/// A cloud kept for queries.
#[derive(Debug, Clone)]
struct KeptCloud {
    header: CloudHeader,
    points: Vec<Point>,
}

/// What the queryables answer from, written by the main loop.
#[derive(Debug, Default)]
struct Shared {
    model: Option<Value>,
    clouds: VecDeque<KeptCloud>,
    merged: Option<KeptCloud>,
}

fn lock(shared: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Runs the gateway until SIGTERM/SIGINT.
pub fn run(args: GatewayArgs) -> anyhow::Result<()> {
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let config = match &args.config {
        Some(path) => GatewayConfig::load(path)?,
        None => GatewayConfig::default(),
    };
    let name = config.name.clone().unwrap_or_else(|| domain.name().to_owned());
    let keys = CellKeys::new(&name).map_err(|e| {
        anyhow::anyhow!("the cell's name on the network: {e}; give the gateway's config a name")
    })?;
    let mut rt = Runtime::start(RuntimeOptions::new("gateway", domain))?;
    let z = &config.zenoh;
    let what = format!(
        "{} listening on [{}], connecting to [{}]",
        z.mode.name(),
        z.listen.join(", "),
        z.connect.join(", ")
    );
    let session = session::open(session::gateway_config(&config, &keys)?, &what)?;
    tracing::info!(cell = keys.cell(), zid = %session.zid(), session = %what, "on Zenoh");
    let mut gateway = Gateway::new(&rt, &session, &config, keys, args.journal)?;
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(rt.clock.now_ns())?;
    while !rt.shutdown_requested() {
        let started = Instant::now();
        gateway.forward()?;
        rt.heartbeat.record_tick(started.elapsed().as_nanos() as u64, 0);
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        gateway.wait(Duration::from_millis(5))?;
    }
    drop(gateway);
    // Undeclares the liveliness token at once: the plant sees the cell go now, not after the
    // lease.
    session.close().wait().map_err(|e| anyhow::anyhow!("closing the Zenoh session: {e}"))?;
    rt.stop();
    Ok(())
}

/// Picks the samples of a 1 kHz stream to forward: the first of every period of cell time.
#[derive(Debug)]
struct Decimator {
    period_ns: u64,
    last_bucket: Option<u64>,
}

impl Decimator {
    fn new(rate_hz: f64) -> Self {
        Self { period_ns: (1e9 / rate_hz).round().max(1.0) as u64, last_bucket: None }
    }

    fn take(&mut self, cell_time_ns: u64) -> bool {
        let bucket = cell_time_ns / self.period_ns;
        // A newer period; or a clock gone back: the cell (its simulator) started again.
        let take = self.last_bucket.is_none_or(|last| bucket != last);
        if take {
            self.last_bucket = Some(bucket);
        }
        take
    }
}

type Publisher = zenoh::pubsub::Publisher<'static>;

/// A command received, waiting for its turn or for the supervisor's answer.
struct CommandInFlight {
    query: Query,
    op: SupervisorOp,
    pending: Option<(Pending<SupervisorRequest, sandcell_ipc::msg::SupervisorReply>, Instant)>,
}

impl std::fmt::Debug for CommandInFlight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CommandInFlight").field("op", &self.op).finish_non_exhaustive()
    }
}

struct Gateway {
    session: zenoh::Session,
    keys: CellKeys,
    // The cell's topics.
    states: sandcell_ipc::port::Receiver<CellState>,
    heartbeats: sandcell_ipc::port::Receiver<sandcell_ipc::msg::Heartbeat>,
    inspections: sandcell_ipc::port::Receiver<sandcell_ipc::msg::InspectionResult>,
    models: sandcell_ipc::port::Receiver<sandcell_ipc::msg::ObjectModel>,
    wrenches: Option<sandcell_ipc::port::Receiver<sandcell_ipc::msg::WrenchSample>>,
    joints: Option<sandcell_ipc::port::Receiver<sandcell_ipc::msg::JointState>>,
    controller: Option<sandcell_ipc::port::Receiver<sandcell_ipc::msg::ControllerStatus>>,
    clouds: Option<sandcell_ipc::port::SliceReceiver<CloudHeader, Point>>,
    merged: Option<sandcell_ipc::port::SliceReceiver<CloudHeader, Point>>,
    supervisor: sandcell_ipc::port::Client<SupervisorRequest, sandcell_ipc::msg::SupervisorReply>,
    // Zenoh.
    state_pub: Publisher,
    inspection_pub: Publisher,
    model_pub: Publisher,
    journal_pub: Publisher,
    wrench_pub: Publisher,
    joint_pub: Publisher,
    controller_pub: Publisher,
    heartbeat_pubs: HashMap<String, Publisher>,
    _token: zenoh::liveliness::LivelinessToken,
    _queryables: Vec<zenoh::query::Queryable<()>>,
    commands: crossbeam_channel::Receiver<(Query, SupervisorOp)>,
    in_flight: Vec<CommandInFlight>,
    ros2: Option<Ros2Mirror>,
    // State.
    shared: Arc<Mutex<Shared>>,
    last_state: Option<(Value, Instant)>,
    newest_state: Option<Value>,
    decimators: [Decimator; 3],
    journal: Option<JournalTail>,
    request_id: u64,
}

impl std::fmt::Debug for Gateway {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gateway").field("keys", &self.keys).finish_non_exhaustive()
    }
}

/// A publisher that sends each sample at once (no batching: the rates are low, the latency
/// counts) and drops what a congested link cannot take.
fn declare(session: &zenoh::Session, key: String) -> anyhow::Result<Publisher> {
    session
        .declare_publisher(key.clone())
        .encoding(Encoding::APPLICATION_JSON)
        .congestion_control(CongestionControl::Drop)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the Zenoh publisher {key}: {e}"))
}

fn put_json(publisher: &Publisher, value: &Value) -> anyhow::Result<()> {
    publisher
        .put(value.to_string())
        .wait()
        .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", publisher.key_expr()))
}

impl Gateway {
    fn new(
        rt: &Runtime,
        session: &zenoh::Session,
        config: &GatewayConfig,
        keys: CellKeys,
        journal: Option<PathBuf>,
    ) -> anyhow::Result<Self> {
        let node = &rt.node;
        let streams = &config.streams;
        let topic = |name: &str| keys.topic(name).unwrap_or_default();
        let shared = Arc::new(Mutex::new(Shared::default()));
        let mut queryables = Vec::new();
        // The newest model.
        {
            let shared = Arc::clone(&shared);
            let key = topic(OBJECT_MODEL.name);
            queryables.push(declare_queryable(session, &key.clone(), move |query| {
                let model = lock(&shared).model.clone();
                match model {
                    Some(model) => reply(&query, &key, model.to_string(), Encoding::APPLICATION_JSON),
                    None => reply_err(&query, "no model yet: the cell has not modelled an object since the gateway started"),
                }
            })?);
        }
        // The journal, whole.
        {
            let key = keys.journal();
            let file = journal.clone();
            queryables.push(declare_queryable(session, &key.clone(), move |query| match &file {
                None => reply_err(&query, "this gateway was started without the journal's path"),
                Some(file) => match std::fs::read(file) {
                    Ok(bytes) => reply(&query, &key, bytes, Encoding::from("application/jsonl")),
                    Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                        reply(&query, &key, Vec::new(), Encoding::from("application/jsonl"))
                    }
                    Err(e) => reply_err(&query, &format!("cannot read {}: {e}", file.display())),
                },
            })?);
        }
        // A cloud, as PCD.
        if streams.clouds {
            let shared = Arc::clone(&shared);
            let prefix = keys.cloud("");
            queryables.push(declare_queryable(session, &keys.cloud("*"), move |query| {
                let key = query.key_expr().as_str().to_owned();
                let which = key.strip_prefix(&prefix).unwrap_or_default();
                let found = {
                    let shared = lock(&shared);
                    find_cloud(&shared, which)
                };
                match found {
                    Ok(cloud) => match cloud_pcd(&cloud) {
                        Ok(bytes) => reply(
                            &query,
                            &key,
                            bytes,
                            Encoding::APPLICATION_OCTET_STREAM.with_schema("pcd"),
                        ),
                        Err(e) => reply_err(&query, &format!("cannot encode the cloud: {e}")),
                    },
                    Err(message) => reply_err(&query, &message),
                }
            })?);
        }
        // Commands: refused with the reason unless the session authenticates and names who may.
        let (command_tx, commands) = crossbeam_channel::bounded(16);
        {
            let off = config.commands_off_reason();
            let prefix = keys.command("");
            queryables.push(declare_queryable(session, &keys.command("*"), move |query| {
                let key = query.key_expr().as_str();
                let name = key.strip_prefix(&prefix).unwrap_or_default();
                let Some(op) = command_op(name) else {
                    return reply_err(
                        &query,
                        &format!(
                            "{key:?} names no command: send one of {} by its full key",
                            COMMANDS.join(", ")
                        ),
                    );
                };
                if let Some(reason) = &off {
                    return reply_err(&query, reason);
                }
                if let Err(crossbeam_channel::TrySendError::Full((query, _))) =
                    command_tx.try_send((query, op))
                {
                    reply_err(&query, "the gateway has 16 commands waiting: send it again later");
                }
            })?);
        }
        let token =
            session.liveliness().declare_token(keys.alive()).wait().map_err(|e| {
                anyhow::anyhow!("declaring the liveliness token {}: {e}", keys.alive())
            })?;
        let ros2 = match config.ros2.enabled {
            true => Some(Ros2Mirror::new(session, &config.ros2, keys.cell())?),
            false => None,
        };
        let rate = streams.rate_hz;
        Ok(Self {
            session: session.clone(),
            states: CELL_STATE.receiver(node, 16)?,
            heartbeats: HEARTBEAT.receiver(node, 256)?,
            inspections: INSPECTION.receiver(node, 16)?,
            models: OBJECT_MODEL.receiver(node, 4)?,
            wrenches: streams.wrench.then(|| WRENCH.receiver(node, 1024)).transpose()?,
            joints: streams.joint_state.then(|| JOINT_STATE.receiver(node, 1024)).transpose()?,
            controller: streams
                .controller_status
                .then(|| CONTROLLER_STATUS.receiver(node, 1024))
                .transpose()?,
            clouds: streams.clouds.then(|| SCANNER_CLOUD.receiver(node, 4)).transpose()?,
            merged: streams.clouds.then(|| MERGED_CLOUD.receiver(node, 2)).transpose()?,
            supervisor: SUPERVISOR_COMMAND.client(node)?,
            state_pub: declare(session, topic(CELL_STATE.name))?,
            inspection_pub: declare(session, topic(INSPECTION.name))?,
            model_pub: declare(session, topic(OBJECT_MODEL.name))?,
            journal_pub: declare(session, keys.journal())?,
            wrench_pub: declare(session, topic(WRENCH.name))?,
            joint_pub: declare(session, topic(JOINT_STATE.name))?,
            controller_pub: declare(session, topic(CONTROLLER_STATUS.name))?,
            heartbeat_pubs: HashMap::new(),
            _token: token,
            _queryables: queryables,
            commands,
            in_flight: Vec::new(),
            ros2,
            shared,
            last_state: None,
            newest_state: None,
            decimators: [Decimator::new(rate), Decimator::new(rate), Decimator::new(rate)],
            journal: journal.map(JournalTail::new),
            request_id: u64::from(std::process::id()) << 32,
            keys,
        })
    }

    /// Sleeps until the wrench stream (the busiest) has news, or `timeout`.
    fn wait(&self, timeout: Duration) -> anyhow::Result<()> {
        match &self.wrenches {
            Some(rx) => {
                rx.wait(timeout)?;
            }
            None => std::thread::sleep(timeout),
        }
        Ok(())
    }

    /// One pass: every topic drained, the journal read, commands moved on.
    fn forward(&mut self) -> anyhow::Result<()> {
        self.forward_streams()?;
        self.forward_states()?;
        self.forward_clouds()?;
        self.forward_journal()?;
        self.handle_commands()?;
        Ok(())
    }

    fn forward_streams(&mut self) -> anyhow::Result<()> {
        if let Some(rx) = &self.wrenches {
            while let Some(sample) = rx.receive()? {
                let w = sample.payload();
                if self.decimators[0].take(w.stamp.cell_time_ns) {
                    put_json(&self.wrench_pub, &w.json())?;
                    if let Some(ros2) = &mut self.ros2 {
                        ros2.wrench(w)?;
                    }
                }
            }
        }
        if let Some(rx) = &self.joints {
            while let Some(sample) = rx.receive()? {
                let j = sample.payload();
                if self.decimators[1].take(j.stamp.cell_time_ns) {
                    put_json(&self.joint_pub, &j.json())?;
                    if let Some(ros2) = &mut self.ros2 {
                        ros2.joint_state(j)?;
                    }
                }
            }
        }
        if let Some(rx) = &self.controller {
            while let Some(sample) = rx.receive()? {
                let c = sample.payload();
                if self.decimators[2].take(c.stamp.cell_time_ns) {
                    put_json(&self.controller_pub, &c.json())?;
                }
            }
        }
        Ok(())
    }

    fn forward_states(&mut self) -> anyhow::Result<()> {
        while let Some(sample) = self.states.receive()? {
            self.newest_state = Some(sample.payload().json());
        }
        if let Some(newest) = &self.newest_state {
            let changed = self.last_state.as_ref().is_none_or(|(last, at)| {
                without_stamp(last) != without_stamp(newest) || at.elapsed() >= STATE_REPEAT
            });
            if changed {
                put_json(&self.state_pub, newest)?;
                self.last_state = Some((newest.clone(), Instant::now()));
            }
        }
        while let Some(sample) = self.heartbeats.receive()? {
            let beat = sample.payload();
            let service = beat.service.as_str().to_owned();
            if crate::keys::check_cell_name(&service).is_err() {
                continue;
            }
            if !self.heartbeat_pubs.contains_key(&service) {
                let publisher = declare(&self.session, self.keys.heartbeat(&service))?;
                self.heartbeat_pubs.insert(service.clone(), publisher);
            }
            put_json(&self.heartbeat_pubs[&service], &beat.json())?;
            if let Some(ros2) = &mut self.ros2 {
                ros2.heartbeat(beat);
            }
        }
        if let Some(ros2) = &mut self.ros2 {
            ros2.diagnostics_if_due()?;
        }
        while let Some(sample) = self.inspections.receive()? {
            put_json(&self.inspection_pub, &sample.payload().json())?;
        }
        while let Some(sample) = self.models.receive()? {
            let model = sample.payload().json();
            put_json(&self.model_pub, &model)?;
            lock(&self.shared).model = Some(model);
        }
        Ok(())
    }

    fn forward_clouds(&mut self) -> anyhow::Result<()> {
        if let Some(rx) = &self.clouds {
            while let Some(sample) = rx.receive()? {
                let cloud =
                    KeptCloud { header: *sample.user_header(), points: sample.payload().to_vec() };
                if let Some(ros2) = &mut self.ros2 {
                    ros2.cloud(&cloud.header, &cloud.points, false)?;
                }
                let mut shared = lock(&self.shared);
                shared.clouds.push_back(cloud);
                if shared.clouds.len() > KEPT_CLOUDS {
                    shared.clouds.pop_front();
                }
            }
        }
        if let Some(rx) = &self.merged {
            while let Some(sample) = rx.receive()? {
                let cloud =
                    KeptCloud { header: *sample.user_header(), points: sample.payload().to_vec() };
                if let Some(ros2) = &mut self.ros2 {
                    ros2.cloud(&cloud.header, &cloud.points, true)?;
                }
                lock(&self.shared).merged = Some(cloud);
            }
        }
        Ok(())
    }

    fn forward_journal(&mut self) -> anyhow::Result<()> {
        let Some(tail) = &mut self.journal else { return Ok(()) };
        for record in tail.new_records() {
            self.journal_pub
                .put(record)
                .wait()
                .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.keys.journal()))?;
        }
        Ok(())
    }

    fn handle_commands(&mut self) -> anyhow::Result<()> {
        while let Ok((query, op)) = self.commands.try_recv() {
            self.in_flight.push(CommandInFlight { query, op, pending: None });
        }
        let mut still = Vec::new();
        for mut command in std::mem::take(&mut self.in_flight) {
            let Some((pending, deadline)) = &command.pending else {
                self.request_id += 1;
                let request = SupervisorRequest {
                    request_id: self.request_id,
                    op: command.op.code(),
                    device: 0,
                    backend: ShortText::new(""),
                    reserved: 0,
                };
                let pending = self.supervisor.request(request)?;
                if !pending.reached_a_server() {
                    reply_err(
                        &command.query,
                        "no supervisor answers in the cell: it is not running",
                    );
                    continue;
                }
                command.pending = Some((pending, Instant::now() + COMMAND_TIMEOUT));
                still.push(command);
                continue;
            };
            // Asked before the look for the answer: the supervisor drops the request once it
            // has answered, and an answer sent before that is found below.
            let connected = pending.is_connected();
            match pending.receive()? {
                Some(answer) => {
                    let state = JobState::from_code(answer.state).map_or("unknown", |s| s.name());
                    let body = json!({
                        "command": command.op.name(), "ok": answer.status.is_ok(),
                        "state": state, "message": answer.status.message.as_str(),
                    });
                    tracing::info!(
                        command = command.op.name(),
                        state,
                        ok = answer.status.is_ok(),
                        "command from the network"
                    );
                    if answer.status.is_ok() {
                        let key = command.query.key_expr().as_str().to_owned();
                        reply(&command.query, &key, body.to_string(), Encoding::APPLICATION_JSON);
                    } else {
                        reply_err(&command.query, &body.to_string());
                    }
                }
                None if !connected || Instant::now() >= *deadline => {
                    reply_err(
                        &command.query,
                        &format!(
                            "the supervisor did not answer the {} within {COMMAND_TIMEOUT:?}",
                            command.op.name()
                        ),
                    );
                }
                None => still.push(command),
            }
        }
        self.in_flight = still;
        Ok(())
    }
}

fn without_stamp(value: &Value) -> Value {
    let mut value = value.clone();
    if let Some(object) = value.as_object_mut() {
        object.remove("stamp");
    }
    value
}

fn command_op(name: &str) -> Option<SupervisorOp> {
    match name {
        "pause" => Some(SupervisorOp::Pause),
        "resume" => Some(SupervisorOp::Resume),
        "abort" => Some(SupervisorOp::Abort),
        "reset" => Some(SupervisorOp::Reset),
        _ => None,
    }
}

fn declare_queryable(
    session: &zenoh::Session,
    key: &str,
    callback: impl Fn(Query) + Send + Sync + 'static,
) -> anyhow::Result<zenoh::query::Queryable<()>> {
    session
        .declare_queryable(key.to_owned())
        .callback(callback)
        .wait()
        .map_err(|e| anyhow::anyhow!("declaring the Zenoh queryable {key}: {e}"))
}

fn reply(query: &Query, key: &str, payload: impl Into<zenoh::bytes::ZBytes>, encoding: Encoding) {
    if let Err(e) = query.reply(key.to_owned(), payload).encoding(encoding).wait() {
        tracing::warn!(key, "cannot reply to a query: {e}");
    }
}

fn reply_err(query: &Query, message: &str) {
    if let Err(e) = query.reply_err(message.to_owned()).encoding(Encoding::TEXT_PLAIN).wait() {
        tracing::warn!(key = %query.key_expr(), "cannot reply to a query: {e}");
    }
}

fn find_cloud(shared: &Shared, which: &str) -> Result<KeptCloud, String> {
    let kept = || {
        let ids: Vec<String> =
            shared.clouds.iter().map(|c| c.header.cloud_id.to_string()).collect();
        if ids.is_empty() { "none yet".to_owned() } else { ids.join(", ") }
    };
    let found = match which {
        "latest" => shared.clouds.back().cloned(),
        "merged" => shared.merged.clone(),
        id => match id.parse::<u64>() {
            Ok(id) => shared.clouds.iter().find(|c| c.header.cloud_id == id).cloned(),
            Err(_) => {
                return Err(format!(
                    "{which:?} names no cloud: ask for latest, merged or a cloud id (kept: {})",
                    kept()
                ));
            }
        },
    };
    found.ok_or_else(|| match which {
        "merged" => "no merged cloud yet: the modeler has not modelled an object since the \
                     gateway started"
            .to_owned(),
        _ => format!("cloud {which} is not among the clouds the gateway keeps ({})", kept()),
    })
}

fn cloud_pcd(cloud: &KeptCloud) -> std::io::Result<Vec<u8>> {
    let mut out = sandcell_pointcloud::Cloud::with_capacity(cloud.points.len());
    for p in &cloud.points {
        out.points.push([p.x, p.y, p.z]);
        out.intensity.push(p.intensity);
    }
    sandcell_pointcloud::pcd::pcd_bytes(&out, sandcell_pointcloud::pcd::Encoding::Binary)
}

/// Reads the records appended to the journal since the last look; a journal begun anew (a
/// new batch: the file shorter than what was read, or another file) is read from its start.
#[derive(Debug)]
struct JournalTail {
    path: PathBuf,
    offset: u64,
    identity: Option<(u64, u64)>,
    partial: Vec<u8>,
    next_look: Instant,
}

impl JournalTail {
    fn new(path: PathBuf) -> Self {
        Self { path, offset: 0, identity: None, partial: Vec::new(), next_look: Instant::now() }
    }

    fn new_records(&mut self) -> Vec<Vec<u8>> {
        if Instant::now() < self.next_look {
            return Vec::new();
        }
        self.next_look = Instant::now() + JOURNAL_POLL;
        let Ok(mut file) = std::fs::File::open(&self.path) else { return Vec::new() };
        let Ok(meta) = file.metadata() else { return Vec::new() };
        let identity = {
            use std::os::unix::fs::MetadataExt as _;
            (meta.dev(), meta.ino())
        };
        if self.identity != Some(identity) || meta.len() < self.offset {
            self.identity = Some(identity);
            self.offset = 0;
            self.partial.clear();
        }
        if meta.len() == self.offset {
            return Vec::new();
        }
        let mut bytes = Vec::new();
        if file.seek(std::io::SeekFrom::Start(self.offset)).is_err()
            || file.read_to_end(&mut bytes).is_err()
        {
            return Vec::new();
        }
        self.offset += bytes.len() as u64;
        self.partial.extend_from_slice(&bytes);
        let mut records = Vec::new();
        while let Some(end) = self.partial.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = self.partial.drain(..=end).collect();
            let line = line.trim_ascii_end();
            if !line.is_empty() {
                records.push(line.to_vec());
            }
        }
        records
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_decimator_takes_the_first_sample_of_every_period() {
        let mut d = Decimator::new(100.0);
        let taken: Vec<u64> = (0..50).map(|ms| ms * 1_000_000).filter(|&t| d.take(t)).collect();
        assert_eq!(taken, vec![0, 10_000_000, 20_000_000, 30_000_000, 40_000_000]);
        // A cell clock begun anew is followed.
        assert!(d.take(0));
        let mut every = Decimator::new(1000.0);
        assert!((0..10).all(|ms| every.take(ms * 1_000_000)));
    }

    #[test]
    fn the_journal_tail_gives_whole_records_and_follows_a_new_journal() {
        let dir =
            std::env::temp_dir().join(format!("sandcell-gateway-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("journal.jsonl");
        std::fs::write(&path, "{\"a\":1}\n{\"b\":").unwrap();
        let mut tail = JournalTail::new(path.clone());
        assert_eq!(tail.new_records(), vec![b"{\"a\":1}".to_vec()]);
        std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .map(|mut f| {
                std::io::Write::write_all(&mut f, b"2}\n").unwrap();
            })
            .unwrap();
        tail.next_look = Instant::now();
        assert_eq!(tail.new_records(), vec![b"{\"b\":2}".to_vec()]);
        std::fs::remove_file(&path).unwrap();
        std::fs::write(&path, "{\"c\":3}\n").unwrap();
        tail.next_look = Instant::now();
        assert_eq!(tail.new_records(), vec![b"{\"c\":3}".to_vec()]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
