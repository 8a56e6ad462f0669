//! The process manager: starts the cell's processes, watches them, stops and restarts them.
//!
//! Every process runs in its own process group with a parent-death signal (SIGKILL), so none
//! outlives a supervisor that dies, and writes its stdout and stderr to `<state-dir>/logs/
//! <name>.log`. A process is ready when its first heartbeat says so. It is watched three ways:
//! its exit (`waitpid`), its iceoryx2 node (a node that iceoryx2 reports dead, for example
//! when the process that owns it is not the one started), and its heartbeat deadline (a hung
//! loop). A hung process gets SIGTERM, and SIGKILL after its grace period. Before a process is
//! started again, the resources of every dead node of the domain are removed, then it restarts
//! by its policy with exponential backoff; when its budget is used up it is `failed` and the
//! job faults with the reason.
//!
//! The manager runs on a thread of its own (the parent-death signal belongs to the thread that
//! forked, so it lives as long as the supervisor); the job reads [`ServiceStatus`] snapshots
//! and receives [`ProcessEvent`]s.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Receiver, Sender};
use sandcell_ipc::Domain;
use sandcell_ipc::msg::Health;

mod budget;
mod status;
mod watch;

pub use budget::{Decision, RestartBudget};
pub use status::{LoopTiming, ProcessEvent, ProcessSpec, ServiceStatus};
pub use watch::describe;

use status::lock;
use watch::{Request, Watch};

/// The manager's handle, owned by the job.
#[derive(Debug)]
pub struct ProcessManager {
    table: Arc<Mutex<Vec<ServiceStatus>>>,
    requests: Sender<Request>,
    events: Receiver<ProcessEvent>,
    thread: Option<JoinHandle<()>>,
}

/// The manager could not start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// A log folder cannot be created.
    #[error("cannot create the log folder {path}: {source}")]
    LogDir {
        /// The folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The manager's thread cannot start or open its ports.
    #[error("cannot start the process manager: {0}")]
    Thread(String),
}

impl ProcessManager {
    /// Starts every process of `specs` in `domain` and watches them.
    pub fn start(domain: &Domain, specs: Vec<ProcessSpec>) -> Result<Self, StartError> {
        for spec in &specs {
            if let Some(dir) = spec.log.parent() {
                std::fs::create_dir_all(dir)
                    .map_err(|source| StartError::LogDir { path: dir.to_owned(), source })?;
            }
        }
        let table = Arc::new(Mutex::new(
            specs
                .iter()
                .map(|s| ServiceStatus {
                    name: s.name.clone(),
                    health: Health::Stopped,
                    pid: 0,
                    restarts: 0,
                    generation: 0,
                    heartbeat_age: None,
                    state: None,
                    reason: String::new(),
                    enabled: !s.standby,
                    timing: LoopTiming::default(),
                })
                .collect(),
        ));
        let (requests, request_rx) = crossbeam_channel::unbounded();
        let (event_tx, events) = crossbeam_channel::unbounded();
        let (started_tx, started_rx) = crossbeam_channel::bounded(1);
        let thread = {
            let table = Arc::clone(&table);
            let domain = domain.clone();
            std::thread::Builder::new()
                .name("processes".into())
                .spawn(move || {
                    let mut watch = match Watch::new(&domain, specs, table, event_tx) {
                        Ok(watch) => {
                            let _ = started_tx.send(Ok(()));
                            watch
                        }
                        Err(e) => {
                            let _ = started_tx.send(Err(e));
                            return;
                        }
                    };
                    watch.run(&request_rx);
                })
                .map_err(|e| StartError::Thread(e.to_string()))?
        };
        match started_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(message)) => return Err(StartError::Thread(message)),
            Err(_) => return Err(StartError::Thread("the manager thread ended".to_owned())),
        }
        Ok(Self { table, requests, events, thread: Some(thread) })
    }

    /// A snapshot of every service.
    pub fn statuses(&self) -> Vec<ServiceStatus> {
        lock(&self.table).clone()
    }

    /// A snapshot of one service.
    pub fn status(&self, name: &str) -> Option<ServiceStatus> {
        lock(&self.table).iter().find(|s| s.name == name).cloned()
    }

    /// The events that happened since the last call.
    pub fn events(&self) -> Vec<ProcessEvent> {
        self.events.try_iter().collect()
    }

    /// Waits up to `timeout` for the next event.
    pub fn next_event(&self, timeout: Duration) -> Option<ProcessEvent> {
        self.events.recv_timeout(timeout).ok()
    }

    /// Starts a standby service (or one that was disabled), with a fresh restart budget.
    pub fn enable(&self, service: &str) {
        let _ = self.requests.send(Request::Enable(service.to_owned()));
    }

    /// Stops a service for `reason` (SIGTERM, SIGKILL after its grace) and keeps it stopped
    /// until it is enabled again.
    pub fn disable(&self, service: &str, reason: &str) {
        let _ = self.requests.send(Request::Disable(service.to_owned(), reason.to_owned()));
    }

    /// Sets the value after `flag` in a service's arguments (appends both if absent), for its
    /// next start.
    pub fn set_arg(&self, service: &str, flag: &str, value: &str) {
        let _ = self.requests.send(Request::SetArg(service.into(), flag.into(), value.into()));
    }

    /// Stops every process (SIGTERM, SIGKILL after each one's grace) and removes what dead
    /// nodes left.
    pub fn shutdown(mut self) {
        self.stop_all();
    }

    fn stop_all(&mut self) {
        let _ = self.requests.send(Request::Shutdown);
        if let Some(thread) = self.thread.take()
            && thread.join().is_err()
        {
            tracing::error!("the process manager thread panicked");
        }
    }
}

impl Drop for ProcessManager {
    fn drop(&mut self) {
        self.stop_all();
    }
}
