//! Streams of wrench samples: every sample sent, every one received, in order.

use core::time::Duration;

use anyhow::Context;
use clap::Args;
use sandcell_ipc::msg::WrenchSample;
use sandcell_ipc::runtime::{Ticker, mono_now_ns};
use sandcell_ipc::services::WRENCH;
use serde_json::json;

use crate::common::{emit, start};

/// Arguments of `probe stream`.
#[derive(Debug, Args)]
pub struct StreamArgs {
    /// Samples to send.
    #[arg(long, default_value_t = 10_000)]
    count: u64,
    /// Rate, Hz.
    #[arg(long, default_value_t = 1000)]
    rate_hz: u64,
    /// Run the loop under SCHED_FIFO at this priority, with memory locked (as the 1 kHz
    /// processes of the cell do); falls back to normal scheduling with a warning.
    #[arg(long)]
    realtime_priority: Option<i32>,
}

/// Arguments of `probe listen`.
#[derive(Debug, Args)]
pub struct ListenArgs {
    /// Samples to wait for.
    #[arg(long, default_value_t = 10_000)]
    count: u64,
    /// Give up after this long without a sample, ms.
    #[arg(long, default_value_t = 5_000)]
    idle_timeout_ms: u64,
}

pub(crate) fn stream(args: StreamArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.rate_hz > 0 && args.rate_hz <= 100_000, "--rate-hz must be 1..=100000");
    let mut rt = start("probe-stream")?;
    let realtime = args.realtime_priority.map(|priority| {
        sandcell_ipc::runtime::enable_realtime(&sandcell_ipc::runtime::RealtimeConfig {
            priority,
            ..Default::default()
        })
    });
    let mut sender = WRENCH.sender(&rt.node)?;
    let mut ticker = Ticker::new(1_000_000_000 / args.rate_hz);
    let mut max_late_ns = 0;
    let mut max_compute_ns = 0;
    let mut sent = 0;
    rt.heartbeat.set_state(sandcell_ipc::msg::ServiceState::Busy);
    while sent < args.count && !rt.shutdown_requested() {
        let tick = ticker.wait();
        let started = mono_now_ns();
        max_late_ns = max_late_ns.max(tick.late_ns);
        let mut sample = WrenchSample { sensor_sequence: sent + 1, ..Default::default() };
        sample.force = [0.0, 0.0, -25.0];
        sample.stamp.cell_time_ns = mono_now_ns();
        sender.send(sample).context("sending a wrench sample")?;
        sent += 1;
        let compute_ns = mono_now_ns() - started;
        max_compute_ns = max_compute_ns.max(compute_ns);
        rt.heartbeat.record_tick(compute_ns, tick.missed);
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
    }
    rt.stop();
    emit(&json!({
        "sent": sent,
        "missed_ticks": ticker.missed_total(),
        "max_late_us": max_late_ns / 1000,
        "max_compute_us": max_compute_ns / 1000,
        "fifo_priority": realtime.as_ref().and_then(|status| status.fifo_priority),
    }))
}

pub(crate) fn listen(args: ListenArgs) -> anyhow::Result<()> {
    let mut rt = start("probe-listen")?;
    let receiver = WRENCH.receiver(&rt.node, 1024)?;
    rt.heartbeat.set_state(sandcell_ipc::msg::ServiceState::Ready);
    rt.heartbeat.beat(rt.clock.now_ns())?;
    emit(&json!({ "ready": true }))?;
    let idle = Duration::from_millis(args.idle_timeout_ms);
    let (mut received, mut gaps, mut out_of_order) = (0u64, 0u64, 0u64);
    let (mut first_seq, mut last_seq) = (0u64, 0u64);
    let mut last_arrival = std::time::Instant::now();
    while received < args.count && !rt.shutdown_requested() {
        let mut got = false;
        while let Some(sample) = receiver.receive()? {
            got = true;
            let seq = sample.payload().stamp.seq;
            if received == 0 {
                first_seq = seq;
            } else if seq <= last_seq {
                out_of_order += 1;
            } else if seq != last_seq + 1 {
                gaps += seq - last_seq - 1;
            }
            last_seq = last_seq.max(seq);
            received += 1;
        }
        if got {
            last_arrival = std::time::Instant::now();
        } else if last_arrival.elapsed() >= idle {
            break;
        }
        rt.heartbeat.record_tick(0, 0);
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        receiver.wait(Duration::from_millis(100))?;
    }
    rt.stop();
    emit(&json!({
        "received": received,
        "gaps": gaps,
        "out_of_order": out_of_order,
        "first_seq": first_seq,
        "last_seq": last_seq,
    }))
}
