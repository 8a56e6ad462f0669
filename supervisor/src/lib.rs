//! The supervisor: what a user starts on the cell PC (`sandcell run`).
//!
//! [`run`] reads the cell config ([`config`]), takes the cell ([`claim`]: one supervisor per
//! state folder and domain), starts the process set and keeps it running
//! ([`process`]), drives the job through its state machine ([`machine`]) by requests to the
//! services ([`cell`]), records every step in the journal ([`journal`]) so that a restarted
//! supervisor resumes the batch, publishes the cell state for the introspection tool, and
//! tells the user what happens ([`report`]).

pub mod cell;
pub mod check;
pub mod claim;
pub mod config;
pub mod control;
pub mod journal;
pub mod machine;
pub mod process;
pub mod procfs;
pub mod reach;
pub mod report;
pub mod run;
pub mod wall;

pub use config::CellConfig;
pub use run::{RunOptions, run};
