//! A stray: a process that is not of the cell publishing joint commands into the cell's domain
//! (this test process, which did not start the cell's simulator). It answers every joint state
//! with a command for that tick, as a controller does, so that a lockstep simulator would take
//! it in the controller's place; each command asks for large torques that would throw the robot
//! about if a drive obeyed them.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use sandcell_ipc::msg::{CommandMode, JointCommand};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{JOINT_COMMAND, JOINT_STATE};
use sandcell_ipc::testing::TestDomain;

/// The stray's publishing thread; [`Stray::stop`] ends it.
pub struct Stray {
    stop: Arc<AtomicBool>,
    sent: Arc<AtomicU64>,
    thread: Option<JoinHandle<()>>,
}

impl Stray {
    /// Starts publishing into `domain`.
    pub fn start(domain: &TestDomain) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let sent = Arc::new(AtomicU64::new(0));
        let domain = domain.domain().clone();
        let thread = {
            let (stop, sent) = (stop.clone(), sent.clone());
            std::thread::spawn(move || {
                let node = create_node("stray", &domain).unwrap();
                let states = JOINT_STATE.receiver(&node, 64).unwrap();
                let mut commands = JOINT_COMMAND.sender(&node).unwrap();
                while !stop.load(Ordering::Relaxed) {
                    while let Some(sample) = states.receive().unwrap() {
                        let command = JointCommand {
                            tick: sample.payload().tick,
                            tau: [400.0, -400.0, 80.0, 30.0],
                            mode: CommandMode::Torque.code(),
                            ..Default::default()
                        };
                        commands.send(command).unwrap();
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
                    states.wait(Duration::from_millis(20)).unwrap();
                }
            })
        };
        Self { stop, sent, thread: Some(thread) }
    }

    /// Commands sent so far.
    pub fn sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    /// Stops publishing; the commands sent.
    pub fn stop(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            thread.join().expect("the stray's thread");
        }
        self.sent()
    }
}

impl Drop for Stray {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// What the simulator's log (`<state>/logs/sim.log`) says of the joint commands' publishers at
/// its end: (pid, obeyed, samples) per publisher, and how often the stray `pid` was reported.
pub fn sim_publishers(log: &std::path::Path, stray: u32) -> (Vec<(u32, bool, u64)>, usize) {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let field = |line: &str, key: &str| -> Option<String> {
        let at = line.find(&format!(" {key}="))? + key.len() + 2;
        Some(line[at..].split_whitespace().next()?.to_owned())
    };
    let counts = text
        .lines()
        .filter(|l| l.contains("joint commands by publisher"))
        .filter_map(|l| {
            Some((
                field(l, "pid")?.parse().ok()?,
                field(l, "obeyed")? == "true",
                field(l, "samples")?.parse().ok()?,
            ))
        })
        .collect();
    let reported = text
        .lines()
        .filter(|l| {
            l.contains(&format!("joint commands from an unknown publisher (pid {stray}) ignored"))
        })
        .count();
    (counts, reported)
}
