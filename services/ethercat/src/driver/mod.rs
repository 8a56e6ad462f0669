//! The EtherCAT driver of the robot's servo drives (`sandcell service ethercat`, and
//! `sandcell ethercat scan`), through ethercrab.
//!
//! - [`config`]: the interface, the cycle, the axes (identity, units, limits);
//! - [`axis`]: one axis's process data and the controlword towards what the driver wants;
//! - [`cycle`]: one cycle apart from the bus: the inputs' joint state and faults, the
//!   outputs towards what the cell asks (brake, release, quick stop, the joint command);
//! - [`bus`]: start-up (identities checked, PDO mapping and cyclic synchronous torque
//!   configured over CoE in PRE-OP, OP) and the process-data exchange;
//! - [`scan`]: `sandcell ethercat scan`;
//! - [`service`]: `sandcell service ethercat`, the process.

pub mod axis;
pub mod bus;
pub mod config;
pub mod cycle;
pub mod scan;
pub mod service;

pub use config::EthercatConfig;
