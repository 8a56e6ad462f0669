//! The supervisor: what a user starts on the cell PC (`sandcell run`).
//!
//! It reads the cell config ([`config`]), starts the process set and keeps it running
//! ([`process`]), drives the job through its state machine ([`machine`]) by requests to the
//! services ([`cell`]), records every step in the journal ([`journal`]) so that a restarted
//! supervisor resumes the batch, and publishes the cell state for the introspection tool.

pub mod cell;
pub mod config;
pub mod control;
pub mod journal;
pub mod machine;
pub mod process;

pub use cell::{RunOptions, run};
pub use config::CellConfig;
