//! A stand-in controller: hold the robot still with a PD law on the joint state, answering every
//! sample by its tick (so it drives a lockstep simulator too), and fingerprint what it received.

use core::time::Duration;

use anyhow::Context;
use clap::Args;
use sandcell_ipc::msg::{
    CommandMode, DeviceOp, DeviceRequest, JointCommand, JointState, WrenchSample,
};
use sandcell_ipc::port::Spin;
use sandcell_ipc::services::{JOINT_COMMAND, JOINT_STATE, ROBOT_COMMAND, WRENCH};
use serde_json::json;

use crate::common::{emit, start};

/// Arguments of `probe hold`.
#[derive(Debug, Args)]
pub struct HoldArgs {
    /// Joint states to answer before stopping.
    #[arg(long, default_value_t = 5000)]
    ticks: u64,
    /// Position gains [N/m, N/m, N·m/rad, N·m/rad].
    #[arg(long, value_delimiter = ',', default_values_t = [3000.0, 3000.0, 600.0, 60.0])]
    kp: Vec<f64>,
    /// Damping gains [N·s/m, N·s/m, N·m·s/rad, N·m·s/rad].
    #[arg(long, value_delimiter = ',', default_values_t = [300.0, 300.0, 6.0, 1.0])]
    kd: Vec<f64>,
    /// Give up after this long without a joint state, ms.
    #[arg(long, default_value_t = 10_000)]
    idle_timeout_ms: u64,
    /// The simulator runs in lockstep: look for each state for a while before blocking, as the
    /// controller does there (`ipc::port::Spin`).
    #[arg(long)]
    lockstep: bool,
}

/// FNV-1a over the bytes of a value's fields that do not depend on the wall clock.
struct Fingerprint(u64);

impl Fingerprint {
    fn add(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }

    fn add_f64s(&mut self, values: &[f64]) {
        for v in values {
            self.add(&v.to_le_bytes());
        }
    }

    fn state(&mut self, s: &JointState) {
        self.add(&s.stamp.seq.to_le_bytes());
        self.add(&s.stamp.cell_time_ns.to_le_bytes());
        self.add(&s.tick.to_le_bytes());
        self.add_f64s(&s.q);
        self.add_f64s(&s.qd);
        self.add_f64s(&s.tau);
        self.add(&s.drive_flags.to_le_bytes());
    }

    fn wrench(&mut self, w: &WrenchSample) {
        self.add(&w.stamp.seq.to_le_bytes());
        self.add(&w.sensor_sequence.to_le_bytes());
        self.add_f64s(&w.force);
        self.add_f64s(&w.torque);
    }
}

pub(crate) fn hold(args: HoldArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.kp.len() == 4 && args.kd.len() == 4, "--kp and --kd take 4 values each");
    let mut rt = start("probe-hold")?;
    let states = JOINT_STATE.receiver(&rt.node, 64)?;
    let wrenches = WRENCH.receiver(&rt.node, 1024)?;
    let mut commands = JOINT_COMMAND.sender(&rt.node)?;
    let robot = ROBOT_COMMAND.client(&rt.node)?;
    emit(&json!({ "ready": true }))?;

    let idle = Duration::from_millis(args.idle_timeout_ms);
    let mut spin = if args.lockstep { Spin::lockstep() } else { Spin::none() };
    // One fingerprint per stream: how the two streams interleave on arrival depends on timing.
    let mut state_print = Fingerprint(0xcbf2_9ce4_8422_2325);
    let mut wrench_print = Fingerprint(0xcbf2_9ce4_8422_2325);
    let mut target: Option<[f64; 4]> = None;
    let mut max_deviation = [0.0f64; 4];
    let (mut answered, mut wrench_count, mut gaps, mut last_seq) = (0u64, 0u64, 0u64, 0u64);
    let mut last_state = std::time::Instant::now();
    let mut released = None;
    while answered < args.ticks && !rt.shutdown_requested() {
        let mut got = false;
        // Exactly `ticks` states: a burst (a realtime simulator catching up) may hold more.
        while answered < args.ticks
            && let Some(sample) = states.receive()?
        {
            got = true;
            let state = *sample.payload();
            if last_seq != 0 && state.stamp.seq > last_seq + 1 {
                gaps += state.stamp.seq - last_seq - 1;
            }
            last_seq = state.stamp.seq;
            state_print.state(&state);
            let hold = *target.get_or_insert_with(|| {
                // Take over: release the drives, which start braked, and wait for the reply
                // before the first command, so a lockstep run is the same every time.
                let request = DeviceRequest { request_id: 1, op: DeviceOp::Release.code(), arg: 0 };
                match robot.call(request, Duration::from_secs(5)) {
                    Ok(reply) => released = Some(reply.status.is_ok()),
                    Err(error) => tracing::warn!(%error, "drives not released"),
                }
                state.q
            });
            let mut tau = [0.0; 4];
            for j in 0..4 {
                let error = hold[j] - state.q[j];
                max_deviation[j] = max_deviation[j].max(error.abs());
                tau[j] = args.kp[j] * error - args.kd[j] * state.qd[j];
            }
            let mut command = JointCommand {
                tick: state.tick,
                tau,
                mode: CommandMode::Torque.code(),
                ..Default::default()
            };
            command.stamp.cell_time_ns = state.stamp.cell_time_ns;
            commands.send(command).context("sending a joint command")?;
            answered += 1;
        }
        while let Some(sample) = wrenches.receive()? {
            wrench_print.wrench(sample.payload());
            wrench_count += 1;
        }
        if got {
            last_state = std::time::Instant::now();
        } else if last_state.elapsed() > idle {
            break;
        }
        rt.heartbeat.record_tick(0, 0);
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        states.wait_spinning(&mut spin, Duration::from_millis(20))?;
    }
    // The sim publishes each tick's wrench just after its joint state: take the wrenches of the
    // ticks answered, which may still be on their way, so the fingerprint covers the same ticks.
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    while wrench_count < answered && std::time::Instant::now() < deadline {
        while wrench_count < answered
            && let Some(sample) = wrenches.receive()?
        {
            wrench_print.wrench(sample.payload());
            wrench_count += 1;
        }
        wrenches.wait(Duration::from_millis(10))?;
    }
    rt.stop();
    emit(&json!({
        "released": released,
        "answered": answered,
        "wrenches": wrench_count,
        "state_gaps": gaps,
        "state_fingerprint": format!("{:016x}", state_print.0),
        "wrench_fingerprint": format!("{:016x}", wrench_print.0),
        "max_deviation": max_deviation,
    }))
}
