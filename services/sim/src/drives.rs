//! The simulated robot behind emulated EtherCAT drives (`[ethercat] interface`): what the
//! drives' states and target torques make of the world's joint command, and what the world's
//! motion gives back to them.
//!
//! The world has one brake for all four axes: the robot is driven only while every drive is
//! in operation enabled (cyclic synchronous torque); otherwise the brake holds it. The brake
//! opens when the drives enable, unless the safety circuit's emergency-stop chain is open:
//! then, and whenever safe torque off cuts in while they are powered, the drives fault with
//! [`error_code::SAFE_TORQUE_OFF`]. A drilled drive fault (`SimOp::DriveFault`) faults its
//! drive at the tick the drill fires.

use sandcell_ethercat::cia402::error_code;
use sandcell_ethercat::emulator::Drive;
use sandcell_ipc::msg::{CommandMode, JointCommand};

use crate::world::{BrakeCause, World};

/// The coupling between the drives and the world, across ticks.
#[derive(Debug, Default)]
pub struct DriveCoupling {
    /// Every drive was driving its joint at the last tick.
    enabled: bool,
}

impl DriveCoupling {
    /// One tick of the world under the drives: their command applied, the world stepped,
    /// their feedback (position, velocity, effort) set from its new state.
    pub fn tick(&mut self, world: &mut World, drives: &mut [Drive]) {
        let efforts: Option<Vec<f64>> = drives.iter().map(Drive::effort).collect();
        let mut command = JointCommand { tick: world.tick(), ..JointCommand::default() };
        command.mode = CommandMode::Brake.code();
        match efforts {
            Some(efforts) if efforts.len() == command.tau.len() => {
                let released = self.enabled || world.release().is_ok();
                if released {
                    command.mode = CommandMode::Torque.code();
                    command.tau.copy_from_slice(&efforts);
                } else {
                    for drive in drives.iter_mut() {
                        drive.raise_fault(error_code::SAFE_TORQUE_OFF);
                    }
                }
                self.enabled = released;
            }
            _ => self.enabled = false,
        }
        world.apply_command(&command);
        world.step();
        // A drive fault drilled during the tick: the drive faults at its next cycle.
        for (axis, code) in world.take_drive_faults() {
            if let Some(drive) = drives.get_mut(axis) {
                drive.raise_fault(code);
            }
        }
        if self.enabled && world.brake_cause() == Some(BrakeCause::SafeTorqueOff) {
            for drive in drives.iter_mut() {
                drive.raise_fault(error_code::SAFE_TORQUE_OFF);
            }
            self.enabled = false;
        }
        Self::feedback(world, drives);
    }

    /// The drives' feedback from the world's current state.
    pub fn feedback(world: &World, drives: &mut [Drive]) {
        let state = world.joint_state();
        for (j, drive) in drives.iter_mut().enumerate().take(state.q.len()) {
            drive.set_feedback(state.q[j], state.qd[j], state.tau[j]);
        }
    }
}
