//! The force-sensor driver for ATI's Net F/T (Raw Data Transfer over UDP), the process behind
//! `sensor/wrench` when the cell's sensor backend is `netft`.
//!
//! - [`rdt`]: the protocol's requests and records, byte for byte;
//! - [`calibration`]: the box's configuration from its web server (`netftapi2.xml`), and the
//!   counts per newton the driver uses;
//! - [`link`]: the core without sockets: scaling, tool transform, bias, losses, silence;
//! - [`service`]: the process (`sandcell service netft`);
//! - [`server`]: the box's side of RDT, for a program with readings of its own to stream (the
//!   simulator as a Net F/T);
//! - [`web`]: a box's web server (its configuration page), for the fake and the simulator;
//! - [`fake`]: a fake Net F/T on UDP that streams at 1 kHz, serves its configuration over HTTP
//!   and misbehaves on request (`sandcell fake netft`).

pub mod calibration;
pub mod config;
pub mod fake;
pub mod fake_program;
pub mod link;
pub mod rdt;
pub mod server;
pub mod service;
pub mod web;

pub use config::NetFtConfig;
