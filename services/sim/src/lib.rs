//! # sandcell-sim: the cell simulator, the embedded default hardware
//!
//! One process that owns the physical world and publishes exactly the services a real robot
//! drive, force sensor, scanner, I/O module and belt converter publish: joint state and wrench at 1 kHz, clouds on request;
//! it takes joint commands and device requests. No consumer can tell it from real hardware.
//!
//! - [`dynamics`]: the robot's Lagrangian dynamics, friction, hard stops, RK4;
//! - [`contact`]: the compliant belt against the object's convex hull, and Preston wear;
//! - [`coat`]: the lacquer coat grid of every face;
//! - [`scanner`]: the structured-light scanner (ray casting, noise, overexposure);
//! - [`object`]: objects from half-space TOML or convex PLY files;
//! - [`devices`]: the gripper, the back plate, the belt's converter, the safety circuit, the
//!   operator panel and the part feeder, and the drills that change them;
//! - [`world`]: all of it advanced tick by tick, without IPC;
//! - [`drives`]: the world behind emulated EtherCAT drives (their torques in, its motion out);
//! - [`modbus`]: the I/O module and the converter as Modbus TCP servers, laid out by a cell
//!   config's maps;
//! - [`service`]: the process: clocks (realtime, lockstep), watchdog, ports.

pub mod coat;
pub mod config;
pub mod contact;
pub mod devices;
pub mod drives;
pub mod dynamics;
pub mod modbus;
pub mod object;
pub mod scanner;
pub mod service;
pub mod world;

pub use config::SimConfig;
pub use service::{SimArgs, run};
