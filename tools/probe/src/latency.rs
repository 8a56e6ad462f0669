//! Publish → receive latency through iceoryx2 and, for comparison, a Unix domain socket.
//!
//! Both sides stamp with `CLOCK_MONOTONIC`, which all processes of a host share: the source
//! stamps a sample the moment it sends it, the sink the moment the sample is usable (iceoryx2:
//! the receive returned the sample in shared memory; socket: the last byte has been read into
//! the sink's buffer). The source paces its samples (iceoryx2) or waits for the sink's one-byte
//! acknowledgement (socket), so a sample never queues behind the previous one.

use core::time::Duration;
use std::collections::HashSet;
use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use sandcell_ipc::msg::{CloudHeader, Point, WrenchSample};
use sandcell_ipc::runtime::{Ticker, mono_now_ns};
use sandcell_ipc::services::{SCANNER_CLOUD, WRENCH};
use serde::{Deserialize, Serialize};

use crate::common::{emit, start};

/// The transport measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Transport {
    /// iceoryx2 shared memory through the cell's services.
    Iceoryx2,
    /// A Unix domain stream socket carrying the same bytes.
    Uds,
}

/// The payload sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Payload {
    /// One `WrenchSample` (88 bytes).
    Wrench,
    /// A cloud of `--points` points (16 bytes each) with its header.
    Cloud,
}

/// How the iceoryx2 sink waits for a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WakeMode {
    /// Sleep on the paired event service until the source's notification (what services do).
    Event,
    /// Poll the subscriber in a loop (burns a core; the lower bound).
    Spin,
}

/// Arguments shared by source and sink.
#[derive(Debug, Args, Clone)]
pub struct Common {
    /// Transport.
    #[arg(long, value_enum)]
    transport: Transport,
    /// Payload.
    #[arg(long, value_enum)]
    payload: Payload,
    /// Points per cloud (for `--payload cloud`).
    #[arg(long, default_value_t = 10_000)]
    points: usize,
    /// Samples measured (after the warm-up).
    #[arg(long, default_value_t = 100_000)]
    count: u64,
    /// Samples sent first and not measured.
    #[arg(long, default_value_t = 100)]
    warmup: u64,
    /// Socket path (for `--transport uds`).
    #[arg(long)]
    socket: Option<PathBuf>,
}

impl Common {
    fn total(&self) -> u64 {
        self.count + self.warmup
    }

    fn payload_bytes(&self) -> usize {
        match self.payload {
            Payload::Wrench => core::mem::size_of::<WrenchSample>(),
            Payload::Cloud => {
                core::mem::size_of::<CloudHeader>() + self.points * core::mem::size_of::<Point>()
            }
        }
    }

    fn socket(&self) -> anyhow::Result<&PathBuf> {
        self.socket.as_ref().context("--transport uds needs --socket PATH")
    }
}

/// Arguments of `probe latency-source`.
#[derive(Debug, Args)]
pub struct SourceArgs {
    #[command(flatten)]
    common: Common,
    /// Time between samples for iceoryx2, µs.
    #[arg(long, default_value_t = 100)]
    period_us: u64,
}

/// Arguments of `probe latency-sink`.
#[derive(Debug, Args)]
pub struct SinkArgs {
    #[command(flatten)]
    common: Common,
    /// How the iceoryx2 sink waits.
    #[arg(long, value_enum, default_value_t = WakeMode::Event)]
    wake: WakeMode,
    /// Give up after this long without a sample, ms.
    #[arg(long, default_value_t = 10_000)]
    idle_timeout_ms: u64,
}

/// What the sink reports.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LatencyReport {
    /// Transport.
    pub transport: Transport,
    /// Payload.
    pub payload: Payload,
    /// Points per cloud (0 for wrench).
    pub points: usize,
    /// Bytes per sample.
    pub bytes: usize,
    /// Samples measured.
    pub samples: u64,
    /// Samples lost (sequence gaps).
    pub lost: u64,
    /// Median latency, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
}

pub(crate) fn source(args: SourceArgs) -> anyhow::Result<()> {
    let common = &args.common;
    match common.transport {
        Transport::Iceoryx2 => {
            let rt = start("probe-latency-source")?;
            let mut ticker = Ticker::new(args.period_us.max(1) * 1000);
            match common.payload {
                Payload::Wrench => {
                    let mut sender = WRENCH.sender(&rt.node)?;
                    for _ in 0..common.total() {
                        ticker.wait();
                        sender.send(WrenchSample::default())?;
                    }
                }
                Payload::Cloud => {
                    let mut sender = SCANNER_CLOUD.sender(&rt.node)?;
                    // Chunks of this publisher's data segment already filled with points: a
                    // chunk loaned again still holds them (only this process writes it).
                    let mut filled: HashSet<usize> = HashSet::new();
                    for _ in 0..common.total() {
                        ticker.wait();
                        let mut loan = sender.loan(common.points)?;
                        let address = loan.elements_mut().as_ptr() as usize;
                        if filled.insert(address) {
                            for slot in loan.elements_mut() {
                                slot.write(Point { x: 1.0, y: 2.0, z: 3.0, intensity: 0.5 });
                            }
                        }
                        // SAFETY: the chunk at `address` was filled above, now or when it was
                        // loaned before; this publisher's chunks are written by no one else.
                        unsafe { loan.send_assume_init(CloudHeader::default()) }?;
                    }
                }
            }
            // Let the sink drain before the publisher's memory goes away.
            std::thread::sleep(Duration::from_millis(200));
            Ok(())
        }
        Transport::Uds => {
            let mut stream = UnixStream::connect(common.socket()?)
                .with_context(|| format!("connecting to {}", common.socket().unwrap().display()))?;
            let mut message = vec![0u8; 16 + common.payload_bytes()];
            for (i, byte) in message.iter_mut().enumerate().skip(16) {
                *byte = i as u8;
            }
            let mut ack = [0u8; 1];
            for seq in 1..=common.total() {
                message[..8].copy_from_slice(&seq.to_le_bytes());
                message[8..16].copy_from_slice(&mono_now_ns().to_le_bytes());
                stream.write_all(&message)?;
                stream.read_exact(&mut ack)?;
            }
            Ok(())
        }
    }
}

/// Latencies and sequence gaps seen by the sink.
struct Tally {
    latencies: Vec<u64>,
    lost: u64,
    last_seq: u64,
}

impl Tally {
    fn record(&mut self, seq: u64, sent_ns: u64, received_ns: u64) {
        if self.last_seq != 0 && seq > self.last_seq + 1 {
            self.lost += seq - self.last_seq - 1;
        }
        self.last_seq = self.last_seq.max(seq);
        self.latencies.push(received_ns.saturating_sub(sent_ns));
    }
}

pub(crate) fn sink(args: SinkArgs) -> anyhow::Result<()> {
    let common = args.common.clone();
    let mut tally =
        Tally { latencies: Vec::with_capacity(common.total() as usize), lost: 0, last_seq: 0 };
    let idle = Duration::from_millis(args.idle_timeout_ms);
    match common.transport {
        Transport::Iceoryx2 => {
            let rt = start("probe-latency-sink")?;
            let mut last_arrival = std::time::Instant::now();
            macro_rules! drain {
                ($receiver:expr, $stamp:expr) => {{
                    let receiver = &$receiver;
                    emit(&serde_json::json!({ "ready": true }))?;
                    while tally.last_seq < common.total() && !rt.shutdown_requested() {
                        let mut got = false;
                        while let Some(sample) = receiver.receive()? {
                            let now = mono_now_ns();
                            let stamp = $stamp(&sample);
                            tally.record(stamp.seq, stamp.publish_mono_ns, now);
                            got = true;
                        }
                        if got {
                            last_arrival = std::time::Instant::now();
                        } else if last_arrival.elapsed() > idle {
                            break;
                        }
                        if args.wake == WakeMode::Event {
                            receiver.wait(Duration::from_millis(100))?;
                        } else {
                            core::hint::spin_loop();
                        }
                    }
                }};
            }
            match common.payload {
                Payload::Wrench => {
                    let receiver = WRENCH.receiver(&rt.node, 1024)?;
                    drain!(receiver, |s: &sandcell_ipc::port::Received<WrenchSample>| s
                        .payload()
                        .stamp);
                }
                Payload::Cloud => {
                    let receiver = SCANNER_CLOUD.receiver(&rt.node, 4)?;
                    drain!(receiver, |s: &sandcell_ipc::port::ReceivedSlice<
                        CloudHeader,
                        Point,
                    >| { s.user_header().stamp });
                }
            }
        }
        Transport::Uds => {
            let path = common.socket()?.clone();
            let _ = std::fs::remove_file(&path);
            let listener =
                UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
            emit(&serde_json::json!({ "ready": true }))?;
            let (mut stream, _) = listener.accept()?;
            let mut message = vec![0u8; 16 + common.payload_bytes()];
            for _ in 0..common.total() {
                stream.read_exact(&mut message)?;
                let now = mono_now_ns();
                let seq = u64::from_le_bytes(message[..8].try_into()?);
                let sent = u64::from_le_bytes(message[8..16].try_into()?);
                tally.record(seq, sent, now);
                stream.write_all(&[1])?;
            }
            let _ = std::fs::remove_file(&path);
        }
    }
    let measured: Vec<u64> = tally.latencies.iter().copied().skip(common.warmup as usize).collect();
    anyhow::ensure!(!measured.is_empty(), "no sample arrived after the warm-up");
    let mut sorted = measured.clone();
    sorted.sort_unstable();
    let quantile =
        |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize] as f64 / 1000.0;
    let report = LatencyReport {
        transport: common.transport,
        payload: common.payload,
        points: if common.payload == Payload::Cloud { common.points } else { 0 },
        bytes: common.payload_bytes(),
        samples: measured.len() as u64,
        lost: tally.lost,
        p50_us: quantile(0.5),
        p99_us: quantile(0.99),
        max_us: *sorted.last().unwrap_or(&0) as f64 / 1000.0,
    };
    emit(&serde_json::to_value(&report)?)
}
