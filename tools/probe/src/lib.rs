//! `sandcell probe`: IPC diagnostics for the cell PC.
//!
//! Commissioning a cell starts with the question whether its shared memory works on this machine
//! and how fast. These commands send and receive through the cell's real services (in any
//! domain), check every sequence number and every byte, and time the transport. Each prints one
//! JSON object per line on stdout, so scripts and the tests read it; logs go to stderr.
//! `probe rt` measures the host itself against the cell's real-time limits.

mod cloud;
mod common;
mod drill;
mod hold;
mod latency;
pub mod rt;
mod stream;

use clap::Subcommand;

pub use drill::{Drill, DrillArgs, When};
pub use latency::{LatencyReport, Payload, Transport, WakeMode};

/// The probe commands.
#[derive(Debug, Subcommand)]
pub enum ProbeCommand {
    /// Publish wrench samples on the wrench service at a fixed rate.
    Stream(stream::StreamArgs),
    /// Receive wrench samples and check that every one arrives, in order.
    Listen(stream::ListenArgs),
    /// Publish one point cloud built in shared memory, with the checksum of its bytes.
    CloudSend(cloud::CloudSendArgs),
    /// Receive one point cloud and checksum every byte of it.
    CloudRecv(cloud::CloudRecvArgs),
    /// Hold the robot still with a PD law on the joint state (a stand-in controller).
    Hold(hold::HoldArgs),
    /// Send time-stamped samples for a latency measurement (start the sink first).
    LatencySource(latency::SourceArgs),
    /// Receive time-stamped samples and report publish → receive latency.
    LatencySink(latency::SinkArgs),
    /// Make the simulator's surroundings act: an emergency stop, the door, the air, the
    /// feeder, a converter fault, a jammed gripper, the panel's buttons.
    Drill(drill::DrillArgs),
    /// Measure the host as the cell uses it (1 kHz wake-ups at real-time priority, alone and
    /// beside a running simulator and controller) and judge it against the cell's limits.
    Rt(rt::RtArgs),
}

/// Runs a probe command.
pub fn run(command: ProbeCommand) -> anyhow::Result<()> {
    match command {
        ProbeCommand::Stream(args) => stream::stream(args),
        ProbeCommand::Listen(args) => stream::listen(args),
        ProbeCommand::CloudSend(args) => cloud::send(args),
        ProbeCommand::CloudRecv(args) => cloud::recv(args),
        ProbeCommand::Hold(args) => hold::hold(args),
        ProbeCommand::LatencySource(args) => latency::source(args),
        ProbeCommand::LatencySink(args) => latency::sink(args),
        ProbeCommand::Drill(args) => drill::drill(args),
        ProbeCommand::Rt(args) => rt::rt(args),
    }
}
