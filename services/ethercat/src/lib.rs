//! EtherCAT for the cell's servo drives.
//!
//! - [`al`]: the EtherCAT state machine's states and status codes;
//! - [`cia402`]: the CiA 402 drive profile: objects, states, commands, axis units;
//! - [`driver`]: the driver of the robot's drives, through ethercrab;
//! - [`frame`]: EtherCAT frames and datagrams on the wire;
//! - [`emulator`]: emulated CiA 402 drives behind emulated ESCs, which answer a MainDevice's
//!   frames as a line of real drives does;
//! - [`link`]: a raw Ethernet link on a network interface.

pub mod al;
pub mod cia402;
pub mod driver;
pub mod emulator;
pub mod frame;
pub mod link;
