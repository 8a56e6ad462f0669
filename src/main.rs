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
    /// Start the cell from its config file and run a batch (or resume the journal's).
    ///
    /// The batch outlives its terminal: SIGHUP (a closed terminal, a dropped SSH session) is
    /// ignored, and a console that cannot be written any more (a closed pipe) is noted in the
    /// supervisor's log; the job goes on. SIGINT (Ctrl-C) and SIGTERM stop it cleanly: the
    /// robot holds where it is, the process set stops (the drives brake), and the journal keeps
    /// the batch for the next `run`. A full disk under the journal pauses the job with the
    /// reason until `sandcell cell resume`.
    Run {
        /// The cell config.
        #[arg(long, default_value = "cells/sim.toml")]
        config: std::path::PathBuf,
        /// Run at 1 kHz wall-clock instead of the config's clock.
        #[arg(long)]
        realtime: bool,
        /// Begin a new batch even if the journal holds an unfinished one.
        #[arg(long)]
        new_batch: bool,
        /// Pause before the first step: start the process set, check or swap devices
        /// (`sandcell cell swap`), then `sandcell cell resume`.
        #[arg(long)]
        paused: bool,
        /// Report every step as one JSON object per line (for scripts and CI) instead of text.
        #[arg(long)]
        json: bool,
        /// Do not record this batch (by default every batch is recorded into the state
        /// folder's recordings/, as the config's [record] says).
        #[arg(long)]
        no_record: bool,
    },
    /// Cell configs.
    #[command(subcommand)]
    Config(ConfigCommand),
    /// Commands to a running cell's supervisor.
    #[command(subcommand)]
    Cell(CellCommand),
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
    /// Scan folders: record a running cell's clouds.
    #[command(subcommand)]
    Scans(ScansCommand),
    /// EtherCAT commissioning.
    #[command(subcommand)]
    Ethercat(EthercatCommand),
    /// Modbus commissioning: the I/O module and the belt's converter.
    #[command(subcommand)]
    Modbus(ModbusCommand),
    /// A Zenoh router for a plant's cells and viewers (zenohd does the same; this one needs
    /// nothing else installed). Runs until SIGTERM/SIGINT.
    Router {
        /// Endpoints to listen on.
        #[arg(long, default_value = "tcp/[::]:7447")]
        listen: Vec<String>,
    },
    /// IPC diagnostics: stream, receive and time samples through the cell's services.
    #[command(subcommand)]
    Probe(sandcell_probe::ProbeCommand),
    /// Stand-ins for devices, to commission and drill a cell without them.
    #[command(subcommand)]
    Fake(FakeCommand),
}

#[derive(Debug, Subcommand)]
enum FakeCommand {
    /// A fake Net F/T: RDT over UDP at 1 kHz and its configuration page over HTTP, with the
    /// misbehaviours of a real one on request (commands on stdin: drop, short, garbage,
    /// status, silent, reboot, web off|on, stats, quit).
    Netft(sandcell_netft::fake_program::FakeNetFtArgs),
}

#[derive(Debug, Subcommand)]
enum EthercatCommand {
    /// List the SubDevices of a segment: position, station address, alias, identity, name,
    /// AL state and status code (the scan takes them to PRE-OP).
    Scan(sandcell_ethercat::driver::scan::ScanArgs),
}

#[derive(Debug, Subcommand)]
enum ModbusCommand {
    /// Read every mapped point of a device once and print it with its raw value and its
    /// meaning (inputs and outputs on or off, the converter's words and frequencies); a point
    /// the device refuses is printed with its exception, and the command then fails.
    Read {
        /// The cell config whose `[devices.DEVICE.modbus]` map is read.
        #[arg(long, default_value = "cells/modbus.toml")]
        config: std::path::PathBuf,
        /// io or belt.
        device: String,
    },
}

#[derive(Debug, Subcommand)]
enum ScansCommand {
    /// Write every cloud the scanner publishes to a scan folder (PCD files and views.toml),
    /// for replay by the scanner-files service or `sandcell model --views`.
    Record(sandcell_scanfiles::record::RecordArgs),
}

#[derive(Debug, Subcommand)]
enum ConfigCommand {
    /// Check a cell config and every file it points at, without starting anything; then try
    /// to reach each hardware device (the EtherCAT port, the Net F/T's web server, the Modbus
    /// devices, the ROS 2 router) and print a line per device. Fails when the config is wrong
    /// or a device is not reached.
    Check {
        /// The cell config.
        file: std::path::PathBuf,
        /// Check the config only, not the devices (at boot, before they are powered).
        #[arg(long)]
        offline: bool,
    },
}

#[derive(Debug, clap::Args)]
struct CellTarget {
    /// The cell config (for its domain; `$SANDCELL_DOMAIN` overrides it).
    #[arg(long, default_value = "cells/sim.toml")]
    config: std::path::PathBuf,
}

#[derive(Debug, Subcommand)]
enum CellCommand {
    /// Stop after the current step; the robot holds.
    Pause(CellTarget),
    /// Go on from where the job paused.
    Resume {
        /// The part in the gripper is another than the one the journal was sanding (the cell
        /// paused for it): sand it as a new part, every face.
        #[arg(long)]
        as_new_part: bool,
        #[command(flatten)]
        target: CellTarget,
    },
    /// End the batch (the journal keeps what was done).
    Abort(CellTarget),
    /// Acknowledge a safety stop (emergency stop, door, air) once its cause is gone, as the
    /// panel's reset button does; then `resume`.
    Reset(CellTarget),
    /// Serve a device by another backend (commissioning; refused while in contact).
    Swap {
        /// robot, sensor or scanner (io and belt keep the backend of the cell config).
        device: String,
        /// The backend: sim, netft, files.
        backend: String,
        #[command(flatten)]
        target: CellTarget,
    },
    /// Print the cell state once.
    State(CellTarget),
    /// Commissioning, with the cell running and its job paused: every service healthy, the
    /// robot's joint states, a sensor bias and its noise, a scan capture, the gripper closed
    /// and opened, the belt started at low speed and stopped, the safety circuit; one line per
    /// device with what to do when it fails. Fails when a check fails.
    Check(CellTarget),
}

fn cell_domain(target: &CellTarget) -> anyhow::Result<sandcell_ipc::Domain> {
    let config = sandcell_supervisor::CellConfig::load(&target.config)?;
    Ok(config.domain()?)
}

fn cell_command(command: CellCommand) -> anyhow::Result<()> {
    use sandcell_ipc::msg::{Device, SupervisorOp};
    use sandcell_supervisor::control;
    let answer = match command {
        CellCommand::Pause(t) => control::command(&cell_domain(&t)?, SupervisorOp::Pause, None)?,
        CellCommand::Resume { as_new_part, target } => {
            let op = if as_new_part { SupervisorOp::ResumeAsNewPart } else { SupervisorOp::Resume };
            control::command(&cell_domain(&target)?, op, None)?
        }
        CellCommand::Abort(t) => control::command(&cell_domain(&t)?, SupervisorOp::Abort, None)?,
        CellCommand::Reset(t) => control::command(&cell_domain(&t)?, SupervisorOp::Reset, None)?,
        CellCommand::Swap { device, backend, target } => {
            let device =
                Device::ALL.iter().copied().find(|d| d.name() == device).ok_or_else(|| {
                    anyhow::anyhow!(
                        "unknown device {device:?}: use robot, sensor, scanner, io or belt"
                    )
                })?;
            control::command(&cell_domain(&target)?, SupervisorOp::Swap, Some((device, &backend)))?
        }
        CellCommand::State(t) => {
            let state = control::cell_state(&cell_domain(&t)?, std::time::Duration::from_secs(3))?;
            state.describe()
        }
        CellCommand::Check(t) => {
            let config = sandcell_supervisor::CellConfig::load(&t.config)?;
            let lines = sandcell_supervisor::check::run(&config, |line| println!("{line}"))?;
            let failed: Vec<&str> = lines.iter().filter(|l| !l.ok).map(|l| l.device).collect();
            if !failed.is_empty() {
                anyhow::bail!(
                    "{} of {} checks failed: {}",
                    failed.len(),
                    lines.len(),
                    failed.join(", ")
                );
            }
            format!("every check passed ({} of {})", lines.len(), lines.len())
        }
    };
    println!("{}", answer.trim_end());
    Ok(())
}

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
        "netft" => sandcell_netft::service::run(service_args(name, args)?),
        "modbus" => sandcell_modbus::service::run(service_args(name, args)?),
        "gateway" => sandcell_gateway::service::run(service_args(name, args)?),
        "ethercat" => sandcell_ethercat::driver::service::run(service_args(name, args)?),
        "scanner-files" => sandcell_scanfiles::service::run(service_args(name, args)?),
        "scanner-ros2" => sandcell_gateway::scanner::run(service_args(name, args)?),
        "recorder" => sandcell_cellscope::recorder::run(service_args(name, args)?),
        _ => anyhow::bail!(
            "unknown service {name:?}: this build runs {}",
            sandcell_supervisor::config::BUILTINS.join(", ")
        ),
    }
}

fn main() {
    if let Err(error) = run(Cli::parse()) {
        // The one place errors reach the user: the whole chain, one line, no backtrace. A
        // closed stderr loses the line, never panics.
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "error: {error:#}");
        std::process::exit(1);
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Run { config, realtime, new_batch, paused, json, no_record } => {
            let exe = std::env::current_exe()
                .map_err(|e| anyhow::anyhow!("cannot find the sandcell executable: {e}"))?;
            // A cell on the wall clock: first 2 s of the host check, and its verdict (a config
            // that does not load is the supervisor's to report).
            let realtime_cell = realtime
                || sandcell_supervisor::CellConfig::load(&config)
                    .is_ok_and(|c| c.clock == sandcell_supervisor::config::Clock::Realtime);
            if realtime_cell {
                println!("{}", sandcell_probe::rt::preflight(json)?);
            }
            sandcell_supervisor::run(&sandcell_supervisor::RunOptions {
                config,
                realtime,
                new_batch,
                paused,
                json,
                no_record,
                exe,
            })
        }
        Command::Config(ConfigCommand::Check { file, offline }) => {
            let config = sandcell_supervisor::CellConfig::load(&file)?;
            println!(
                "{}: ok ({} services, {} objects, {} clock)",
                file.display(),
                config.services.len(),
                config.batch.objects,
                config.clock.name()
            );
            if offline {
                return Ok(());
            }
            let lines = sandcell_supervisor::reach::reach_devices(&config);
            for line in &lines {
                println!("{line}");
            }
            let failed: Vec<&str> =
                lines.iter().filter(|l| !l.ok).map(|l| l.device.as_str()).collect();
            if !failed.is_empty() {
                anyhow::bail!(
                    "{}: the config is valid, but {} of {} devices not reached: {}",
                    file.display(),
                    failed.len(),
                    lines.len(),
                    failed.join(", ")
                );
            }
            Ok(())
        }
        Command::Cell(command) => cell_command(command),
        Command::Service { name, args } => service(&name, args),
        Command::Model { views } => {
            let model = sandcell_modeler::offline::model_folder(&views)?;
            print!("{}", sandcell_modeler::offline::report(&model));
            Ok(())
        }
        Command::Scans(ScansCommand::Record(args)) => sandcell_scanfiles::record::run(args),
        Command::Ethercat(EthercatCommand::Scan(args)) => {
            sandcell_ethercat::driver::scan::run(args)
        }
        Command::Modbus(ModbusCommand::Read { config, device }) => modbus_read(&config, &device),
        Command::Router { listen } => sandcell_gateway::session::run_router(&listen),
        Command::Probe(command) => sandcell_probe::run(command),
        Command::Fake(FakeCommand::Netft(args)) => sandcell_netft::fake_program::run(args),
    }
}

/// `sandcell modbus read`: the device's map from the cell config, every point read once.
fn modbus_read(config: &std::path::Path, device: &str) -> anyhow::Result<()> {
    let cell = sandcell_supervisor::CellConfig::load(config)?;
    let (key, table) = match device {
        "io" => ("devices.io.modbus", &cell.devices.io.modbus),
        "belt" => ("devices.belt.modbus", &cell.devices.belt.modbus),
        _ => anyhow::bail!("unknown device {device:?}: Modbus serves io and belt"),
    };
    let Some(table) = table else {
        anyhow::bail!("{}: no [{key}] map: the {device} is not on Modbus here", config.display())
    };
    let text = toml::to_string(table)?;
    let readout = match device {
        "io" => sandcell_modbus::read::io(&sandcell_modbus::config::IoMap::parse(&text, key)?),
        _ => sandcell_modbus::read::belt(&sandcell_modbus::config::BeltMap::parse(&text, key)?),
    }
    .map_err(|e| anyhow::anyhow!("{key}: {e}"))?;
    print!("{}", readout.text);
    if !readout.refused.is_empty() {
        anyhow::bail!(
            "{key}: the device refuses {} of the map's points: {}",
            readout.refused.len(),
            readout.refused.join("; ")
        );
    }
    Ok(())
}
