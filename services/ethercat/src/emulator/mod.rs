//! Emulated EtherCAT SubDevices: CiA 402 servo drives behind emulated ESCs, answering a
//! MainDevice's frames as a line of real drives would. The simulator serves its robot
//! through them on a network interface, so that a real MainDevice (the cell's driver, SOEM)
//! can be run against the plant without a machine.
//!
//! - [`config`]: the segment's configuration (the simulator's `[ethercat]`);
//! - [`esc`]: one ESC: registers, AL state machine, SII interface, sync managers, FMMUs,
//!   watchdog, distributed-clock registers;
//! - [`sii`]: the SII EEPROM image;
//! - [`coe`]: the mailbox and CoE SDO transfers;
//! - [`od`]: the object dictionary;
//! - [`drive`]: the CiA 402 drive application;
//! - [`segment`]: the line of drives the frames pass through.

pub mod coe;
pub mod config;
pub mod drive;
pub mod esc;
pub mod od;
pub mod segment;
pub mod sii;

pub use config::SegmentConfig;
pub use drive::{Drive, DriveSpec};
pub use segment::{Processed, Segment};
