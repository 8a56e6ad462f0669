//! # sandcell-ipc: the wire contract of the sanding cell
//!
//! Everything that crosses a process boundary of the cell is defined here, and nowhere else:
//!
//! - [`msg`]: the message types (`#[repr(C)]`, zero-copy, heap-free, every field with its unit
//!   and frame);
//! - [`services`]: the catalogue of services, their names and QoS;
//! - [`clock`]: `CLOCK_MONOTONIC`, the cell clock and the absolute-deadline ticker;
//! - [`port`]: typed ports that open those services the one way they may be opened;
//! - [`domain`]: isolation of one cell's (or one test's) resources from another's;
//! - [`runtime`]: what every process shares: node, logging, shutdown, heartbeat, clock,
//!   real-time scheduling;
//! - [`owners`]: which process holds a network endpoint (a device one driver owns);
//! - [`describe`]: every message as JSON, codes as names (what tools print and what the
//!   gateway sends off the PC).
//!
//! The modules form layers, each using only those below it: `msg`, `domain`, `clock` and
//! `owners` at the bottom; `describe` (on `msg`); `services` (plain data about `msg` types); `port` (opens `services`
//! entries, stamps with `clock`); `runtime` (a process's node and heartbeat, on top of `port`);
//! `nodes` and `testing`, on `domain` (and in their tests on `runtime`). `tests/import_graph.rs`
//! keeps it so.
//!
//! ## A publisher and a subscriber in two processes
//!
//! ```no_run
//! use core::time::Duration;
//! use sandcell_ipc::msg::WrenchSample;
//! use sandcell_ipc::runtime::{Runtime, RuntimeOptions};
//! use sandcell_ipc::{Domain, services::WRENCH};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // process 1: the force sensor driver
//! let rt = Runtime::start(RuntimeOptions::new("force-sensor", Domain::from_env_or("cell")?))?;
//! let mut wrench = WRENCH.sender(&rt.node)?;
//! wrench.send(WrenchSample { force: [0.0, 0.0, -25.0], ..Default::default() })?;
//!
//! // process 2: the controller
//! let rt = Runtime::start(RuntimeOptions::new("controller", Domain::from_env_or("cell")?))?;
//! let wrenches = WRENCH.receiver(&rt.node, 4)?;
//! wrenches.wait(Duration::from_millis(3))?;
//! while let Some(sample) = wrenches.receive()? {
//!     println!("seq {} force {:?}", sample.payload().stamp.seq, sample.payload().force);
//! }
//! # Ok(())
//! # }
//! ```

pub mod clock;
pub mod describe;
pub mod domain;
pub mod msg;
pub mod nodes;
pub mod owners;
pub mod port;
pub mod runtime;
pub mod services;
pub mod testing;

pub use domain::Domain;
