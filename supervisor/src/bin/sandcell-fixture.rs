//! A purpose-made process for the supervisor's tests: it heartbeats like a service of the cell
//! and misbehaves on request (crashes on start or later, hangs, ignores SIGTERM).

use std::time::{Duration, Instant};

use clap::Parser;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::ServiceState;
use sandcell_ipc::runtime::{Runtime, RuntimeOptions};

/// A service that misbehaves on request.
#[derive(Debug, Parser)]
struct Args {
    /// The name it heartbeats under.
    #[arg(long, default_value = "fixture")]
    name: String,
    /// Exit with status 3 before creating its node.
    #[arg(long)]
    crash_on_start: bool,
    /// Exit with status 4 after this many seconds (abort without cleaning its node).
    #[arg(long)]
    crash_after_s: Option<f64>,
    /// Stop heartbeating (and stay alive) after this many seconds.
    #[arg(long)]
    hang_after_s: Option<f64>,
    /// Ignore SIGTERM (only SIGKILL ends it).
    #[arg(long)]
    ignore_sigterm: bool,
    /// Exit cleanly (status 0) after this many seconds.
    #[arg(long)]
    exit_after_s: Option<f64>,
    /// Append one line with its pid to this file on start.
    #[arg(long)]
    pid_file: Option<std::path::PathBuf>,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    if let Some(file) = &args.pid_file {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new().create(true).append(true).open(file)?;
        writeln!(f, "{}", std::process::id())?;
    }
    if args.crash_on_start {
        std::process::exit(3);
    }
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new(&args.name, domain))?;
    if args.ignore_sigterm {
        // SAFETY: plain syscall setting the disposition of SIGTERM to ignore.
        unsafe {
            libc::signal(libc::SIGTERM, libc::SIG_IGN);
        }
    }
    rt.heartbeat.set_state(ServiceState::Ready);
    let started = Instant::now();
    let after = |limit: Option<f64>| limit.is_some_and(|s| started.elapsed().as_secs_f64() >= s);
    loop {
        if rt.shutdown_requested() && !args.ignore_sigterm {
            rt.stop();
            return Ok(());
        }
        if after(args.crash_after_s) {
            // Leaves its node behind, as a crash does.
            std::process::exit(4);
        }
        if after(args.exit_after_s) {
            rt.stop();
            return Ok(());
        }
        if !after(args.hang_after_s) {
            rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}
