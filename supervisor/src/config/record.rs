//! Recording every batch (`[record]`): the recorder service's folder, limits and compression.

use std::path::PathBuf;

use serde::Deserialize;

/// The compressions the recorder writes.
pub const COMPRESSIONS: &[&str] = &["zstd", "lz4", "none"];

/// How the cell records its batches. By default every topic of every batch goes to
/// `<state-dir>/recordings/`, one file per object, and the oldest files go beyond 20 GB.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Record at all (`sandcell run --no-record` turns it off for one run).
    pub enabled: bool,
    /// The folder, relative to the state folder.
    pub folder: PathBuf,
    /// Keep at most this many GB of recordings; the oldest files are removed first.
    pub keep_gb: f64,
    /// Start a new file when one reaches this many MB.
    pub file_mb: u64,
    /// Write nothing while the disk has less than this many MB free (the journal's space).
    pub reserve_mb: u64,
    /// zstd, lz4 or none.
    pub compression: String,
    /// Only these services (default: every topic of the cell).
    pub services: Vec<String>,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            folder: PathBuf::from("recordings"),
            keep_gb: 20.0,
            file_mb: 2048,
            reserve_mb: 1024,
            compression: "zstd".to_owned(),
            services: Vec::new(),
        }
    }
}

impl RecordConfig {
    /// What is wrong with it: (key, message).
    pub fn check(&self) -> Result<(), (String, String)> {
        if !(self.keep_gb.is_finite() && self.keep_gb > 0.0) {
            return Err(("record.keep-gb".into(), format!("{}: give a size > 0 GB", self.keep_gb)));
        }
        if self.file_mb == 0 {
            return Err(("record.file-mb".into(), "0: give a size > 0 MB".into()));
        }
        if !COMPRESSIONS.contains(&self.compression.as_str()) {
            return Err((
                "record.compression".into(),
                format!("{:?}: one of {}", self.compression, COMPRESSIONS.join(", ")),
            ));
        }
        let topics: Vec<&str> = sandcell_ipc::services::catalogue()
            .into_iter()
            .filter(|s| s.pattern == sandcell_ipc::services::Pattern::PublishSubscribe)
            .map(|s| s.name)
            .collect();
        if let Some(unknown) = self.services.iter().find(|s| !topics.contains(&s.as_str())) {
            return Err((
                "record.services".into(),
                format!("{unknown:?} is no topic of the cell; the topics: {}", topics.join(", ")),
            ));
        }
        Ok(())
    }
}
