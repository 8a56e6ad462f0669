//! `sandcell fake netft`: the fake Net F/T as a program, so that a cell can be commissioned and
//! drilled without a sensor. It prints one JSON line when it listens, then takes commands on
//! stdin, one per line, each answered with one JSON line on stdout:
//!
//! ```text
//! drop N        the next N records numbered but not sent (lost packets)
//! short N       N datagrams shorter than a record
//! garbage N     N datagrams of garbage
//! status WORD   the records' status word from now on (0: healthy; decimal or 0x…)
//! silent MS     nothing sent for MS ms (a pulled cable)
//! reboot MS     silent for MS ms and the client forgotten (streams again only when asked)
//! web off|on    the web server answers 404 / serves the configuration again
//! stats         what it has done so far
//! quit          stop (as SIGTERM, SIGINT, or the end of stdin when it is a terminal's)
//! ```
//!
//! The end of a stdin that is not a terminal (a service manager's /dev/null) leaves it running
//! until SIGTERM or SIGINT.

use std::io::{BufRead, IsTerminal, Write};
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::time::Duration;

use clap::Args;
use serde_json::{Value, json};

use crate::calibration::{Calibration, ForceUnit, TorqueUnit, document_url};
use crate::fake::{FakeNetFt, fake_calibration};
use crate::rdt::DEFAULT_PORT;

/// Arguments of `sandcell fake netft`.
#[derive(Debug, Args, Clone)]
pub struct FakeNetFtArgs {
    /// The RDT address to listen on (UDP; the real box's port is 49152).
    #[arg(long, default_value_t = SocketAddr::from(([127, 0, 0, 1], DEFAULT_PORT)))]
    pub bind: SocketAddr,
    /// The web server's TCP port on the same address (the real box's is 80; 0: any free port).
    #[arg(long, default_value_t = 80)]
    pub http_port: u16,
    /// Records per second.
    #[arg(long, default_value_t = 1000)]
    pub rate_hz: u32,
    /// Counts per unit of force its configuration gives.
    #[arg(long, default_value_t = 1_000_000.0)]
    pub counts_per_force: f64,
    /// Counts per unit of torque.
    #[arg(long, default_value_t = 1_000_000.0)]
    pub counts_per_torque: f64,
    /// Its force unit: lbf, N, klbf, kN, kgf or gf.
    #[arg(long, default_value = "N", value_parser = parse_force_unit)]
    pub force_unit: ForceUnit,
    /// Its torque unit: lbf-in, lbf-ft, Nm, Nmm, kgf-cm or kNm.
    #[arg(long, default_value = "Nm", value_parser = parse_torque_unit)]
    pub torque_unit: TorqueUnit,
}

fn parse_force_unit(text: &str) -> Result<ForceUnit, String> {
    ForceUnit::from_name(text).ok_or_else(|| {
        let names: Vec<_> = ForceUnit::ALL.iter().map(|u| u.name()).collect();
        format!("{text:?} is no force unit: give one of {}", names.join(", "))
    })
}

fn parse_torque_unit(text: &str) -> Result<TorqueUnit, String> {
    TorqueUnit::from_name(text).ok_or_else(|| {
        let names: Vec<_> = TorqueUnit::ALL.iter().map(|u| u.name()).collect();
        format!("{text:?} is no torque unit: give one of {}", names.join(", "))
    })
}

impl FakeNetFtArgs {
    /// The configuration the fake's web server serves.
    pub fn calibration(&self) -> anyhow::Result<Calibration> {
        for (flag, value) in [
            ("--counts-per-force", self.counts_per_force),
            ("--counts-per-torque", self.counts_per_torque),
        ] {
            anyhow::ensure!(
                value.is_finite() && value > 0.0,
                "{flag} {value}: give a positive number"
            );
        }
        anyhow::ensure!(
            self.rate_hz > 0 && self.rate_hz <= 10_000,
            "--rate-hz {}: give 1..=10000",
            self.rate_hz
        );
        Ok(Calibration {
            counts_per_force: self.counts_per_force,
            counts_per_torque: self.counts_per_torque,
            force_unit: self.force_unit,
            torque_unit: self.torque_unit,
            rdt_rate_hz: Some(self.rate_hz),
            ..fake_calibration()
        })
    }
}

/// Runs the fake until `quit`, SIGTERM or SIGINT.
pub fn run(args: FakeNetFtArgs) -> anyhow::Result<()> {
    let calibration = args.calibration()?;
    let http = SocketAddr::new(args.bind.ip(), args.http_port);
    let fake = FakeNetFt::start_with(args.bind, http, args.rate_hz, calibration.clone()).map_err(|e| {
        anyhow::anyhow!(
            "cannot listen on {} (UDP) and {http} (TCP): {e}; pick another --bind or --http-port \
             (ports below 1024 need root or CAP_NET_BIND_SERVICE)",
            args.bind
        )
    })?;
    let shutdown = sandcell_ipc::runtime::install_shutdown_flag()?;
    say(&json!({
        "listening": true,
        "rdt": fake.addr().to_string(),
        "http": fake.http_addr().to_string(),
        "document": document_url(fake.addr(), fake.http_addr().port()),
        "calibration": calibration.describe(),
    }))?;

    let lines = stdin_lines();
    let interactive = std::io::stdin().is_terminal();
    loop {
        if shutdown.load(Ordering::Relaxed) {
            break;
        }
        match lines.recv_timeout(Duration::from_millis(100)) {
            Ok(line) => match command(&fake, &calibration, line.trim()) {
                Ok(Some(reply)) => say(&reply)?,
                Ok(None) => break,
                Err(error) => say(&json!({ "error": error }))?,
            },
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => {}
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => {
                if interactive {
                    break;
                }
                // Without a terminal, the end of stdin is no request to stop.
                while !shutdown.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(100));
                }
                break;
            }
        }
    }
    say(&json!({ "stopped": true, "stats": stats(&fake) }))
}

/// Stdin's lines on a channel (read on a thread of its own, so that a signal ends the program
/// while it waits for a line).
fn stdin_lines() -> crossbeam_channel::Receiver<String> {
    let (tx, rx) = crossbeam_channel::unbounded();
    let spawned = std::thread::Builder::new().name("fake-netft-stdin".into()).spawn(move || {
        for line in std::io::stdin().lock().lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    if let Err(error) = spawned {
        tracing::warn!(%error, "stdin not read: the fake takes no commands");
    }
    rx
}

fn say(value: &Value) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{value}")?;
    out.flush()?;
    Ok(())
}

fn stats(fake: &FakeNetFt) -> Value {
    let s = fake.stats();
    json!({
        "sent": s.sent, "dropped": s.dropped, "junk": s.junk, "starts": s.starts,
        "stops": s.stops, "bad_requests": s.bad_requests, "rdt_sequence": s.rdt_sequence,
        "ft_sequence": s.ft_sequence, "streaming": s.streaming, "pages": fake.pages_served(),
    })
}

/// One command line: its reply, `None` for `quit`, or what is wrong with it.
fn command(
    fake: &FakeNetFt,
    calibration: &Calibration,
    line: &str,
) -> Result<Option<Value>, String> {
    let mut words = line.split_whitespace();
    let Some(verb) = words.next() else { return Ok(Some(json!({ "ok": true }))) };
    let arg = words.next();
    let number = |what: &str| -> Result<u64, String> {
        let text = arg.ok_or_else(|| format!("{verb}: give {what}"))?;
        let parsed = match text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
            Some(hex) => u64::from_str_radix(hex, 16),
            None => text.parse(),
        };
        parsed.map_err(|_| format!("{verb} {text}: give {what} as a number"))
    };
    let count = |what: &str| {
        number(what).and_then(|n| u32::try_from(n).map_err(|_| format!("{verb}: {n} is too many")))
    };
    match verb {
        "drop" => fake.drop_next(count("the number of records")?),
        "short" => fake.send_short(count("the number of datagrams")?),
        "garbage" => fake.send_garbage(count("the number of datagrams")?),
        "status" => fake.set_status(count("the status word")?),
        "silent" => fake.go_silent(Duration::from_millis(number("the time in ms")?)),
        "reboot" => fake.reboot(Duration::from_millis(number("the time in ms")?)),
        "web" => match arg {
            Some("off") => fake.set_calibration(None),
            Some("on") => fake.set_calibration(Some(calibration.clone())),
            _ => return Err("web: give off or on".into()),
        },
        "stats" => return Ok(Some(stats(fake))),
        "quit" | "exit" => return Ok(None),
        _ => {
            return Err(format!(
                "unknown command {verb:?}: drop N, short N, garbage N, status WORD, silent MS, \
                 reboot MS, web off|on, stats, quit"
            ));
        }
    }
    Ok(Some(json!({ "ok": true, "done": line })))
}
