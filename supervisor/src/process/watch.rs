//! The manager's thread: it starts the processes, reaps them, reads their heartbeats and the
//! domain's node list, stops hung ones, cleans up after dead ones and restarts them by their
//! budget.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crossbeam_channel::{Receiver, Sender};
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{Health, ServiceState};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::HEARTBEAT;

use super::budget::{Decision, RestartBudget};
use super::status::{LoopTiming, ProcessEvent, ProcessSpec, ServiceStatus, lock};

/// How often the manager looks at its processes.
const POLL: Duration = Duration::from_millis(10);
/// How often it lists the domain's nodes.
const NODE_POLL: Duration = Duration::from_millis(250);

/// What the job asks of the manager's thread.
pub(super) enum Request {
    Shutdown,
    Enable(String),
    Disable(String, String),
    SetArg(String, String, String),
}

/// Where a managed process is in its life.
#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Started, waiting for its first ready heartbeat.
    Starting { since: Instant },
    /// Ready.
    Running,
    /// SIGTERM sent; SIGKILL at `since + grace`.
    Stopping { since: Instant, killed: bool, reason: String, restart: bool },
    /// Ended; starts again at `at`.
    Backoff { at: Instant },
    /// Ended and stays so.
    Ended,
    /// Restart budget used up.
    Failed { reason: String },
}

#[derive(Debug)]
struct Managed {
    spec: ProcessSpec,
    budget: RestartBudget,
    phase: Phase,
    child: Option<Child>,
    /// Pid of the process that heartbeats (the child, or whatever the child started).
    beat_pid: Option<u32>,
    last_beat: Option<(Instant, ServiceState, String)>,
    /// The loop timing of the instances that ended, and of the running one.
    timing_before: LoopTiming,
    timing: LoopTiming,
    restarts: u32,
    generation: u64,
    enabled: bool,
}

pub(super) struct Watch {
    domain: Domain,
    managed: Vec<Managed>,
    table: Arc<Mutex<Vec<ServiceStatus>>>,
    events: Sender<ProcessEvent>,
    heartbeats: sandcell_ipc::port::Receiver<sandcell_ipc::msg::Heartbeat>,
    _node: sandcell_ipc::port::CellNode,
    last_node_poll: Instant,
}

impl Watch {
    pub(super) fn new(
        domain: &Domain,
        specs: Vec<ProcessSpec>,
        table: Arc<Mutex<Vec<ServiceStatus>>>,
        events: Sender<ProcessEvent>,
    ) -> Result<Self, String> {
        let node = create_node("supervisor-watch", domain).map_err(|e| e.to_string())?;
        let heartbeats = HEARTBEAT.receiver(&node, 256).map_err(|e| e.to_string())?;
        let now = Instant::now();
        let managed = specs
            .into_iter()
            .map(|spec| Managed {
                budget: RestartBudget::new(&spec.settings),
                phase: if spec.standby { Phase::Ended } else { Phase::Backoff { at: now } },
                enabled: !spec.standby,
                spec,
                child: None,
                beat_pid: None,
                last_beat: None,
                timing_before: LoopTiming::default(),
                timing: LoopTiming::default(),
                restarts: 0,
                generation: 0,
            })
            .collect();
        Ok(Self {
            domain: domain.clone(),
            managed,
            table,
            events,
            heartbeats,
            _node: node,
            last_node_poll: now,
        })
    }

    fn emit(&self, event: ProcessEvent) {
        tracing::info!(?event, "process");
        let _ = self.events.send(event);
    }

    pub(super) fn run(&mut self, requests: &Receiver<Request>) {
        let mut shutting_down = false;
        loop {
            while !shutting_down && let Ok(request) = requests.try_recv() {
                shutting_down = self.handle(request);
            }
            self.receive_heartbeats();
            let now = Instant::now();
            let nodes = if now.duration_since(self.last_node_poll) >= NODE_POLL {
                self.last_node_poll = now;
                sandcell_ipc::nodes::list(&self.domain).ok()
            } else {
                None
            };
            for i in 0..self.managed.len() {
                self.step(i, now, nodes.as_deref(), shutting_down);
            }
            self.publish(now);
            let all_ended = self.managed.iter().all(|m| {
                m.child.is_none() && matches!(m.phase, Phase::Ended | Phase::Failed { .. })
            });
            if shutting_down && all_ended {
                self.clean("the supervisor stops");
                return;
            }
            if shutting_down {
                std::thread::sleep(POLL);
            } else if let Ok(request) = requests.recv_timeout(POLL) {
                shutting_down = self.handle(request);
            }
        }
    }

    /// Acts on a request; true when it is the shutdown.
    fn handle(&mut self, request: Request) -> bool {
        match request {
            Request::Shutdown => {
                self.begin_shutdown();
                return true;
            }
            Request::Enable(name) => {
                if let Some(i) = self.managed.iter().position(|m| m.spec.name == name)
                    && self.managed[i].child.is_none()
                {
                    let m = &mut self.managed[i];
                    m.enabled = true;
                    m.budget = RestartBudget::new(&m.spec.settings);
                    m.phase = Phase::Backoff { at: Instant::now() };
                }
            }
            Request::SetArg(name, flag, value) => {
                if let Some(m) = self.managed.iter_mut().find(|m| m.spec.name == name) {
                    let args = &mut m.spec.args;
                    match args.iter().position(|a| *a == flag) {
                        Some(at) if at + 1 < args.len() => args[at + 1] = value,
                        _ => args.extend([flag, value]),
                    }
                }
            }
            Request::Disable(name, reason) => {
                if let Some(i) = self.managed.iter().position(|m| m.spec.name == name) {
                    self.managed[i].enabled = false;
                    self.begin_stop(i, &reason, false);
                    if let Phase::Stopping { restart, .. } = &mut self.managed[i].phase {
                        *restart = false;
                    }
                    if self.managed[i].child.is_none() {
                        self.managed[i].phase = Phase::Ended;
                    }
                }
            }
        }
        false
    }

    fn begin_shutdown(&mut self) {
        for i in 0..self.managed.len() {
            self.begin_stop(i, "the supervisor stops", false);
            if self.managed[i].child.is_none() {
                self.managed[i].phase = Phase::Ended;
            }
        }
    }

    fn receive_heartbeats(&mut self) {
        loop {
            let beat = match self.heartbeats.receive() {
                Ok(Some(sample)) => *sample.payload(),
                Ok(None) => break,
                Err(error) => {
                    tracing::warn!(%error, "heartbeat receive failed");
                    break;
                }
            };
            let Some(state) = beat.state() else { continue };
            let now = Instant::now();
            // A heartbeat belongs to the service whose child has its pid, or whose child
            // started the process that sends it (an external command's wrapper).
            let found = self.managed.iter_mut().find(|m| {
                m.child.as_ref().is_some_and(|c| c.id() == beat.pid) || m.beat_pid == Some(beat.pid)
            });
            let found = match found {
                Some(m) => Some(m),
                None => {
                    let group = crate::procfs::process_group(beat.pid);
                    self.managed
                        .iter_mut()
                        .find(|m| m.child.as_ref().is_some_and(|c| Some(c.id()) == group))
                }
            };
            if let Some(m) = found {
                m.beat_pid = Some(beat.pid);
                m.last_beat = Some((now, state, beat.fault.as_str().to_owned()));
                m.timing = LoopTiming::of(&beat);
            }
        }
    }

    fn step(
        &mut self,
        i: usize,
        now: Instant,
        nodes: Option<&[sandcell_ipc::nodes::NodeInfo]>,
        shutting_down: bool,
    ) {
        let exited = self.managed[i].child.as_mut().and_then(|c| c.try_wait().ok().flatten());
        if let Some(status) = exited {
            self.on_exit(i, status, now, shutting_down);
            return;
        }
        let m = &self.managed[i];
        let name = m.spec.name.clone();
        match m.phase.clone() {
            Phase::Starting { since } => {
                let ready =
                    m.last_beat.as_ref().is_some_and(|(_, s, _)| *s != ServiceState::Starting);
                if ready {
                    self.managed[i].phase = Phase::Running;
                    self.emit(ProcessEvent::Ready { service: name });
                } else if now.duration_since(since) > m.spec.settings.ready_timeout() {
                    let reason = format!(
                        "not ready within {:.1} s of its start",
                        m.spec.settings.ready_timeout_s
                    );
                    self.begin_stop(i, &reason, true);
                } else if let Some(reason) = self.node_dead(i, nodes) {
                    self.kill_now(i, &reason);
                }
            }
            Phase::Running => {
                let (at, state, _) = m.last_beat.clone().expect("running has a heartbeat");
                let deadline = if state == ServiceState::Busy {
                    m.spec.settings.busy_timeout()
                } else {
                    m.spec.settings.heartbeat_timeout()
                };
                let age = now.duration_since(at);
                if age > deadline {
                    let reason = format!(
                        "hung: no heartbeat for {} ms (deadline {} ms while {})",
                        age.as_millis(),
                        deadline.as_millis(),
                        state.name()
                    );
                    self.begin_stop(i, &reason, true);
                } else if let Some(reason) = self.node_dead(i, nodes) {
                    self.kill_now(i, &reason);
                }
            }
            Phase::Stopping { since, killed: false, .. }
                if now.duration_since(since) > m.spec.settings.stop_grace() =>
            {
                self.signal(i, libc::SIGKILL);
                if let Phase::Stopping { killed, .. } = &mut self.managed[i].phase {
                    *killed = true;
                }
                self.emit(ProcessEvent::Killed { service: name });
            }
            Phase::Backoff { at } if !shutting_down && now >= at => {
                self.spawn(i, now);
            }
            _ => {}
        }
    }

    /// The reason to kill service `i` if iceoryx2 reports the node of its heartbeating process
    /// dead.
    fn node_dead(
        &self,
        i: usize,
        nodes: Option<&[sandcell_ipc::nodes::NodeInfo]>,
    ) -> Option<String> {
        let pid = self.managed[i].beat_pid? as i32;
        let nodes = nodes?;
        let dead =
            nodes.iter().any(|n| n.pid == pid && n.liveness == sandcell_ipc::nodes::Liveness::Dead);
        let alive = nodes
            .iter()
            .any(|n| n.pid == pid && n.liveness == sandcell_ipc::nodes::Liveness::Alive);
        (dead && !alive).then(|| format!("its iceoryx2 node (pid {pid}) is dead"))
    }

    fn signal(&self, i: usize, signal: libc::c_int) {
        if let Some(child) = &self.managed[i].child {
            // SAFETY: plain syscall; the child leads its own process group (see `spawn`), so
            // this reaches it and everything it started, and nothing else.
            unsafe {
                libc::killpg(child.id() as libc::pid_t, signal);
            }
        }
    }

    fn begin_stop(&mut self, i: usize, reason: &str, restart: bool) {
        if self.managed[i].child.is_none()
            || matches!(self.managed[i].phase, Phase::Stopping { .. })
        {
            return;
        }
        self.signal(i, libc::SIGTERM);
        self.managed[i].phase = Phase::Stopping {
            since: Instant::now(),
            killed: false,
            reason: reason.to_owned(),
            restart,
        };
        self.emit(ProcessEvent::Stopping {
            service: self.managed[i].spec.name.clone(),
            reason: reason.to_owned(),
        });
    }

    fn kill_now(&mut self, i: usize, reason: &str) {
        self.signal(i, libc::SIGKILL);
        self.managed[i].phase = Phase::Stopping {
            since: Instant::now(),
            killed: true,
            reason: reason.to_owned(),
            restart: true,
        };
        self.emit(ProcessEvent::Stopping {
            service: self.managed[i].spec.name.clone(),
            reason: reason.to_owned(),
        });
        self.emit(ProcessEvent::Killed { service: self.managed[i].spec.name.clone() });
    }

    fn on_exit(&mut self, i: usize, status: ExitStatus, now: Instant, shutting_down: bool) {
        let name = self.managed[i].spec.name.clone();
        self.managed[i].child = None;
        self.managed[i].beat_pid = None;
        self.managed[i].last_beat = None;
        let ended = std::mem::take(&mut self.managed[i].timing);
        self.managed[i].timing_before = self.managed[i].timing_before.plus(ended);
        let (requested_stop, stop_reason) = match &self.managed[i].phase {
            Phase::Stopping { restart, reason, .. } => (!*restart, Some(reason.clone())),
            _ => (false, None),
        };
        let failure = !requested_stop && (!status.success() || stop_reason.is_some());
        self.emit(ProcessEvent::Exited {
            service: name.clone(),
            status: describe(status),
            failure,
        });
        self.clean(&name);
        if requested_stop || shutting_down {
            self.managed[i].phase = Phase::Ended;
            return;
        }
        let reason = stop_reason.unwrap_or_else(|| format!("it ended ({})", describe(status)));
        match self.managed[i].budget.decide(now, failure) {
            Decision::Restart { after, in_window } => {
                self.managed[i].phase = Phase::Backoff { at: now + after };
                self.set_reason(i, &reason);
                self.emit(ProcessEvent::RestartScheduled { service: name, after, in_window });
            }
            Decision::Stay => self.managed[i].phase = Phase::Ended,
            Decision::GiveUp(why) => {
                let reason = format!("{reason}; {why}");
                self.managed[i].phase = Phase::Failed { reason: reason.clone() };
                self.emit(ProcessEvent::GaveUp { service: name, reason });
            }
        }
    }

    fn set_reason(&self, i: usize, reason: &str) {
        lock(&self.table)[i].reason = reason.to_owned();
    }

    /// Removes the resources of the domain's dead nodes.
    fn clean(&self, service: &str) {
        match sandcell_ipc::nodes::remove_dead(&self.domain) {
            Ok(cleanup) => {
                for (node, why) in &cleanup.failed {
                    tracing::warn!(
                        node = node.name,
                        pid = node.pid,
                        why,
                        "stale resources not removed"
                    );
                }
                if !cleanup.removed.is_empty() {
                    self.emit(ProcessEvent::Cleaned {
                        service: service.to_owned(),
                        nodes: cleanup.removed.iter().map(|n| (n.name.clone(), n.pid)).collect(),
                    });
                }
            }
            Err(error) => tracing::warn!(%error, "cannot look for dead nodes"),
        }
    }

    fn spawn(&mut self, i: usize, now: Instant) {
        let name = self.managed[i].spec.name.clone();
        self.clean(&name);
        let spec = &self.managed[i].spec;
        let log = std::fs::OpenOptions::new().create(true).append(true).open(&spec.log);
        let result = log.and_then(|out| {
            let err = out.try_clone()?;
            let mut command = Command::new(&spec.program);
            command
                .args(&spec.args)
                .envs(spec.env.iter().map(|(k, v)| (k.as_str(), v.as_str())))
                .stdin(Stdio::null())
                .stdout(Stdio::from(out))
                .stderr(Stdio::from(err))
                .process_group(0);
            let parent = std::process::id() as libc::pid_t;
            // SAFETY: between fork and exec only async-signal-safe calls (prctl, getppid, _exit).
            unsafe {
                command.pre_exec(move || {
                    if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    // The supervisor died between fork and prctl: do not run at all.
                    if libc::getppid() != parent {
                        libc::_exit(1);
                    }
                    Ok(())
                });
            }
            command.spawn()
        });
        let generation = self.managed[i].generation + 1;
        match result {
            Ok(child) => {
                let pid = child.id();
                let m = &mut self.managed[i];
                if m.generation > 0 {
                    m.restarts += 1;
                }
                m.generation = generation;
                m.child = Some(child);
                m.phase = Phase::Starting { since: now };
                self.emit(ProcessEvent::Started { service: name, pid });
            }
            Err(error) => {
                let reason = format!(
                    "cannot start {} ({}): {error}",
                    self.managed[i].spec.program.display(),
                    self.managed[i].spec.log.display()
                );
                self.managed[i].generation = generation;
                match self.managed[i].budget.decide(now, true) {
                    Decision::Restart { after, in_window } => {
                        self.managed[i].phase = Phase::Backoff { at: now + after };
                        self.set_reason(i, &reason);
                        self.emit(ProcessEvent::RestartScheduled {
                            service: name,
                            after,
                            in_window,
                        });
                    }
                    Decision::Stay | Decision::GiveUp(_) => {
                        self.managed[i].phase = Phase::Failed { reason: reason.clone() };
                        self.emit(ProcessEvent::GaveUp { service: name, reason });
                    }
                }
            }
        }
    }

    fn publish(&self, now: Instant) {
        let mut table = lock(&self.table);
        for (m, line) in self.managed.iter().zip(table.iter_mut()) {
            line.pid = m.child.as_ref().map_or(0, Child::id);
            line.restarts = m.restarts;
            line.generation = m.generation;
            line.heartbeat_age = m.last_beat.as_ref().map(|(at, _, _)| now.duration_since(*at));
            line.state = m.last_beat.as_ref().map(|(_, s, _)| *s);
            line.timing = m.timing_before.plus(m.timing);
            line.enabled = m.enabled;
            line.health = match &m.phase {
                Phase::Starting { .. } => Health::Starting,
                Phase::Running => match m.last_beat.as_ref() {
                    Some((_, ServiceState::Degraded, _)) => Health::Degraded,
                    _ => Health::Healthy,
                },
                Phase::Stopping { restart: true, .. } => Health::Hung,
                Phase::Stopping { restart: false, .. } | Phase::Ended => Health::Stopped,
                Phase::Backoff { .. } if m.generation == 0 => Health::Stopped,
                Phase::Backoff { .. } => Health::Dead,
                Phase::Failed { .. } => Health::Failed,
            };
            match &m.phase {
                Phase::Failed { reason } => line.reason.clone_from(reason),
                Phase::Stopping { reason, restart: true, .. } => line.reason.clone_from(reason),
                Phase::Running => {
                    if let Some((_, ServiceState::Degraded, fault)) = &m.last_beat {
                        line.reason.clone_from(fault);
                    } else {
                        line.reason.clear();
                    }
                }
                _ => {}
            }
        }
    }
}

/// An exit status in words.
pub fn describe(status: ExitStatus) -> String {
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exit status {code}"),
        (None, Some(signal)) => format!("signal {signal} ({})", signal_name(signal)),
        _ => "unknown status".to_owned(),
    }
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGKILL => "SIGKILL",
        libc::SIGTERM => "SIGTERM",
        libc::SIGSEGV => "SIGSEGV",
        libc::SIGABRT => "SIGABRT",
        libc::SIGINT => "SIGINT",
        libc::SIGBUS => "SIGBUS",
        _ => "signal",
    }
}

#[cfg(test)]
mod tests {
    use std::os::unix::process::ExitStatusExt;
    use std::process::ExitStatus;

    use super::*;

    #[test]
    fn exit_statuses_are_described_in_words() {
        assert_eq!(describe(ExitStatus::from_raw(0)), "exit status 0");
        assert_eq!(describe(ExitStatus::from_raw(3 << 8)), "exit status 3");
        assert_eq!(describe(ExitStatus::from_raw(9)), "signal 9 (SIGKILL)");
    }
}
