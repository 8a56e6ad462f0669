//! `sandcell`: the one binary of the cell PC. `sandcell run` starts the cell, `sandcell service
//! NAME` is one of its processes, `sandcell probe` checks the machine's IPC.

use clap::{Parser, Subcommand};

/// The runtime of an autonomous robotic sanding cell.
#[derive(Debug, Parser)]
#[command(name = "sandcell", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Start the cell from its config file and run a batch.
    Run {
        /// The cell config.
        #[arg(long, default_value = "cells/sim.toml")]
        config: std::path::PathBuf,
        /// Run at 1 kHz wall-clock instead of lockstep.
        #[arg(long)]
        realtime: bool,
    },
    /// Run one service of the cell (started by the supervisor).
    Service {
        /// The service's name.
        name: String,
        /// The service's own arguments.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// IPC diagnostics: stream, receive and time samples through the cell's services.
    #[command(subcommand)]
    Probe(sandcell_probe::ProbeCommand),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run { config, realtime } => {
            let mode = if realtime { "realtime" } else { "lockstep" };
            anyhow::bail!(
                "sandcell run ({mode}, {}) is not yet available in this build: the supervisor is \
                 not part of it yet. `sandcell probe` checks this machine's IPC meanwhile.",
                config.display()
            )
        }
        Command::Service { name, .. } => {
            anyhow::bail!("unknown service {name:?}: this build has no cell services yet")
        }
        Command::Probe(command) => sandcell_probe::run(command),
    }
}
