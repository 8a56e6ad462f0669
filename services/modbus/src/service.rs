//! `sandcell service modbus`: the driver process of the I/O module and the belt's converter. It
//! publishes `io/state` and `belt/state` exactly as the simulator does in its place and answers
//! `io/command` and `belt/command`, for the devices its config gives.
//!
//! At start every mapped point is read once, alone: a point the device refuses stops the
//! driver, naming the map's entry. Then each device is polled every `poll-ms`; its state is
//! published after every poll and after every request (written, then read back). A device that
//! misses `lost-after-polls` polls in a row is reported lost (`io/state` link `no_reply`,
//! `belt/state` flag `NO_REPLY`, the heartbeat degraded with the reason); the connection is
//! tried again with a backoff and the device is back at its next answer. The heartbeat carries
//! every exchange's round trip (the longest and the mean since the last heartbeat) and the
//! missed polls.
//!
//! The emergency-stop chain and the guard door are read here as status only: in a real machine
//! the safety circuit itself cuts the drives' torque (safe torque off); the cell follows it.

use core::fmt::Debug;
use core::time::Duration;
use std::path::PathBuf;
use std::time::Instant;

use clap::Args;
use iceoryx2::prelude::ZeroCopySend;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    BeltRequest, BeltState, DeviceReply, IoRequest, IoState, ReplyCode, ReplyStatus, ServiceState,
    Stamped, Wire,
};
use sandcell_ipc::port::{Sender, Server};
use sandcell_ipc::runtime::{Runtime, RuntimeOptions, mono_now_ns};
use sandcell_ipc::services::{BELT_COMMAND, BELT_STATE, IO_COMMAND, IO_STATE};

use crate::config::ModbusConfig;
use crate::device::{BeltDevice, IoDevice, LinkChange, RequestError};

/// Arguments of `sandcell service modbus`.
#[derive(Debug, Args, Clone)]
pub struct ModbusArgs {
    /// The driver's configuration: `[io]` and `[belt]`, each a device's endpoint and map (the
    /// supervisor writes it from the cell config's `[devices.io.modbus]` and
    /// `[devices.belt.modbus]`).
    #[arg(long)]
    pub config: PathBuf,
}

/// The longest the loop sleeps between looks at the requests.
const MAX_WAIT: Duration = Duration::from_millis(1);

/// Where a device is in its start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    /// Its points not yet all read once.
    Checking,
    /// Polled.
    Polling,
}

/// One device the driver serves: its ports, its map and link, its poll schedule.
struct Served<D, S: Wire + Debug, R: ZeroCopySend + Copy + Debug + 'static> {
    name: &'static str,
    device: D,
    state: Sender<S>,
    server: Server<R, DeviceReply>,
    phase: Phase,
    next_poll: Instant,
    period: Duration,
    /// Said once that the device is not reached yet.
    warned: bool,
}

/// What the loop needs of a device, the same for both.
trait Device {
    type Request: Copy;
    fn address(&self) -> &str;
    fn check_points(&mut self) -> Result<Result<(), String>, crate::client::ExchangeError>;
    fn poll(&mut self) -> Option<LinkChange>;
    fn health(&mut self) -> &mut crate::device::Health;
    fn handle(&mut self, request: &Self::Request) -> Result<(), RequestError>;
    fn request_id(request: &Self::Request) -> u64;
}

impl Device for IoDevice {
    type Request = IoRequest;
    fn address(&self) -> &str {
        IoDevice::address(self)
    }
    fn check_points(&mut self) -> Result<Result<(), String>, crate::client::ExchangeError> {
        IoDevice::check_points(self)
    }
    fn poll(&mut self) -> Option<LinkChange> {
        IoDevice::poll(self)
    }
    fn health(&mut self) -> &mut crate::device::Health {
        &mut self.health
    }
    fn handle(&mut self, request: &IoRequest) -> Result<(), RequestError> {
        self.set_outputs(request)
    }
    fn request_id(request: &IoRequest) -> u64 {
        request.request_id
    }
}

impl Device for BeltDevice {
    type Request = BeltRequest;
    fn address(&self) -> &str {
        BeltDevice::address(self)
    }
    fn check_points(&mut self) -> Result<Result<(), String>, crate::client::ExchangeError> {
        BeltDevice::check_points(self)
    }
    fn poll(&mut self) -> Option<LinkChange> {
        BeltDevice::poll(self)
    }
    fn health(&mut self) -> &mut crate::device::Health {
        &mut self.health
    }
    fn handle(&mut self, request: &BeltRequest) -> Result<(), RequestError> {
        self.request(request)
    }
    fn request_id(request: &BeltRequest) -> u64 {
        request.request_id
    }
}

/// The state a device publishes now, stamped by the caller.
trait Publishes<S> {
    fn current(&self) -> S;
}

impl Publishes<IoState> for IoDevice {
    fn current(&self) -> IoState {
        self.state
    }
}

impl Publishes<BeltState> for BeltDevice {
    fn current(&self) -> BeltState {
        self.state
    }
}

impl<D, S, R> Served<D, S, R>
where
    D: Device<Request = R> + Publishes<S>,
    S: Wire + Stamped + Debug,
    R: ZeroCopySend + Copy + Debug + 'static,
{
    /// The device's fault for the heartbeat, naming it.
    fn fault(&mut self) -> Option<String> {
        let address = self.device.address().to_owned();
        self.device.health().fault(self.name, &address)
    }

    /// Publishes the device's state, stamped with the driver's clock.
    fn publish(&mut self) -> anyhow::Result<()> {
        let mut state = self.device.current();
        state.stamp_mut().cell_time_ns = mono_now_ns();
        self.state.send(state)?;
        Ok(())
    }

    /// Polls the device if its period is up (at start: reads every mapped point once); the
    /// state published once the device has answered. `Err` for a map the device refuses.
    fn poll_if_due(&mut self, now: Instant) -> anyhow::Result<Option<LinkChange>> {
        if now < self.next_poll {
            return Ok(None);
        }
        // The schedule keeps its phase; a poll that overran skips the polls it covered.
        while self.next_poll <= now {
            self.next_poll += self.period;
        }
        if self.phase == Phase::Checking {
            match self.device.check_points() {
                Ok(Ok(())) => self.phase = Phase::Polling,
                Ok(Err(entry)) => {
                    anyhow::bail!("{} at {}: {entry}", self.name, self.device.address())
                }
                Err(error) => {
                    let address = self.device.address().to_owned();
                    if !self.warned {
                        self.warned = true;
                        tracing::warn!(device = self.name, %address, %error, "not reached yet");
                    }
                    self.device.health().note_unreached(error.to_string());
                    return Ok(None);
                }
            }
        }
        let change = self.device.poll();
        if self.device.health().up() {
            self.publish()?;
        }
        Ok(change)
    }

    /// Answers the device's requests: each done, read back and published before its reply.
    fn serve(&mut self) -> anyhow::Result<()> {
        while let Some(request) = self.server.receive()? {
            let asked = *request.payload();
            let status = if self.phase == Phase::Checking {
                ReplyStatus::error(
                    ReplyCode::Unavailable,
                    &format!("{} at {} not reached yet", self.name, self.device.address()),
                )
            } else {
                match self.device.handle(&asked) {
                    Ok(()) => ReplyStatus::ok(),
                    Err(error) => {
                        let message = error.message();
                        tracing::warn!(device = self.name, %message, "request not carried out");
                        let code = match error {
                            RequestError::Invalid(_) => ReplyCode::InvalidRequest,
                            RequestError::Unavailable(_) => ReplyCode::Unavailable,
                            RequestError::Failed(_) => ReplyCode::Failed,
                        };
                        ReplyStatus::error(code, message)
                    }
                }
            };
            if self.device.health().up() {
                self.publish()?;
            }
            let reply = DeviceReply { request_id: D::request_id(&asked), status };
            self.server.reply(&request, reply)?;
        }
        Ok(())
    }
}

/// Runs the driver until SIGTERM/SIGINT.
pub fn run(args: ModbusArgs) -> anyhow::Result<()> {
    let config = ModbusConfig::load(&args.config)?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new("modbus", domain))?;
    let now = Instant::now();
    let mut io = match config.io {
        Some(map) => {
            let period = Duration::from_millis(map.poll_ms);
            tracing::info!(address = %map.address, unit = map.unit, "driving the I/O module");
            Some(Served {
                name: "the I/O module",
                device: IoDevice::new(map),
                state: IO_STATE.sender(&rt.node)?,
                server: IO_COMMAND.server(&rt.node)?,
                phase: Phase::Checking,
                next_poll: now,
                period,
                warned: false,
            })
        }
        None => None,
    };
    let mut belt = match config.belt {
        Some(map) => {
            let period = Duration::from_millis(map.poll_ms);
            tracing::info!(address = %map.address, unit = map.unit, "driving the belt's converter");
            Some(Served {
                name: "the belt's converter",
                device: BeltDevice::new(map),
                state: BELT_STATE.sender(&rt.node)?,
                server: BELT_COMMAND.server(&rt.node)?,
                phase: Phase::Checking,
                next_poll: now,
                period,
                warned: false,
            })
        }
        None => None,
    };
    rt.heartbeat.set_state(ServiceState::Starting);
    rt.heartbeat.beat(mono_now_ns())?;
    let result = drive(&mut rt, &mut io, &mut belt);
    rt.stop();
    result
}

type IoServed = Served<IoDevice, IoState, IoRequest>;
type BeltServed = Served<BeltDevice, BeltState, BeltRequest>;

fn drive(
    rt: &mut Runtime,
    io: &mut Option<IoServed>,
    belt: &mut Option<BeltServed>,
) -> anyhow::Result<()> {
    while !rt.shutdown_requested() {
        let now = Instant::now();
        let mut changed = false;
        if let Some(io) = io {
            io.serve()?;
            let change = io.poll_if_due(now)?;
            changed |= report(io.name, io.device.address(), change);
        }
        if let Some(belt) = belt {
            belt.serve()?;
            let change = belt.poll_if_due(now)?;
            changed |= report(belt.name, belt.device.address(), change);
        }
        let mut faults = Vec::new();
        let mut up = true;
        if let Some(io) = io {
            record(rt, io.device.health());
            up &= io.device.health.up();
            faults.extend(io.fault());
        }
        if let Some(belt) = belt {
            record(rt, belt.device.health());
            up &= belt.device.health.up();
            faults.extend(belt.fault());
        }
        let now_ns = mono_now_ns();
        if up {
            if rt.heartbeat.state() == ServiceState::Starting {
                rt.heartbeat.set_state(ServiceState::Ready);
                changed = true;
            }
            let fault = (!faults.is_empty()).then(|| faults.join("; "));
            rt.heartbeat.set_fault(fault.as_deref());
        }
        if changed {
            // A change of a link is reported at once, not at the next periodic heartbeat.
            rt.heartbeat.beat(now_ns)?;
        } else {
            rt.heartbeat.beat_if_due(now_ns)?;
        }
        let next = [io.as_ref().map(|s| s.next_poll), belt.as_ref().map(|s| s.next_poll)]
            .into_iter()
            .flatten()
            .min()
            .unwrap_or(now + MAX_WAIT);
        std::thread::sleep(next.saturating_duration_since(Instant::now()).min(MAX_WAIT));
    }
    Ok(())
}

/// Every exchange's round trip and the missed polls into the heartbeat.
fn record(rt: &mut Runtime, health: &mut crate::device::Health) {
    for ns in health.take_exchanges() {
        rt.heartbeat.record_tick(ns, 0);
    }
    let missed = health.take_missed();
    if missed > 0 {
        rt.heartbeat.record_missed(missed);
    }
}

/// Logs a change of a device's link; true if there was one.
fn report(device: &str, address: &str, change: Option<LinkChange>) -> bool {
    match change {
        None => return false,
        Some(LinkChange::Up) => tracing::info!(device, address, "answering"),
        Some(LinkChange::Lost(why)) => tracing::warn!(device, address, %why, "lost"),
        Some(LinkChange::Back(after)) => {
            tracing::info!(device, address, lost_ms = after.as_millis() as u64, "answering again")
        }
    }
    true
}
