//! `sandcell service netft`: the Net F/T driver process. It publishes `sensor/wrench` exactly as
//! the simulator does in its place, answers `sensor/command` (bias), and reports its link on
//! `sensor/status` and in its heartbeat.

use core::time::Duration;
use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    DeviceOp, DeviceReply, DeviceRequest, ReplyCode, ReplyStatus, ServiceState,
};
use sandcell_ipc::port::Request as IpcRequest;
use sandcell_ipc::runtime::{Runtime, RuntimeOptions, mono_now_ns, wait_readable};
use sandcell_ipc::services::{SENSOR_COMMAND, SENSOR_STATUS, WRENCH};

use crate::calibration::{self, Scale};
use crate::config::NetFtConfig;
use crate::link::{Change, Link, Outcome};
use crate::rdt::{Command, Request};

/// Arguments of `sandcell service netft`.
#[derive(Debug, Args, Clone)]
pub struct NetFtArgs {
    /// The driver's configuration file (defaults for every key not given).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The sensor's address and port (overrides the config's `address`).
    #[arg(long)]
    pub address: Option<SocketAddr>,
    /// Run under normal scheduling (by default the driver asks for SCHED_FIFO and locked
    /// memory, on the CPU of the cell's other 1 kHz processes, as the controller does: a
    /// record it takes late is a wrench the controller finds stale).
    #[arg(long)]
    pub no_realtime: bool,
}

impl NetFtArgs {
    /// The configuration these arguments give.
    pub fn config(&self) -> anyhow::Result<NetFtConfig> {
        let mut config = match &self.config {
            Some(path) => NetFtConfig::load(path)?,
            None => NetFtConfig::default(),
        };
        if let Some(address) = self.address {
            config.address = address;
        }
        config.validate().map_err(|message| anyhow::anyhow!("netft config: {message}"))?;
        Ok(config)
    }
}

/// How long one read of the box's configuration may take.
const CALIBRATION_TIMEOUT: Duration = Duration::from_secs(1);
/// Time between two reads of the box's configuration while it does not answer.
const CALIBRATION_RETRY: Duration = Duration::from_secs(1);
/// How long a bias may wait for its records.
const BIAS_TIMEOUT: Duration = Duration::from_secs(1);
/// How often `sensor/status` is published while nothing changes.
const STATUS_PERIOD_NS: u64 = 100_000_000;
/// The longest the loop sleeps on the socket (requests and heartbeats in between).
const MAX_WAIT_NS: u64 = 2_000_000;

/// Runs the driver until SIGTERM/SIGINT; stops the sensor's stream on the way out.
pub fn run(args: NetFtArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    check_sensor_free(&config)?;
    let options = RuntimeOptions {
        clock: sandcell_ipc::runtime::ClockMode::Realtime,
        realtime: (!args.no_realtime).then(sandcell_ipc::runtime::RealtimeConfig::default),
        ..RuntimeOptions::new("netft", domain)
    };
    let mut rt = Runtime::start(options)?;
    let socket = UdpSocket::bind(config.bind).map_err(|error| {
        let owners = sandcell_ipc::owners::udp_bound_to(config.bind);
        match owners.first() {
            Some(owner) => anyhow::anyhow!(
                "cannot bind the UDP socket {} (bind in the netft config): {owner} holds it; \
                 stop it, or bind another port",
                config.bind
            ),
            None => anyhow::anyhow!(
                "cannot bind the UDP socket {} (bind in the netft config): {error}",
                config.bind
            ),
        }
    })?;
    socket.connect(config.address).with_context(|| {
        format!("cannot address the Net F/T at {} (address in the netft config)", config.address)
    })?;
    socket.set_nonblocking(true)?;
    tracing::info!(sensor = %config.address, local = %socket.local_addr()?, "driving a Net F/T");
    let result = drive(&mut rt, &socket, &config);
    let stop = Request { command: Command::Stop, sample_count: 0 }.encode();
    if let Err(error) = socket.send(&stop) {
        tracing::warn!(%error, "could not ask the sensor to stop streaming");
    }
    rt.stop();
    result
}

/// Refuses a sensor another process already drives: a Net F/T streams to whoever asked last,
/// so two drivers of one sensor would each lose records to the other. The OS tells: the other
/// driver's UDP socket is connected to the sensor's address. A driver that is ending (killed
/// with the supervisor that started it, as a new one starts) is given a second to go.
pub fn check_sensor_free(config: &NetFtConfig) -> anyhow::Result<()> {
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    loop {
        let owners = sandcell_ipc::owners::udp_connected_to(config.address);
        let Some(owner) = owners.first() else { return Ok(()) };
        if std::time::Instant::now() >= deadline {
            anyhow::bail!(
                "the Net F/T at {} (address in the netft config) is already driven by {owner}: \
                 stop that driver first",
                config.address
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

struct PendingBias {
    request: IpcRequest<DeviceRequest, DeviceReply>,
    deadline_ns: u64,
}

/// The counts the driver scales by, read on a thread of its own: the config's where it gives
/// both (the box's read once, for a comparison), else the box's calibration from its web
/// server, tried every second until it answers (a box powered on with the cell boots for a
/// while). Each failed read is sent as its reason, for the heartbeat, until the scale comes.
fn read_scale(
    config: NetFtConfig,
) -> std::io::Result<crossbeam_channel::Receiver<Result<Scale, String>>> {
    let (tx, rx) = crossbeam_channel::unbounded();
    std::thread::Builder::new().name("netft-calibration".into()).spawn(move || {
        let needed = config.counts_per_force.is_none() || config.counts_per_torque.is_none();
        loop {
            let from_box =
                calibration::fetch(config.address, config.http_port, CALIBRATION_TIMEOUT);
            if let (Err(error), false) = (&from_box, needed) {
                tracing::info!(%error, "the box's calibration not read; the netft config gives it");
            }
            let sent = match calibration::resolve(&config, from_box) {
                Ok(scale) => {
                    let _ = tx.send(Ok(scale));
                    return;
                }
                Err(error) => tx.send(Err(error.to_string())),
            };
            if sent.is_err() {
                return;
            }
            std::thread::sleep(CALIBRATION_RETRY);
        }
    })?;
    Ok(rx)
}

fn log_scale(scale: &Scale) {
    tracing::info!(
        counts_per_newton = scale.counts_per_newton,
        counts_per_newton_metre = scale.counts_per_newton_metre,
        force_range_n = scale.force_range_n,
        torque_range_nm = scale.torque_range_nm,
        source = %scale.source,
        "calibration"
    );
    if let Some(mismatch) = &scale.mismatch {
        tracing::warn!("calibration mismatch: {mismatch}");
    }
}

fn drive(rt: &mut Runtime, socket: &UdpSocket, config: &NetFtConfig) -> anyhow::Result<()> {
    let mut wrench = WRENCH.sender(&rt.node)?;
    let mut status = SENSOR_STATUS.sender(&rt.node)?;
    let server = SENSOR_COMMAND.server(&rt.node)?;
    let address = config.address.to_string();
    let scales = read_scale(config.clone()).context("starting the calibration's reader")?;
    // Until the calibration is known the sensor is not asked to stream, and nothing it sends
    // is published.
    let mut link = Link::new(config, &Scale::UNKNOWN);
    let mut calibrated = false;
    let mut pending: Vec<PendingBias> = Vec::new();
    let mut last_status_ns = 0u64;
    let mut buf = [0u8; 1500];
    rt.heartbeat.set_state(ServiceState::Starting);
    rt.heartbeat.beat(mono_now_ns())?;

    while !rt.shutdown_requested() {
        if !calibrated {
            while let Ok(read) = scales.try_recv() {
                match read {
                    Ok(scale) => {
                        log_scale(&scale);
                        link = Link::new(config, &scale);
                        calibrated = true;
                        rt.heartbeat.set_fault(None);
                        rt.heartbeat.set_state(ServiceState::Starting);
                    }
                    Err(why) => {
                        let text = format!("waiting for the sensor's calibration: {why}");
                        if rt.heartbeat.state() != ServiceState::Degraded {
                            tracing::warn!("{text}");
                        }
                        rt.heartbeat.set_fault(Some(&text));
                    }
                }
                rt.heartbeat.beat(mono_now_ns())?;
            }
        }
        let now = mono_now_ns();
        if calibrated && link.start_due(now) {
            let start = Request { command: Command::StartRealtime, sample_count: 0 }.encode();
            match socket.send(&start) {
                Ok(_) => link.start_sent(now),
                // Nobody listens at the address yet (ICMP port unreachable): try again later.
                Err(error) => {
                    link.start_sent(now);
                    tracing::debug!(%error, "start request not delivered");
                }
            }
        }

        let until = link.silence_deadline().unwrap_or(u64::MAX).min(now + MAX_WAIT_NS);
        let wait = Duration::from_nanos(until.saturating_sub(now).max(20_000));
        let mut changes = Vec::new();
        let readable = wait_readable(socket, wait).context("waiting for the Net F/T")?;
        match if readable { socket.recv(&mut buf) } else { Err(ErrorKind::WouldBlock.into()) } {
            // Records before the calibration is known (a stream an earlier driver asked for).
            Ok(_) if !calibrated => {}
            Ok(len) => {
                let received_ns = mono_now_ns();
                let (outcome, mut new) = link.datagram(&buf[..len], received_ns);
                changes.append(&mut new);
                match outcome {
                    Outcome::Sample(mut sample) => {
                        sample.stamp.cell_time_ns = received_ns;
                        wrench.send(sample)?;
                    }
                    Outcome::Rejected(error) => tracing::debug!(%error, "datagram rejected"),
                    Outcome::OutOfOrder { rdt_sequence, newest } => {
                        tracing::debug!(rdt_sequence, newest, "record out of order, dropped")
                    }
                }
            }
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {}
            // Nobody listens at the sensor's address (ICMP port unreachable): still waiting.
            Err(e) if e.kind() == ErrorKind::ConnectionRefused => {}
            Err(e) => return Err(e).context("receiving from the Net F/T"),
        }
        let now = mono_now_ns();
        changes.extend(link.poll(now));

        if !changes.is_empty() {
            for change in &changes {
                log_change(change, &address);
            }
            if link.streaming() {
                // The first record makes the driver ready; a fault (a status word, a silence)
                // degrades it from there. `set_fault(None)` alone only ends a degradation, so
                // without this the driver would stay `starting` until its first silence.
                if rt.heartbeat.state() == ServiceState::Starting {
                    rt.heartbeat.set_state(ServiceState::Ready);
                }
                rt.heartbeat.set_fault(link.fault(&address, now).as_deref());
            }
            // A change is reported at once, not at the next periodic heartbeat.
            rt.heartbeat.beat(now)?;
            status.send(link.status_record(&address, now))?;
            last_status_ns = now;
        }

        serve(&server, &mut link, &mut pending, now)?;
        finish_biases(&server, &mut link, &mut pending, now)?;

        if now.saturating_sub(last_status_ns) >= STATUS_PERIOD_NS {
            status.send(link.status_record(&address, now))?;
            last_status_ns = now;
        }
        rt.heartbeat.record_tick(0, 0);
        rt.heartbeat.beat_if_due(now)?;
    }
    Ok(())
}

fn log_change(change: &Change, address: &str) {
    match *change {
        Change::Streaming => tracing::info!(sensor = address, "streaming"),
        Change::Silent { since_last_ns } => tracing::warn!(
            sensor = address,
            since_last_ms = since_last_ns as f64 * 1e-6,
            "the sensor fell silent"
        ),
        Change::Back { silent_ns } => {
            tracing::info!(sensor = address, silent_ms = silent_ns as f64 * 1e-6, "streaming again")
        }
        Change::StatusFault(word) => {
            tracing::warn!(sensor = address, status = format!("{word:#010x}"), "sensor fault")
        }
        Change::StatusHealthy => tracing::info!(sensor = address, "sensor status healthy again"),
    }
}

fn serve(
    server: &sandcell_ipc::port::Server<DeviceRequest, DeviceReply>,
    link: &mut Link,
    pending: &mut Vec<PendingBias>,
    now: u64,
) -> anyhow::Result<()> {
    while let Some(request) = server.receive()? {
        let asked = *request.payload();
        match DeviceOp::from_code(asked.op) {
            Some(DeviceOp::Bias) => {
                link.begin_bias();
                pending.push(PendingBias {
                    request,
                    deadline_ns: now + BIAS_TIMEOUT.as_nanos() as u64,
                });
            }
            op => {
                let message = match op {
                    Some(op) => format!("the force sensor does not support {op}"),
                    None => format!("unknown force sensor operation code {}", asked.op),
                };
                let status = ReplyStatus::error(ReplyCode::InvalidRequest, &message);
                server.reply(&request, DeviceReply { request_id: asked.request_id, status })?;
            }
        }
    }
    Ok(())
}

fn finish_biases(
    server: &sandcell_ipc::port::Server<DeviceRequest, DeviceReply>,
    link: &mut Link,
    pending: &mut Vec<PendingBias>,
    now: u64,
) -> anyhow::Result<()> {
    if pending.is_empty() {
        return Ok(());
    }
    let status = if !link.biasing() {
        tracing::info!("bias taken");
        ReplyStatus::ok()
    } else if pending.iter().any(|p| now >= p.deadline_ns) {
        let (got, needed) = link.bias_progress();
        link.cancel_bias();
        ReplyStatus::error(
            ReplyCode::Failed,
            &format!(
                "no bias: the sensor sent {got} of the {needed} records a bias averages within \
                 {} s; check that it streams (sensor/status)",
                BIAS_TIMEOUT.as_secs()
            ),
        )
    } else {
        return Ok(());
    };
    for done in pending.drain(..) {
        let request_id = done.request.payload().request_id;
        server.reply(&done.request, DeviceReply { request_id, status })?;
    }
    Ok(())
}
