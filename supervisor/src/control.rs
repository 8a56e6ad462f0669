//! `sandcell cell …`: an operator's commands to a running supervisor, and its cell state.

use std::time::Duration;

use sandcell_ipc::Domain;
use sandcell_ipc::msg::{CellState, Device, JobState, ShortText, SupervisorOp, SupervisorRequest};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{CELL_STATE, SUPERVISOR_COMMAND};

/// Sends one command to the supervisor of `domain`; its answer in words.
pub fn command(
    domain: &Domain,
    op: SupervisorOp,
    swap: Option<(Device, &str)>,
) -> anyhow::Result<String> {
    let node = create_node(&format!("cell-command-{}", std::process::id()), domain)?;
    let client = SUPERVISOR_COMMAND.client(&node)?;
    let (device, backend) = swap.map_or((0, ""), |(d, b)| (d.code(), b));
    let request = SupervisorRequest {
        request_id: u64::from(std::process::id()),
        op: op.code(),
        device,
        backend: ShortText::new(backend),
        reserved: 0,
    };
    // A swap stops one driver and starts another before it answers.
    let timeout = Duration::from_secs(if op == SupervisorOp::Swap { 60 } else { 5 });
    let reply = client.call(request, timeout).map_err(|e| {
        anyhow::anyhow!(
            "no supervisor answered in domain {:?} ({e}): is `sandcell run` running there?",
            domain.name()
        )
    })?;
    let state = JobState::from_code(reply.state).map_or("unknown", |s| s.name());
    if reply.status.is_ok() {
        Ok(format!("{} (state {state})", reply.status.message.as_str()))
    } else {
        anyhow::bail!("refused in state {state}: {}", reply.status.message.as_str())
    }
}

/// The newest cell state of `domain`, within `timeout`; [`CellState::describe`] puts it in
/// words.
pub fn cell_state(domain: &Domain, timeout: Duration) -> anyhow::Result<CellState> {
    let node = create_node(&format!("cell-state-{}", std::process::id()), domain)?;
    let states = CELL_STATE.receiver(&node, 4)?;
    let deadline = std::time::Instant::now() + timeout;
    loop {
        if let Some(state) = states.latest()? {
            return Ok(state);
        }
        if std::time::Instant::now() > deadline {
            anyhow::bail!(
                "no cell state in domain {:?} within {timeout:?}: is `sandcell run` running there?",
                domain.name()
            );
        }
        states.wait(Duration::from_millis(100))?;
    }
}
