//! Whose commands a drive obeys: a drive backend (the simulator's robot, a servo driver) takes
//! joint commands only from the processes of its own cell, and drops, counts and reports any
//! other publisher's (a replayed recording, a test tool in the wrong domain, a stray process).
//! A publisher is judged once, at its first sample.
//!
//! The cell's processes are those its supervisor started: the drive backend's parent (the
//! supervisor, or whatever started the backend by hand) and the parent's other children (the
//! controller). A sample's publisher is known from iceoryx2 ([`Receiver::publisher_pid`]: the
//! process iceoryx2 recorded for the publisher), never from a field the sender fills in, and its
//! parent from `/proc`.

use std::collections::HashMap;

use crate::owners;
use crate::port::{Received, Receiver};

/// How long a stray publisher's report stays in the heartbeat after its last sample, ns.
const STRAY_REPORT_NS: u64 = 2_000_000_000;

/// One publisher of the gated service.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PublisherCount {
    /// Its process; `None` if it was gone before its first sample was looked at.
    pub pid: Option<u32>,
    /// Its command line.
    pub command: String,
    /// Its samples are obeyed.
    pub obeyed: bool,
    /// Samples received from it.
    pub samples: u64,
}

/// The gate of one command service.
#[derive(Debug)]
pub struct CommandGate {
    what: &'static str,
    parent: u32,
    publishers: HashMap<u128, PublisherCount>,
    /// The newest stray: its pid and when its last sample came (monotonic ns).
    last_stray: Option<(u32, u64)>,
}

impl CommandGate {
    /// A gate for `what` (`"joint commands"`) of this process.
    pub fn new(what: &'static str) -> Self {
        // SAFETY: getppid has no preconditions and cannot fail.
        let parent = unsafe { libc::getppid() } as u32;
        Self { what, parent, publishers: HashMap::new(), last_stray: None }
    }

    /// True if `sample` (received by `receiver`) comes from a process of the cell; counts it.
    /// A new publisher is logged once: obeyed at info, a stray as a warning.
    pub fn admit<T: std::fmt::Debug + Copy + iceoryx2::prelude::ZeroCopySend>(
        &mut self,
        receiver: &Receiver<T>,
        sample: &Received<T>,
        now_ns: u64,
    ) -> bool {
        let parent = self.parent;
        let what = self.what;
        let entry = self.publishers.entry(receiver.publisher_id(sample)).or_insert_with(|| {
            let pid = receiver.publisher_pid(sample);
            let obeyed =
                pid.is_some_and(|pid| pid == parent || owners::parent_of(pid) == Some(parent));
            let command = pid.map_or_else(|| "gone".to_owned(), owners::command_of);
            match pid {
                Some(pid) if obeyed => {
                    tracing::info!(pid, %command, "{what} from a process of the cell obeyed");
                }
                Some(pid) => tracing::warn!(
                    pid,
                    %command,
                    "{what} from an unknown publisher (pid {pid}) ignored: it is not a process \
                     of this cell"
                ),
                None => tracing::debug!("{what} from a publisher already gone ignored"),
            }
            PublisherCount { pid, command, obeyed, samples: 0 }
        });
        entry.samples += 1;
        if !entry.obeyed
            && let Some(pid) = entry.pid
        {
            self.last_stray = Some((pid, now_ns));
        }
        entry.obeyed
    }

    /// The report while a stray publishes (and for two seconds after its last sample), for the
    /// heartbeat: `joint commands from an unknown publisher (pid N) ignored`.
    pub fn fault(&self, now_ns: u64) -> Option<String> {
        let (pid, at) = self.last_stray?;
        (now_ns.saturating_sub(at) < STRAY_REPORT_NS)
            .then(|| format!("{} from an unknown publisher (pid {pid}) ignored", self.what))
    }

    /// Every publisher seen so far, the most samples first.
    pub fn counts(&self) -> Vec<PublisherCount> {
        let mut counts: Vec<PublisherCount> = self.publishers.values().cloned().collect();
        counts.sort_by_key(|c| std::cmp::Reverse(c.samples));
        counts
    }

    /// Logs [`CommandGate::counts`], one line per publisher (at the end of a run): as warnings
    /// if a stray was among them, else at info.
    pub fn log_counts(&self) {
        let strays = self.publishers.values().any(|p| !p.obeyed && p.pid.is_some());
        for count in self.counts() {
            let pid = count.pid.unwrap_or(0);
            let (command, obeyed, samples) = (&count.command, count.obeyed, count.samples);
            if strays {
                tracing::warn!(pid, obeyed, samples, %command, "{} by publisher", self.what);
            } else {
                tracing::info!(pid, obeyed, samples, %command, "{} by publisher", self.what);
            }
        }
    }
}
