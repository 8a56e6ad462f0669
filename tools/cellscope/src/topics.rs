//! The cell's topics by name, and `echo`.

use std::io::Write as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context;
use sandcell_ipc::Domain;
use sandcell_ipc::runtime::create_node;

use sandcell_ipc::describe::{Describe, DescribeSlice, text};

/// Runs `$fixed` with `$t` bound to the fixed-size topic called `$name`, or `$slice` with `$s`
/// bound to the header-and-slice topic; `Err` for any other name.
macro_rules! with_topic {
    ($name:expr, |$t:ident| $fixed:expr, |$s:ident| $slice:expr) => {{
        use sandcell_ipc::services::*;
        let name: &str = $name;
        if name == JOINT_STATE.name {
            let $t = &JOINT_STATE;
            Ok($fixed)
        } else if name == JOINT_COMMAND.name {
            let $t = &JOINT_COMMAND;
            Ok($fixed)
        } else if name == ROBOT_STATUS.name {
            let $t = &ROBOT_STATUS;
            Ok($fixed)
        } else if name == WRENCH.name {
            let $t = &WRENCH;
            Ok($fixed)
        } else if name == SENSOR_STATUS.name {
            let $t = &SENSOR_STATUS;
            Ok($fixed)
        } else if name == IO_STATE.name {
            let $t = &IO_STATE;
            Ok($fixed)
        } else if name == BELT_STATE.name {
            let $t = &BELT_STATE;
            Ok($fixed)
        } else if name == OBJECT_MODEL.name {
            let $t = &OBJECT_MODEL;
            Ok($fixed)
        } else if name == CONTROLLER_STATUS.name {
            let $t = &CONTROLLER_STATUS;
            Ok($fixed)
        } else if name == INSPECTION.name {
            let $t = &INSPECTION;
            Ok($fixed)
        } else if name == CELL_STATE.name {
            let $t = &CELL_STATE;
            Ok($fixed)
        } else if name == HEARTBEAT.name {
            let $t = &HEARTBEAT;
            Ok($fixed)
        } else if name == SCANNER_CLOUD.name {
            let $s = &SCANNER_CLOUD;
            Ok($slice)
        } else if name == MERGED_CLOUD.name {
            let $s = &MERGED_CLOUD;
            Ok($slice)
        } else if name == TRAJECTORY.name {
            let $s = &TRAJECTORY;
            Ok($slice)
        } else {
            Err($crate::topics::not_a_topic(name))
        }
    }};
}
pub(crate) use with_topic;

/// The error for a name that is no topic.
pub fn not_a_topic(name: &str) -> anyhow::Error {
    match sandcell_ipc::services::lookup(name) {
        Some(_) => anyhow::anyhow!(
            "{name} is request-response: its requests go from one client to one server and \
             cannot be watched; watch a topic (`cellscope services` lists them)"
        ),
        None => anyhow::anyhow!("unknown service {name:?}: `cellscope services` lists the cell's"),
    }
}

/// Every topic of the cell (publish-subscribe services), by name.
pub fn all() -> Vec<&'static str> {
    sandcell_ipc::services::catalogue()
        .into_iter()
        .filter(|s| s.pattern == sandcell_ipc::services::Pattern::PublishSubscribe)
        .map(|s| s.name)
        .collect()
}

/// When a watch ends.
#[derive(Debug, Clone)]
pub struct Until {
    count: Option<u64>,
    deadline: Option<Instant>,
    stop: Arc<AtomicBool>,
}

impl Until {
    /// After `count` samples, after `duration`, or on SIGINT/SIGTERM.
    pub fn new(count: Option<u64>, duration: Option<Duration>, stop: &Arc<AtomicBool>) -> Self {
        Self { count, deadline: duration.map(|d| Instant::now() + d), stop: Arc::clone(stop) }
    }

    /// True once `seen` samples (or the time, or a signal) end the watch.
    pub fn done(&self, seen: u64) -> bool {
        self.stop.load(Ordering::Relaxed)
            || self.count.is_some_and(|c| seen >= c)
            || self.deadline.is_some_and(|d| Instant::now() >= d)
    }
}

/// `echo SERVICE`.
pub fn echo(
    domain: &Domain,
    service: &str,
    json: bool,
    count: Option<u64>,
    duration: Option<Duration>,
    stop: &Arc<AtomicBool>,
) -> anyhow::Result<()> {
    let node = create_node(&format!("cellscope-echo-{}", std::process::id()), domain)?;
    let until = Until::new(count, duration, stop);
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut seen = 0u64;
    let mut emit = |value: serde_json::Value| -> bool {
        let line = if json { value.to_string() } else { text(&value) };
        // A closed pipe (`| head`) ends the echo quietly.
        writeln!(out, "{line}").and_then(|()| out.flush()).is_ok()
    };
    with_topic!(
        service,
        |topic| {
            let rx = topic.receiver(&node, 1024).context("subscribing")?;
            'outer: while !until.done(seen) {
                rx.wait(Duration::from_millis(50))?;
                while let Some(sample) = rx.receive()? {
                    seen += 1;
                    if !emit(sample.payload().json()) || until.done(seen) {
                        break 'outer;
                    }
                }
            }
        },
        |topic| {
            let rx = topic.receiver(&node, 4).context("subscribing")?;
            'outer: while !until.done(seen) {
                rx.wait(Duration::from_millis(50))?;
                while let Some(sample) = rx.receive()? {
                    seen += 1;
                    if !emit(sample.user_header().json(sample.payload())) || until.done(seen) {
                        break 'outer;
                    }
                }
            }
        }
    )?;
    Ok(())
}
