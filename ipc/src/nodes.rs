//! The nodes of a domain, alive or dead, and the removal of what dead ones left behind.
//!
//! A process that dies without closing its iceoryx2 node (SIGKILL, a crash) leaves its node's
//! shared memory and its ports' slots in every service it had opened. Another process of the
//! domain has to remove them: the supervisor does before it restarts a service, so the restarted
//! process finds its services with room for its ports.

use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::{CallbackProgression, Node, ipc};

use crate::domain::Domain;

/// Whether a node's process still runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// Its process runs.
    Alive,
    /// Its process is gone and its resources are still there.
    Dead,
    /// This user may not inspect it (another user's node).
    Inaccessible,
    /// Its resources are incomplete or inconsistent.
    Undefined,
}

impl Liveness {
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Alive => "alive",
            Self::Dead => "dead",
            Self::Inaccessible => "inaccessible",
            Self::Undefined => "undefined",
        }
    }
}

/// One node of a domain.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// The node's name (the service name for processes of the cell); empty if unknown.
    pub name: String,
    /// The process id that created it (0 if unknown).
    pub pid: i32,
    /// The executable's file name; empty if unknown.
    pub executable: String,
    /// Whether its process runs.
    pub liveness: Liveness,
}

/// The nodes of a domain could not be listed.
#[derive(Debug, thiserror::Error)]
#[error("cannot list the iceoryx2 nodes of domain {domain:?}: {detail}")]
pub struct NodeListError {
    domain: String,
    detail: String,
}

/// What [`remove_dead`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Cleanup {
    /// Dead nodes whose resources were removed.
    pub removed: Vec<NodeInfo>,
    /// Dead nodes whose resources could not be removed, with iceoryx2's reason.
    pub failed: Vec<(NodeInfo, String)>,
}

fn info(state: &NodeState<ipc::Service>) -> NodeInfo {
    let (details, liveness) = match state {
        NodeState::Alive(view) => (view.details().clone(), Liveness::Alive),
        NodeState::Dead(view) => (view.details().clone(), Liveness::Dead),
        NodeState::Inaccessible(_) => (None, Liveness::Inaccessible),
        NodeState::Undefined(_) => (None, Liveness::Undefined),
    };
    let (name, pid, executable) = details.map_or((String::new(), 0, String::new()), |d| {
        (d.name().to_string(), d.process_id().value(), d.executable().to_string())
    });
    NodeInfo { name, pid, executable, liveness }
}

fn visit(
    domain: &Domain,
    mut each: impl FnMut(NodeState<ipc::Service>),
) -> Result<(), NodeListError> {
    Node::<ipc::Service>::list(&domain.iceoryx2_config(), |state| {
        each(state);
        CallbackProgression::Continue
    })
    .map_err(|e| NodeListError { domain: domain.name().to_owned(), detail: format!("{e:?}") })
}

/// Every node of the domain.
pub fn list(domain: &Domain) -> Result<Vec<NodeInfo>, NodeListError> {
    let mut nodes = Vec::new();
    visit(domain, |state| nodes.push(info(&state)))?;
    Ok(nodes)
}

/// Removes the resources of every dead node of the domain.
pub fn remove_dead(domain: &Domain) -> Result<Cleanup, NodeListError> {
    let mut dead = Vec::new();
    visit(domain, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
    })?;
    let mut cleanup = Cleanup::default();
    for view in dead {
        // Without its details iceoryx2 would clean with its global config, not the domain's:
        // such a node (one another process is removing right now) is left alone.
        if view.details().is_none() {
            continue;
        }
        let node = info(&NodeState::Dead(view.clone()));
        match view.try_remove_stale_resources() {
            Ok(()) => cleanup.removed.push(node),
            // Another process of the domain removed it first.
            Err(iceoryx2::node::NodeCleanupFailure::ResourcesAlreadyCleanedUp) => {}
            Err(e) => cleanup.failed.push((node, format!("{e:?}"))),
        }
    }
    Ok(cleanup)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::create_node;
    use crate::testing::TestDomain;

    #[test]
    fn a_node_of_this_process_is_listed_alive_with_its_pid_and_gone_once_dropped() {
        let domain = TestDomain::new("nodes");
        let node = create_node("lister", domain.domain()).unwrap();
        let nodes = list(domain.domain()).unwrap();
        let me = std::process::id() as i32;
        assert!(
            nodes
                .iter()
                .any(|n| n.name == "lister" && n.pid == me && n.liveness == Liveness::Alive),
            "{nodes:?}"
        );
        assert_eq!(remove_dead(domain.domain()).unwrap(), Cleanup::default(), "nothing dead");
        drop(node);
        assert!(list(domain.domain()).unwrap().is_empty());
    }
}
