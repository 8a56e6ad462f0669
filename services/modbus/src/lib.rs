//! The driver of the cell's I/O module (a bus coupler with digital terminals) and the belt's
//! frequency converter over Modbus TCP: the process behind `io/state` and `belt/state` when
//! their devices' backend is `modbus`.
//!
//! - [`config`]: each device's endpoint and register map (the one thing to adapt to a machine);
//! - [`client`]: Modbus TCP exchanges, framed by `rmodbus`, over a blocking socket with a
//!   deadline per exchange;
//! - [`device`]: what the map means: the polls, the decoding into the cell's states, the writes
//!   a request becomes, the link's health;
//! - [`service`]: the process (`sandcell service modbus`);
//! - [`read`]: `sandcell modbus read`, every mapped point with its value;
//! - [`server`]: the device's side, for a program that stands for a device (the simulator).

pub mod client;
pub mod config;
pub mod device;
pub mod read;
pub mod server;
pub mod service;

pub use config::ModbusConfig;
