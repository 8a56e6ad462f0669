//! # cellscope: attach to a running cell and look into it
//!
//! Any user on the cell PC attaches to a cell's iceoryx2 domain (by name, by its cell config,
//! or `$SANDCELL_DOMAIN`) without editing anything:
//!
//! - `nodes`: every node of the domain, alive or dead, with pid and executable;
//! - `services`: every service of the catalogue with pattern, types, QoS and its ports now;
//! - `echo SERVICE`: every sample decoded (text, or JSON lines with `--json`); clouds and
//!   trajectories summarised;
//! - `hz SERVICE`: rate, period statistics, jitter and sequence gaps;
//! - `state`: the supervisor's cell state, live;
//! - `record` / `replay` / `info`: compressed MCAP files that Foxglove opens, replayed byte
//!   for byte, a file cut short read up to its last complete chunk;
//! - `plot`: force, z_q, u and joint traces from a recording, to PNG or SVG;
//! - `top`: a live dashboard of every service.

use std::ffi::OsString;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use sandcell_ipc::Domain;

pub mod hz;
pub mod inspect;
pub mod mcap_io;
pub mod plot;
pub mod recorder;
pub mod recording;
pub mod remote;
pub mod top;
pub mod topics;

/// Attach to a running sanding cell and look into it.
#[derive(Debug, Parser)]
#[command(name = "cellscope", version, about)]
pub struct Cli {
    /// The cell's iceoryx2 domain (default: `$SANDCELL_DOMAIN`, else the cell config's, else
    /// "cell").
    #[arg(long, global = true)]
    pub domain: Option<String>,
    /// A cell config to take the domain and iceoryx2 root from.
    #[arg(long, global = true)]
    pub config: Option<PathBuf>,
    /// The iceoryx2 root directory (default: `$SANDCELL_IPC_ROOT`, else iceoryx2's).
    #[arg(long, global = true)]
    pub ipc_root: Option<PathBuf>,
    /// Look at cells on the network instead: a Zenoh endpoint to connect to (a router, or a
    /// cell's gateway), for example tcp/10.0.0.4:7447. `state`, `echo`, `hz`, `record`, `top`,
    /// `plant`, `command`, `journal` and `cloud` work so.
    #[arg(long, global = true, value_name = "ENDPOINT")]
    pub zenoh: Vec<String>,
    /// The cell on the network (its gateway's name; `plant` lists them).
    #[arg(long, global = true)]
    pub cell: Option<String>,
    /// The user to present to the network (with --password-file).
    #[arg(long, global = true, requires = "password_file")]
    pub user: Option<String>,
    /// A file holding the user's password.
    #[arg(long, global = true, requires = "user")]
    pub password_file: Option<PathBuf>,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The commands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Every node of the domain, alive or dead, with pid and executable.
    Nodes {
        /// JSON lines instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Every service of the cell: pattern, payload types, QoS, publishers and subscribers.
    Services {
        /// JSON lines instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print every sample of a service, decoded.
    Echo {
        /// The service (for example sandcell/robot/joint_state; `cellscope services` lists
        /// them).
        service: String,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
        /// Stop after this many samples.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long)]
        duration_s: Option<f64>,
    },
    /// Rate, period min/mean/max/std, jitter and sequence gaps of a service.
    Hz {
        /// The service.
        service: String,
        /// Report every this many seconds.
        #[arg(long, default_value_t = 1.0)]
        window_s: f64,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        duration_s: Option<f64>,
        /// One JSON object per report.
        #[arg(long)]
        json: bool,
    },
    /// The supervisor's cell state: job state, object, face, attempt, every service's health.
    State {
        /// Print it once and exit.
        #[arg(long)]
        once: bool,
        /// JSON lines.
        #[arg(long)]
        json: bool,
    },
    /// Record services to an MCAP file (every topic of the cell if none is named).
    Record {
        /// The file to write.
        #[arg(short, long)]
        output: PathBuf,
        /// The services to record.
        services: Vec<String>,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Stop after this many samples in all.
        #[arg(long)]
        count: Option<u64>,
        /// How the file's chunks are compressed.
        #[arg(long, value_enum, default_value_t = recording::Compression::Zstd)]
        compression: recording::Compression,
    },
    /// A recording's metadata (batch, object, recorder), its channels with their messages and
    /// bytes, and for a file cut short (a recorder killed) how much of it was recovered.
    Info {
        /// The MCAP file.
        file: PathBuf,
        /// One JSON object.
        #[arg(long)]
        json: bool,
    },
    /// Publish a recording onto the cell's services again, byte for byte, into a domain where
    /// no cell runs. A live domain (a supervisor alive, or a publisher already on a recorded
    /// service) is refused; with --into-live-cell the recording's observations are replayed
    /// there, but never a command (joint commands, trajectories).
    Replay {
        /// The MCAP file.
        file: PathBuf,
        /// Speed factor (2: twice as fast; 0: as fast as possible).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Replay only these services.
        #[arg(long = "service")]
        services: Vec<String>,
        /// Replay into a domain where a cell runs (its services then also receive the recorded
        /// joint states, wrenches, clouds, …). Command topics are refused there all the same.
        #[arg(long)]
        into_live_cell: bool,
    },
    /// Plot force, impedance error z_q, control input u and joint traces (the paper's Fig. 11).
    Plot {
        /// A recording (with sandcell/controller/status and sandcell/robot/joint_state).
        #[arg(long)]
        from: Option<PathBuf>,
        /// Record this many seconds from the live cell instead.
        #[arg(long)]
        live_s: Option<f64>,
        /// The image to write: .png or .svg.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Every cell on the network (needs --zenoh): state, object and face, services' health,
    /// batch progress, last incident; a cell that goes away is shown lost within 2 s.
    Plant {
        /// Refresh period, ms.
        #[arg(long, default_value_t = 500)]
        refresh_ms: u64,
        /// Draw this many frames and exit (for scripts and tests).
        #[arg(long)]
        frames: Option<u32>,
        /// One JSON object per frame.
        #[arg(long)]
        json: bool,
    },
    /// Send the cell's supervisor a command through its gateway (needs --zenoh and --cell):
    /// pause, resume, abort or reset. Taken only from a user the gateway allows.
    Command {
        /// pause, resume, abort or reset.
        command: String,
    },
    /// The cell's whole journal, one JSON record per line (needs --zenoh and --cell).
    Journal,
    /// A cloud of the cell as a PCD file (needs --zenoh and --cell).
    Cloud {
        /// latest (the newest capture), merged (the modeler's) or a cloud id.
        which: String,
        /// The file to write.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// A live dashboard: every service's rate, latency, missed ticks, restarts, and the cell
    /// state.
    Top {
        /// Refresh period, ms.
        #[arg(long, default_value_t = 500)]
        refresh_ms: u64,
        /// Draw this many frames to stdout as text and exit (for scripts and tests).
        #[arg(long)]
        frames: Option<u32>,
    },
}

/// Parses `args` and runs the command.
pub fn run(args: impl IntoIterator<Item = impl Into<OsString> + Clone>) -> anyhow::Result<()> {
    let cli = Cli::parse_from(args);
    let stop = sandcell_ipc::runtime::install_shutdown_flag()
        .context("installing the SIGINT/SIGTERM handlers")?;
    let seconds = |s: Option<f64>| s.map(Duration::from_secs_f64);
    if !cli.zenoh.is_empty() {
        return over_zenoh(cli, &stop);
    }
    let domain = domain(&cli)?;
    match cli.command {
        Command::Nodes { json } => inspect::nodes(&domain, json),
        Command::Services { json } => inspect::services(&domain, json),
        Command::Echo { service, json, count, duration_s } => {
            topics::echo(&domain, &service, json, count, seconds(duration_s), &stop)
        }
        Command::Hz { service, window_s, duration_s, json } => hz::run(
            &domain,
            &service,
            Duration::from_secs_f64(window_s.max(0.05)),
            seconds(duration_s),
            json,
            &stop,
        ),
        Command::State { once, json } => inspect::state(&domain, once, json, &stop),
        Command::Record { output, services, duration_s, count, compression } => {
            let until = topics::Until::new(count, seconds(duration_s), &stop);
            mcap_io::record(&domain, &output, &services, compression, &until)
        }
        Command::Info { file, json } => mcap_io::info(&file, json),
        Command::Replay { file, speed, services, into_live_cell } => {
            mcap_io::replay(&domain, &file, speed, &services, into_live_cell, &stop)
        }
        Command::Plot { from, live_s, output } => match (from, live_s) {
            (Some(file), None) => plot::from_file(&file, &output),
            (None, Some(s)) => plot::live(&domain, Duration::from_secs_f64(s), &output, &stop),
            _ => anyhow::bail!("give either --from FILE.mcap or --live-s SECONDS"),
        },
        Command::Top { refresh_ms, frames } => {
            top::run(&domain, Duration::from_millis(refresh_ms.max(50)), frames, &stop)
        }
        Command::Plant { .. }
        | Command::Command { .. }
        | Command::Journal
        | Command::Cloud { .. } => {
            anyhow::bail!("this command looks at cells on the network: give --zenoh ENDPOINT")
        }
    }
}

/// The commands over Zenoh.
fn over_zenoh(
    cli: Cli,
    stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> anyhow::Result<()> {
    let tool = sandcell_gateway::session::ToolSession {
        connect: cli.zenoh.clone(),
        user: cli.user.clone(),
        password_file: cli.password_file.clone(),
    };
    let remote = remote::Remote::open(&tool, cli.cell.as_deref())?;
    let seconds = |s: Option<f64>| s.map(Duration::from_secs_f64);
    match cli.command {
        Command::State { once, json } => remote.state(once, json, stop),
        Command::Echo { service, json, count, duration_s } => {
            remote.echo(&service, json, &topics::Until::new(count, seconds(duration_s), stop))
        }
        Command::Hz { service, window_s, duration_s, json } => remote.hz(
            &service,
            Duration::from_secs_f64(window_s.max(0.05)),
            json,
            &topics::Until::new(None, seconds(duration_s), stop),
        ),
        Command::Plant { refresh_ms, frames, json } => {
            remote.plant(Duration::from_millis(refresh_ms.max(50)), frames, json, stop)
        }
        Command::Command { command } => {
            println!("{}", remote.command(&command)?);
            Ok(())
        }
        Command::Journal => {
            use std::io::Write as _;
            std::io::stdout().write_all(&remote.journal()?)?;
            Ok(())
        }
        Command::Cloud { which, output } => {
            let bytes = remote.cloud(&which, &output)?;
            println!("{}: {bytes} bytes", output.display());
            Ok(())
        }
        Command::Record { output, services, duration_s, count, compression: _ } => {
            remote.record(&output, &services, &topics::Until::new(count, seconds(duration_s), stop))
        }
        Command::Top { refresh_ms, frames } => {
            remote.top(Duration::from_millis(refresh_ms.max(50)), frames, stop)
        }
        Command::Nodes { .. }
        | Command::Services { .. }
        | Command::Info { .. }
        | Command::Replay { .. }
        | Command::Plot { .. } => anyhow::bail!(
            "this command reads the cell's shared memory: run it on the cell's PC (over Zenoh: \
             state, echo, hz, record, top, plant, command, journal, cloud)"
        ),
    }
}

/// The domain to attach to: `--domain`, `$SANDCELL_DOMAIN`, the cell config's, or "cell".
fn domain(cli: &Cli) -> anyhow::Result<Domain> {
    let mut name = None;
    let mut root = None;
    if let Some(path) = &cli.config {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the cell config {}", path.display()))?;
        let table: toml::Table = toml::from_str(&text)
            .with_context(|| format!("the cell config {} is not valid TOML", path.display()))?;
        name = table.get("domain").and_then(|v| v.as_str()).map(str::to_owned);
        root = table.get("ipc-root").and_then(|v| v.as_str()).map(|r| {
            let base = path.parent().unwrap_or(std::path::Path::new("."));
            base.join(r)
        });
    }
    let env = |key: &str| std::env::var(key).ok().filter(|v| !v.is_empty());
    let name = cli
        .domain
        .clone()
        .or_else(|| env(sandcell_ipc::domain::DOMAIN_ENV))
        .or(name)
        .unwrap_or_else(|| sandcell_ipc::domain::DEFAULT_DOMAIN.to_owned());
    let domain = Domain::new(&name)?;
    let root = cli
        .ipc_root
        .clone()
        .or_else(|| env(sandcell_ipc::domain::IPC_ROOT_ENV).map(PathBuf::from))
        .or(root);
    Ok(match root {
        Some(root) => domain.with_root(std::path::absolute(&root).unwrap_or(root))?,
        None => domain,
    })
}
