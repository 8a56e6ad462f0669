//! The 6-axis force/torque sensor between flange and gripper.

use iceoryx2::prelude::ZeroCopySend;

use super::{Stamp, impl_stamped};

/// Bit flags of [`WrenchSample::sensor_flags`].
pub mod sensor_flags {
    /// The sensor reported a fault in its status word (see `sensor_status`).
    pub const FAULT: u32 = 1 << 0;
    /// At least one axis is at its measuring range.
    pub const SATURATED: u32 = 1 << 1;
    /// No bias (tare) has been taken since the driver started.
    pub const UNBIASED: u32 = 1 << 2;
}

/// One wrench sample, published by the force-sensor driver (real or simulated) at the sensor's
/// rate (1 kHz).
///
/// Frame: the tool frame T, which has the axes of the flange and its origin at the object frame's
/// origin (bottom centre of the held object). The wrench is the one the environment (the belt)
/// exerts on the object, with the bias taken at the last tare removed; pressing the object into
/// the belt along +x of W therefore gives a negative force along the sanding direction.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/WrenchSample")]
pub struct WrenchSample {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// The sensor's own sample counter (ATI: `ft_sequence`; simulator: its tick).
    pub sensor_sequence: u64,
    /// Force [Fx, Fy, Fz] in the tool frame T, N.
    pub force: [f64; 3],
    /// Torque [Tx, Ty, Tz] about the origin of T, N·m.
    pub torque: [f64; 3],
    /// The sensor's raw status word (ATI: RDT `status`; 0 = healthy).
    pub sensor_status: u32,
    /// [`sensor_flags`] bits.
    pub sensor_flags: u32,
}

impl_stamped!(WrenchSample);
