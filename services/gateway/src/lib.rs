//! # sandcell-gateway: the cell on Zenoh
//!
//! iceoryx2 is the transport inside the cell PC; Zenoh carries the cell beyond it. The gateway
//! (`sandcell service gateway`) publishes the cell state, every service's health, inspection
//! results, journal records, the newest model and the 1 kHz streams (decimated) under
//! `sandcell/<cell>/…` ([`keys`]), answers queries for the journal, the model and clouds, takes
//! the operator's commands from authenticated senders only, and can mirror the standard streams
//! as ROS 2 topics in rmw_zenoh's conventions ([`ros2`]). The scanner backend `ros2` takes
//! captures from a ROS 2 driver's `PointCloud2` topic ([`scanner`]).
//!
//! - [`config`]: the gateway's config file;
//! - [`keys`]: the key expressions, the one place that names them;
//! - [`session`]: Zenoh sessions for the gateway and for tools, with authentication and the
//!   access control of commands;
//! - [`ros2`]: CDR messages and rmw_zenoh's key expressions and liveliness tokens;
//! - [`service`]: the gateway process;
//! - [`scanner`]: the scanner backend `ros2`, captures from a `PointCloud2` topic.

pub mod config;
pub mod keys;
pub mod ros2;
pub mod scanner;
pub mod service;
pub mod session;

pub use config::GatewayConfig;
