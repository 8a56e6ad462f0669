//! The small runtime every process of the cell shares: node creation in the cell's domain,
//! logging, clean shutdown on SIGTERM/SIGINT, heartbeats, the cell clock (from
//! [`crate::clock`]), real-time scheduling for the 1 kHz processes, and the gate that keeps a
//! drive to its own cell's commands ([`CommandGate`]). It sits on top of the
//! ports: the heartbeat is a catalogue service like any other.
//!
//! ```no_run
//! use sandcell_ipc::runtime::{ClockMode, Runtime, RuntimeOptions};
//! use sandcell_ipc::Domain;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let mut rt = Runtime::start(RuntimeOptions::new("modeler", Domain::from_env_or("cell")?))?;
//! rt.heartbeat.set_state(sandcell_ipc::msg::ServiceState::Ready);
//! while !rt.shutdown_requested() {
//!     // ... wait on a port with a timeout of at most the heartbeat period, handle work ...
//!     rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
//! }
//! # Ok(())
//! # }
//! ```

mod command_gate;
mod heartbeat;
mod logging;
mod readable;
mod realtime;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::prelude::{NodeBuilder, NodeName, SignalHandlingMode, ipc};

pub use command_gate::{CommandGate, PublisherCount};
pub use heartbeat::{HEARTBEAT_PERIOD, HeartbeatSender};
pub use logging::{LOG_ENV, init_logging, init_logging_to_file};
pub use readable::wait_readable;
pub use realtime::{RealtimeConfig, RealtimeStatus, enable_realtime, normal_scheduling};

pub use crate::clock::{CellClock, ClockMode, Tick, Ticker, mono_now_ns};
use crate::domain::Domain;
use crate::msg::ServiceState;
use crate::port::{CellNode, OpenError};

/// How a process starts.
#[derive(Debug, Clone)]
pub struct RuntimeOptions {
    /// The process's service name (node name, heartbeat name, log tag).
    pub service: String,
    /// The cell's domain.
    pub domain: Domain,
    /// The clock mode.
    pub clock: ClockMode,
    /// Real-time scheduling, for the 1 kHz processes; `None` for the others.
    pub realtime: Option<RealtimeConfig>,
}

impl RuntimeOptions {
    /// A process without real-time needs, in realtime clock mode.
    pub fn new(service: &str, domain: Domain) -> Self {
        Self { service: service.to_owned(), domain, clock: ClockMode::Realtime, realtime: None }
    }
}

/// A process could not start.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    /// A file of the domain is another user's or could not be made private.
    #[error(transparent)]
    Access(#[from] crate::domain::AccessError),
    /// The domain cannot be used as it is named.
    #[error(transparent)]
    Domain(#[from] crate::domain::DomainError),
    /// The iceoryx2 node could not be created.
    #[error(
        "cannot create the iceoryx2 node {service:?} in domain {domain:?}: {detail}; check that \
         /dev/shm and the iceoryx2 root ({root}) are writable by this user"
    )]
    Node {
        /// Service name.
        service: String,
        /// Domain name.
        domain: String,
        /// iceoryx2 root directory.
        root: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The heartbeat service could not be opened.
    #[error(transparent)]
    Heartbeat(#[from] OpenError),
    /// The signal handlers could not be installed.
    #[error("cannot install the SIGTERM/SIGINT handlers: {0}")]
    Signals(std::io::Error),
}

/// The runtime of one process.
#[derive(Debug)]
pub struct Runtime {
    /// The process's iceoryx2 node.
    pub node: CellNode,
    /// The process's heartbeat.
    pub heartbeat: HeartbeatSender,
    /// The cell clock.
    pub clock: CellClock,
    /// What real-time scheduling the process got (`None`: not asked for).
    pub realtime: Option<RealtimeStatus>,
    options: RuntimeOptions,
    shutdown: Arc<AtomicBool>,
}

impl Runtime {
    /// Sets up logging and signal handling, creates the node in the domain, opens the heartbeat
    /// and, if asked, switches to real-time scheduling.
    pub fn start(options: RuntimeOptions) -> Result<Self, RuntimeError> {
        init_logging(&options.service);
        let shutdown = install_shutdown_flag().map_err(RuntimeError::Signals)?;
        let node = create_node(&options.service, &options.domain)?;
        let heartbeat = HeartbeatSender::new(&node, &options.service)?;
        let realtime = options.realtime.as_ref().map(enable_realtime);
        tracing::info!(
            service = %options.service,
            domain = options.domain.name(),
            clock = options.clock.name(),
            pid = std::process::id(),
            "started"
        );
        Ok(Self {
            node,
            heartbeat,
            clock: CellClock::new(options.clock),
            realtime,
            options,
            shutdown,
        })
    }

    /// True once SIGTERM or SIGINT arrived: finish the current step, send a last heartbeat
    /// ([`Runtime::stop`]) and return from `main`.
    pub fn shutdown_requested(&self) -> bool {
        self.shutdown.load(Ordering::Relaxed)
    }

    /// The flag set by SIGTERM/SIGINT, for loops that check it themselves.
    pub fn shutdown_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.shutdown)
    }

    /// The service name.
    pub fn service(&self) -> &str {
        &self.options.service
    }

    /// The domain.
    pub fn domain(&self) -> &Domain {
        &self.options.domain
    }

    /// Reports `Stopping` in a last heartbeat. The node and its ports are removed when the
    /// runtime is dropped.
    pub fn stop(&mut self) {
        self.heartbeat.set_state(ServiceState::Stopping);
        if let Err(error) = self.heartbeat.beat(self.clock.now_ns()) {
            tracing::warn!(%error, "last heartbeat not sent");
        }
        tracing::info!(service = %self.options.service, "stopped");
    }
}

/// Creates an iceoryx2 node named `service` in `domain`. Signals are handled by the runtime's
/// own flag, not by iceoryx2.
pub fn create_node(service: &str, domain: &Domain) -> Result<CellNode, RuntimeError> {
    let error = |detail: String| RuntimeError::Node {
        service: service.to_owned(),
        domain: domain.name().to_owned(),
        root: domain.root_dir().display().to_string(),
        detail,
    };
    let name = NodeName::new(service).map_err(|e| error(format!("{e:?}")))?;
    domain.check_paths()?;
    domain.check_owner()?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(&domain.iceoryx2_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| error(format!("{e:?}")))?;
    domain.make_private()?;
    Ok(node)
}

/// Sets a flag on SIGTERM and SIGINT. A second signal of either kind while the first is being
/// handled terminates the process at once (the way out of a stuck shutdown).
pub fn install_shutdown_flag() -> std::io::Result<Arc<AtomicBool>> {
    let flag = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register_conditional_shutdown(signal, 1, Arc::clone(&flag))?;
        signal_hook::flag::register(signal, Arc::clone(&flag))?;
    }
    Ok(flag)
}
