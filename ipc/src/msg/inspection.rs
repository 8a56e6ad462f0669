//! Results of inspecting a sanded face.

use iceoryx2::prelude::ZeroCopySend;

use super::{Stamp, codes::wire_enum, impl_stamped};

wire_enum! {
    /// The inspector's verdict on a face.
    pub enum Verdict {
        /// The face passed: no re-sanding.
        Pass = 0 => "pass",
        /// The face failed: see the reason flags.
        Fail = 1 => "fail",
    }
}

/// Bit flags of [`InspectionResult::fail_reasons`].
pub mod fail_reasons {
    /// The overexposed fraction is at or above the threshold: coat left.
    pub const OVEREXPOSED: u32 = 1 << 0;
    /// The surface moved by less than the required displacement.
    pub const NOT_MOVED: u32 = 1 << 1;
    /// Too little of the face is covered by points to judge it.
    pub const LOW_COVERAGE: u32 = 1 << 2;
}

/// The inspection of one face from its scan before and after sanding (CELL.md §6).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/InspectionResult")]
pub struct InspectionResult {
    /// Sequence number and times.
    pub stamp: Stamp,
    /// The cloud scanned before sanding.
    pub before_cloud_id: u64,
    /// The cloud scanned after sanding.
    pub after_cloud_id: u64,
    /// Fraction of the face's points that are overexposed after sanding, 0..1.
    pub overexposed_fraction: f64,
    /// Robust mean signed displacement of the face's points along its outward normal from before
    /// to after, m (about −0.2 mm when the coat is gone).
    pub displacement_m: f64,
    /// Fraction of the face's area covered by points after sanding, 0..1.
    pub coverage: f64,
    /// Points of the face selected in the before-scan.
    pub points_before: u64,
    /// Points of the face selected in the after-scan.
    pub points_after: u64,
    /// The face inspected.
    pub face_id: u32,
    /// The sanding attempt inspected, 1-based.
    pub attempt: u32,
    /// [`Verdict`] code.
    pub verdict: u32,
    /// [`fail_reasons`] bits (0 when passed).
    pub fail_reasons: u32,
}

impl InspectionResult {
    /// The decoded [`Verdict`]; `None` for an unknown code.
    pub fn verdict(&self) -> Option<Verdict> {
        Verdict::from_code(self.verdict)
    }
}

impl_stamped!(InspectionResult);
