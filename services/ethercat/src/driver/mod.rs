//! The EtherCAT driver of the robot's servo drives (`sandcell service ethercat`, and
//! `sandcell ethercat scan`), through ethercrab.
//!
//! - [`config`]: the interface, the cycle, the axes (identity, units, limits);
//! - [`axis`]: one axis's process data and the controlword towards what the driver wants;
//! - [`bus`]: start-up (identities checked, PDO mapping and cyclic synchronous torque
//!   configured over CoE in PRE-OP, OP) and the process-data exchange;
//! - [`scan`]: `sandcell ethercat scan`.

pub mod axis;
pub mod bus;
pub mod config;
pub mod scan;

pub use config::EthercatConfig;
