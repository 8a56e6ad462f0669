//! The cell's key expressions on Zenoh: the one place that names them, for the gateway that
//! publishes them and for the tools that read them. Every payload is JSON (the message as
//! [`sandcell_ipc::describe`] gives it) unless its key says otherwise; the schemas are in
//! `docs/zenoh.md`.
//!
//! | key | what | when |
//! |---|---|---|
//! | `sandcell/<cell>/alive` | liveliness token | while the gateway runs |
//! | `sandcell/<cell>/supervisor/cell_state` | the cell state | on change and at 2 Hz |
//! | `sandcell/<cell>/health/heartbeat/<service>` | a service's heartbeat | as it beats |
//! | `sandcell/<cell>/inspector/result` | an inspection result | each |
//! | `sandcell/<cell>/modeler/model` | the newest model | each; queryable |
//! | `sandcell/<cell>/journal` | a journal record | as written; queryable: the journal |
//! | `sandcell/<cell>/sensor/wrench`, `robot/joint_state`, `controller/status` | 1 kHz streams | decimated |
//! | `sandcell/<cell>/cloud/<id>`, `cloud/latest`, `cloud/merged` | a cloud as PCD bytes | queryable |
//! | `sandcell/<cell>/command/<pause\|resume\|abort\|reset>` | a command | queryable |

use sandcell_ipc::services::{
    CELL_STATE, CONTROLLER_STATUS, HEARTBEAT, INSPECTION, JOINT_STATE, OBJECT_MODEL, WRENCH,
};

/// The first part of every key.
pub const ROOT: &str = "sandcell";

/// The cell's topics the gateway mirrors, by their iceoryx2 names.
pub const MIRRORED: [&str; 7] = [
    CELL_STATE.name,
    HEARTBEAT.name,
    INSPECTION.name,
    OBJECT_MODEL.name,
    WRENCH.name,
    JOINT_STATE.name,
    CONTROLLER_STATUS.name,
];

/// The 1 kHz streams among them, forwarded decimated.
pub const STREAMS: [&str; 3] = [WRENCH.name, JOINT_STATE.name, CONTROLLER_STATUS.name];

/// The commands a gateway takes.
pub const COMMANDS: [&str; 4] = ["pause", "resume", "abort", "reset"];

/// Checks a cell's name for use in a key: letters, digits, `-` and `_`.
pub fn check_cell_name(name: &str) -> Result<(), String> {
    if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return Err(format!(
            "{name:?} cannot name a cell on Zenoh: use letters, digits, '-' and '_' (it is one \
             chunk of every key)"
        ));
    }
    Ok(())
}

/// The keys of one cell.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CellKeys {
    cell: String,
}

impl CellKeys {
    /// The keys of the cell called `cell` (checked by [`check_cell_name`]).
    pub fn new(cell: &str) -> Result<Self, String> {
        check_cell_name(cell)?;
        Ok(Self { cell: cell.to_owned() })
    }

    /// The cell's name.
    pub fn cell(&self) -> &str {
        &self.cell
    }

    fn key(&self, rest: &str) -> String {
        format!("{ROOT}/{}/{rest}", self.cell)
    }

    /// The liveliness token.
    pub fn alive(&self) -> String {
        self.key("alive")
    }

    /// A mirrored topic's key (the heartbeat: every service's, `*`), or `None` for a topic the
    /// gateway does not mirror.
    pub fn topic(&self, topic: &str) -> Option<String> {
        let rest = MIRRORED.contains(&topic).then(|| topic.strip_prefix("sandcell/"))??;
        Some(if topic == HEARTBEAT.name { self.key(&format!("{rest}/*")) } else { self.key(rest) })
    }

    /// One service's heartbeat.
    pub fn heartbeat(&self, service: &str) -> String {
        self.key(&format!("health/heartbeat/{service}"))
    }

    /// The cell state.
    pub fn cell_state(&self) -> String {
        self.key("supervisor/cell_state")
    }

    /// The journal: each record, and as a query the whole journal.
    pub fn journal(&self) -> String {
        self.key("journal")
    }

    /// A cloud as PCD: `latest` (the newest capture), `merged` (the modeler's) or a cloud id.
    pub fn cloud(&self, which: &str) -> String {
        self.key(&format!("cloud/{which}"))
    }

    /// A command.
    pub fn command(&self, command: &str) -> String {
        self.key(&format!("command/{command}"))
    }
}

/// Every cell's liveliness token.
pub const ALL_ALIVE: &str = "sandcell/*/alive";
/// Every cell's state.
pub const ALL_CELL_STATES: &str = "sandcell/*/supervisor/cell_state";
/// Every cell's heartbeats.
pub const ALL_HEARTBEATS: &str = "sandcell/*/health/heartbeat/*";
/// Every cell's journal records.
pub const ALL_JOURNALS: &str = "sandcell/*/journal";

/// The cell a key of [`ROOT`] belongs to.
pub fn cell_of(key: &str) -> Option<&str> {
    key.strip_prefix("sandcell/")?.split('/').next().filter(|c| !c.is_empty())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_keep_their_names_under_the_cell() {
        let keys = CellKeys::new("cell-a").unwrap();
        assert_eq!(keys.topic(WRENCH.name).unwrap(), "sandcell/cell-a/sensor/wrench");
        assert_eq!(keys.topic(HEARTBEAT.name).unwrap(), "sandcell/cell-a/health/heartbeat/*");
        assert_eq!(keys.heartbeat("modeler"), "sandcell/cell-a/health/heartbeat/modeler");
        assert_eq!(keys.topic("sandcell/planner/trajectory"), None);
        assert_eq!(cell_of(&keys.cell_state()), Some("cell-a"));
        assert!(CellKeys::new("a/b").is_err() && CellKeys::new("*").is_err());
    }
}
