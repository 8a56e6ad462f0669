//! Point clouds from the scanner and from the modeler.

use iceoryx2::prelude::ZeroCopySend;

use super::{JOINTS, Stamp, codes::wire_enum, impl_stamped};

/// The largest cloud any cloud service carries, in points: a 1920×1200 capture is 2.3 M points.
/// The shared memory for it is allocated when the service starts, so a loan never fails at run
/// time; a producer with more points gets [`crate::port::LoanError`] and must say so.
pub const MAX_CLOUD_POINTS: usize = 2_500_000;

/// Intensity at or above which a point is overexposed (saturated camera pixel).
pub const OVEREXPOSED_INTENSITY: f32 = 1.0;

/// One measured point. 16 bytes, no padding.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/Point")]
pub struct Point {
    /// Position x in the cloud's frame (see [`CloudHeader::frame`]), m.
    pub x: f32,
    /// Position y, m.
    pub y: f32,
    /// Position z, m.
    pub z: f32,
    /// Normalised return intensity, 0 = dark, ≥ [`OVEREXPOSED_INTENSITY`] = saturated.
    pub intensity: f32,
}

wire_enum! {
    /// Why a cloud was captured.
    pub enum CloudPurpose {
        /// A view of the scan set that the modeler builds the object model from.
        Model = 0 => "model",
        /// A view of one face for inspection, before or after sanding.
        Inspect = 1 => "inspect",
        /// The modeler's merged, registered cloud of the object.
        Merged = 2 => "merged",
    }
}

wire_enum! {
    /// The frame the points of a cloud are expressed in.
    pub enum CloudFrame {
        /// The world frame W of the cell (scanner clouds: the driver applies its extrinsic
        /// calibration).
        World = 0 => "world",
        /// The object frame O (merged clouds of the modeler).
        Object = 1 => "object",
    }
}

/// The header of a cloud; the points follow as a slice of [`Point`].
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/CloudHeader")]
pub struct CloudHeader {
    /// Sequence number and times (cell time = capture time).
    pub stamp: Stamp,
    /// Unique id of this cloud within the cell's run (never reused).
    pub cloud_id: u64,
    /// The scan set this view belongs to (all views of one object scan share it).
    pub scan_set_id: u64,
    /// The capture request this cloud answers (0 for clouds not made on request).
    pub request_id: u64,
    /// Joint positions q = [x (m), y (m), θ1 (rad), θ2 (rad)] at capture.
    pub q_at_capture: [f64; JOINTS],
    /// Origin of the scanner's optical centre in W, m (points the view direction of each point).
    pub scanner_origin: [f64; 3],
    /// Index of this view within its scan set, 0-based.
    pub view_index: u32,
    /// Number of views in the scan set.
    pub view_count: u32,
    /// [`CloudPurpose`] code.
    pub purpose: u32,
    /// [`CloudFrame`] code.
    pub frame: u32,
    /// For inspection clouds: the face being inspected; −1 otherwise.
    pub face_id: i32,
    /// Always 0.
    pub reserved: u32,
}

impl CloudHeader {
    /// The decoded [`CloudPurpose`]; `None` for an unknown code.
    pub fn purpose(&self) -> Option<CloudPurpose> {
        CloudPurpose::from_code(self.purpose)
    }

    /// The decoded [`CloudFrame`]; `None` for an unknown code.
    pub fn frame(&self) -> Option<CloudFrame> {
        CloudFrame::from_code(self.frame)
    }
}

impl_stamped!(CloudHeader);
