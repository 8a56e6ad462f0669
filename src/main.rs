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
    /// Build the object model from a folder of PCD/PLY views and a views.toml manifest, and
    /// print its faces.
    Model {
        /// The folder.
        #[arg(long)]
        views: std::path::PathBuf,
    },
    /// IPC diagnostics: stream, receive and time samples through the cell's services.
    #[command(subcommand)]
    Probe(sandcell_probe::ProbeCommand),
}

/// The services this binary runs, by name.
const SERVICES: &[&str] = &["sim", "modeler", "planner", "controller", "inspector"];

/// Parses a service's own arguments as clap would for `sandcell service NAME ARGS…`.
fn service_args<T: clap::Args>(name: &str, args: Vec<String>) -> anyhow::Result<T> {
    #[derive(Debug, Parser)]
    struct Wrapper<A: clap::Args> {
        #[command(flatten)]
        args: A,
    }
    let argv = std::iter::once(format!("sandcell service {name}")).chain(args);
    // Exits with clap's own message (and status) for --help and for bad arguments.
    Ok(Wrapper::<T>::parse_from(argv).args)
}

fn service(name: &str, args: Vec<String>) -> anyhow::Result<()> {
    match name {
        "sim" => sandcell_sim::run(service_args(name, args)?),
        "modeler" => sandcell_modeler::service::run(service_args(name, args)?),
        "planner" => sandcell_planner::service::run(service_args(name, args)?),
        "controller" => sandcell_controller::service::run(service_args(name, args)?),
        "inspector" => sandcell_inspector::service::run(service_args(name, args)?),
        _ => anyhow::bail!("unknown service {name:?}: this build runs {}", SERVICES.join(", ")),
    }
}

fn main() {
    if let Err(error) = run(Cli::parse()) {
        // The one place errors reach the user: the whole chain, one line, no backtrace.
        #[allow(clippy::print_stderr)]
        {
            eprintln!("error: {error:#}");
        }
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run { config, realtime } => {
            let mode = if realtime { "realtime" } else { "lockstep" };
            anyhow::bail!(
                "sandcell run ({mode}, {}) is not yet available in this build: the supervisor is \
                 not part of it yet. `sandcell probe` checks this machine's IPC meanwhile.",
                config.display()
            )
        }
        Command::Service { name, args } => service(&name, args),
        Command::Model { views } => {
            let model = sandcell_modeler::offline::model_folder(&views)?;
            print!("{}", sandcell_modeler::offline::report(&model));
            Ok(())
        }
        Command::Probe(command) => sandcell_probe::run(command),
    }
}
