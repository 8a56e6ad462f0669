//! Every message type that crosses a process boundary.
//!
//! Rules every type here follows (and the layout tests below pin):
//! - `#[repr(C)]`, [`ZeroCopySend`](iceoryx2::prelude::ZeroCopySend), an explicit
//!   `#[type_name("sandcell/…")]`, fixed size, no heap, no pointers;
//! - no implicit padding (explicit `reserved` fields instead), so a sample's bytes are fully
//!   defined and a recording replays byte for byte;
//! - enumerations as `u32` codes decoded with `from_code` (see [`codes`]);
//! - SI units; a field whose unit is not an SI base unit says it in its name (`area_m2`,
//!   `compute_ns`); every field's doc gives its unit and frame.

pub(crate) mod codes;

mod belt;
mod cell;
mod cloud;
mod command;
mod control;
mod heartbeat;
mod inspection;
mod io;
mod model;
mod robot;
mod sensor;
mod stamp;
mod text;
mod trajectory;

pub use belt::*;
pub use cell::*;
pub use cloud::*;
pub use command::*;
pub use control::*;
pub use heartbeat::*;
pub use inspection::*;
pub use io::*;
pub use model::*;
pub use robot::*;
pub use sensor::*;
pub(crate) use stamp::impl_stamped;
pub use stamp::*;
pub use text::*;
pub use trajectory::*;

/// A wire type whose bytes can be copied out and back verbatim (recording and replay): every
/// byte is defined (no padding) and every bit pattern is a valid value (no `bool`, no Rust
/// enum, no reference: codes are `u32`, text is bytes and a length checked on use).
///
/// # Safety
/// Implement only for types that keep these rules; the layout tests pin each one.
pub unsafe trait Wire: Copy + Default + iceoryx2::prelude::ZeroCopySend + 'static {
    /// The type's name on the wire (`sandcell/…`).
    fn wire_name() -> &'static str {
        // SAFETY: `type_name` only returns the `#[type_name]` string given to the derive.
        unsafe { <Self as iceoryx2::prelude::ZeroCopySend>::type_name() }
    }

    /// The value's bytes.
    fn as_bytes(&self) -> &[u8] {
        // SAFETY: no padding, so all `size_of::<Self>()` bytes are initialised.
        unsafe {
            core::slice::from_raw_parts((self as *const Self).cast::<u8>(), size_of::<Self>())
        }
    }

    /// The value of `bytes`, `None` unless there are exactly `size_of::<Self>()` of them.
    fn from_bytes(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != size_of::<Self>() {
            return None;
        }
        let mut value = Self::default();
        // SAFETY: every bit pattern is a valid `Self` (the trait's contract); the sizes match.
        unsafe {
            core::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                (&mut value as *mut Self).cast::<u8>(),
                bytes.len(),
            );
        }
        Some(value)
    }
}

/// The bytes of a slice of wire values.
pub fn slice_bytes<T: Wire>(values: &[T]) -> &[u8] {
    // SAFETY: no padding within or between elements (size is a multiple of the alignment and
    // every byte of an element is defined).
    unsafe { core::slice::from_raw_parts(values.as_ptr().cast::<u8>(), size_of_val(values)) }
}

/// The values of `bytes`, `None` unless their length is a multiple of `size_of::<T>()`.
pub fn slice_from_bytes<T: Wire>(bytes: &[u8]) -> Option<Vec<T>> {
    if !bytes.len().is_multiple_of(size_of::<T>()) {
        return None;
    }
    Some(
        bytes
            .chunks_exact(size_of::<T>())
            .map(|b| T::from_bytes(b).expect("exact chunk"))
            .collect(),
    )
}

macro_rules! wire {
    ($($ty:ty),+ $(,)?) => {
        // SAFETY: each of these is pinned by the layout tests: repr(C), no padding, only
        // integers, floats and byte arrays.
        $(unsafe impl Wire for $ty {})+
    };
}

wire!(
    Stamp,
    JointState,
    JointCommand,
    DriveStatus,
    WrenchSample,
    SensorStatus,
    Point,
    CloudHeader,
    ObjectModel,
    Waypoint,
    TrajectoryHeader,
    ControllerStatus,
    InspectionResult,
    CellState,
    Heartbeat,
    IoState,
    BeltState,
);

#[cfg(test)]
mod layout_tests {
    //! An accidental layout change must fail loudly: processes built from different versions
    //! would otherwise misread each other's samples. iceoryx2 refuses to connect ports whose type
    //! name, size or alignment differ; these tests make the change visible in review.

    use super::*;
    use core::mem::{align_of, size_of};
    use iceoryx2::prelude::ZeroCopySend;

    fn type_name<T: ZeroCopySend>() -> &'static str {
        // SAFETY: `type_name` only returns the `#[type_name]` string of the derive.
        unsafe { <T as ZeroCopySend>::type_name() }
    }

    macro_rules! pin {
        ($($ty:ty => ($size:expr, $align:expr, $name:literal)),+ $(,)?) => {
            $(
                assert_eq!(size_of::<$ty>(), $size, concat!("size of ", stringify!($ty)));
                assert_eq!(align_of::<$ty>(), $align, concat!("alignment of ", stringify!($ty)));
                assert_eq!(type_name::<$ty>(), $name, concat!("type name of ", stringify!($ty)));
            )+
        };
    }

    #[test]
    fn wire_bytes_round_trip_and_a_wrong_length_is_refused() {
        let state = JointState { tick: 7, q: [0.1, -0.2, 0.3, -0.4], ..JointState::default() };
        let bytes = state.as_bytes();
        assert_eq!(bytes.len(), size_of::<JointState>());
        assert_eq!(JointState::from_bytes(bytes), Some(state));
        assert_eq!(JointState::from_bytes(&bytes[1..]), None);
        let points = [Point { x: 1.0, y: 2.0, z: 3.0, intensity: 0.5 }; 3];
        assert_eq!(slice_from_bytes::<Point>(slice_bytes(&points)).as_deref(), Some(&points[..]));
        assert_eq!(slice_from_bytes::<Point>(&[0u8; 17]), None);
        assert_eq!(<CellState as Wire>::wire_name(), "sandcell/CellState");
    }

    #[test]
    fn wire_types_keep_their_size_alignment_and_name() {
        pin! {
            Stamp => (24, 8, "sandcell/Stamp"),
            ShortText => (36, 4, "sandcell/ShortText"),
            MessageText => (260, 4, "sandcell/MessageText"),
            JointState => (136, 8, "sandcell/JointState"),
            JointCommand => (72, 8, "sandcell/JointCommand"),
            DriveStatus => (360, 8, "sandcell/DriveStatus"),
            WrenchSample => (88, 8, "sandcell/WrenchSample"),
            SensorStatus => (352, 8, "sandcell/SensorStatus"),
            Point => (16, 4, "sandcell/Point"),
            CloudHeader => (128, 8, "sandcell/CloudHeader"),
            Face => (864, 8, "sandcell/Face"),
            ObjectModel => (55_352, 8, "sandcell/ObjectModel"),
            Waypoint => (104, 8, "sandcell/Waypoint"),
            FeedPoint => (16, 8, "sandcell/FeedPoint"),
            ContactSetpoint => (160, 8, "sandcell/ContactSetpoint"),
            TrajectoryHeader => (216, 8, "sandcell/TrajectoryHeader"),
            ControllerStatus => (152, 8, "sandcell/ControllerStatus"),
            InspectionResult => (96, 8, "sandcell/InspectionResult"),
            ServiceHealth => (52, 4, "sandcell/ServiceHealth"),
            CellState => (1_200, 8, "sandcell/CellState"),
            Heartbeat => (384, 8, "sandcell/Heartbeat"),
            ReplyStatus => (264, 4, "sandcell/ReplyStatus"),
            ScannerRequest => (40, 8, "sandcell/ScannerRequest"),
            ScannerReply => (288, 8, "sandcell/ScannerReply"),
            ModelerRequest => (24, 8, "sandcell/ModelerRequest"),
            ModelerReply => (296, 8, "sandcell/ModelerReply"),
            PlannerRequest => (56, 8, "sandcell/PlannerRequest"),
            UnreachableFace => (268, 4, "sandcell/UnreachableFace"),
            PlannerReply => (17_720, 8, "sandcell/PlannerReply"),
            ControllerRequest => (24, 8, "sandcell/ControllerRequest"),
            ControllerReply => (320, 8, "sandcell/ControllerReply"),
            InspectorRequest => (56, 8, "sandcell/InspectorRequest"),
            InspectorReply => (368, 8, "sandcell/InspectorReply"),
            DeviceRequest => (16, 8, "sandcell/DeviceRequest"),
            DeviceReply => (272, 8, "sandcell/DeviceReply"),
            SupervisorRequest => (56, 8, "sandcell/SupervisorRequest"),
            SupervisorReply => (280, 8, "sandcell/SupervisorReply"),
            IoState => (40, 8, "sandcell/IoState"),
            IoRequest => (24, 8, "sandcell/IoRequest"),
            BeltState => (48, 8, "sandcell/BeltState"),
            BeltRequest => (24, 8, "sandcell/BeltRequest"),
            SimRequest => (32, 8, "sandcell/SimRequest"),
        }
    }

    /// The sum of the field sizes equals the type's size: no implicit padding anywhere, so every
    /// byte of a sample is defined.
    macro_rules! assert_no_padding {
        ($($ty:ident { $($field:ident),+ $(,)? }),+ $(,)?) => {
            $(
                let value = $ty::default();
                let fields = 0 $(+ core::mem::size_of_val(&value.$field))+;
                assert_eq!(fields, size_of::<$ty>(), concat!("implicit padding in ", stringify!($ty)));
            )+
        };
    }

    #[test]
    fn wire_types_have_no_implicit_padding() {
        assert_no_padding! {
            Stamp { seq, cell_time_ns, publish_mono_ns },
            JointState { stamp, tick, q, qd, tau, drive_flags, reserved },
            JointCommand { stamp, tick, tau, mode, reserved },
            DriveStatus { stamp, cycles, late_cycles, lost_frames, wkc_errors, quick_stops,
                max_round_trip_ns, statusword, error_code, in_op, stopped, fault, reserved },
            WrenchSample { stamp, sensor_sequence, force, torque, sensor_status, sensor_flags },
            SensorStatus { stamp, received, lost, rejected, out_of_order, faulted, silences,
                start_requests, last_status, silent, fault, reserved },
            Point { x, y, z, intensity },
            CloudHeader { stamp, cloud_id, scan_set_id, request_id, q_at_capture, scanner_origin,
                view_index, view_count, purpose, frame, face_id, reserved },
            Face { normal, offset_m, centroid, area_m2, fit_rms_m, point_count, vertices,
                vertex_count, face_id, sandable, reserved },
            ObjectModel { stamp, model_id, scan_set_id, registration_rms_m, face_count, reserved,
                faces },
            Waypoint { t_s, q, qd, qdd },
            FeedPoint { t_s, feed_m },
            ContactSetpoint { force_n, position_m, duration_s, feed, feed_count, reserved },
            TrajectoryHeader { stamp, segment_id, plan_id, contact, duration_s, kind, target_face },
            ControllerStatus { stamp, tick, segment_id, z_q, u, contact_force_n, force_setpoint_n,
                task_position_m, task_setpoint_m, compute_ns, phase, safety_flags },
            InspectionResult { stamp, before_cloud_id, after_cloud_id, overexposed_fraction,
                displacement_m, coverage, points_before, points_after, face_id, attempt, verdict,
                fail_reasons },
            ServiceHealth { name, heartbeat_age_ms, pid, health, restarts },
            CellState { stamp, state, view_index, view_count, object_index, object_count, face_id,
                face_position, face_count, attempt, service_count, services, fault, io_inputs,
                io_outputs, belt_flags, belt_fault_code, machine_known, belt_frequency_hz, slipped_ns,
                slips, host_stalls },
            Heartbeat { stamp, ticks, deadline_misses, max_tick_ns, mean_tick_ns, service, pid, state, fault,
                max_late_ns, slips, slipped_ns },
            ReplyStatus { code, message },
            ScannerRequest { request_id, scan_set_id, op, purpose, view_index, view_count, face_id,
                reserved },
            ScannerReply { request_id, cloud_id, point_count, status },
            ModelerRequest { request_id, scan_set_id, op, view_count },
            ModelerReply { request_id, model_id, registration_rms_m, face_count, views_used, status },
            PlannerRequest { request_id, model_id, q_start, op, face_id },
            UnreachableFace { face_id, code, reason },
            PlannerReply { request_id, plan_id, order_cost, first_segment_id, segment_count,
                face_count, order, status, unreachable_count, reserved, unreachable },
            ControllerRequest { request_id, segment_id, op, reserved },
            ControllerReply { request_id, segment_id, contact_force_mean_n, contact_force_std_n,
                force_rms_error_n, duration_s, outcome, safety_flags, status },
            InspectorRequest { request_id, model_id, before_cloud_id, after_cloud_id,
                max_overexposed_fraction, min_displacement_m, face_id, attempt },
            InspectorReply { request_id, result, status },
            DeviceRequest { request_id, op, arg },
            DeviceReply { request_id, status },
            SupervisorRequest { request_id, op, device, backend, reserved },
            SupervisorReply { request_id, state, status, reserved },
            IoState { stamp, inputs, outputs, link, reserved },
            IoRequest { request_id, op, mask, values, reserved },
            BeltState { stamp, setpoint_hz, frequency_hz, fault_code, flags },
            BeltRequest { request_id, setpoint_hz, op, reserved },
            SimRequest { request_id, op, input, value, trigger, delay_ms, reserved },
        }
    }

    #[test]
    fn wire_enum_codes_round_trip_and_reject_unknown_codes() {
        for kind in SegmentKind::ALL {
            assert_eq!(SegmentKind::from_code(kind.code()), Some(*kind));
        }
        for state in JobState::ALL {
            assert_eq!(JobState::from_code(state.code()), Some(*state));
        }
        assert_eq!(JobState::from_code(9999), None);
        for code in UnreachableCode::ALL {
            assert_eq!(UnreachableCode::from_code(code.code()), Some(*code));
        }
        assert_eq!(UnreachableCode::from_code(UnreachableCode::ALL.len() as u32), None);
        assert_eq!(JobState::Sanding.name(), "sanding");
        for input in IoInput::ALL {
            assert_eq!(IoInput::from_code(input.code()), Some(*input));
            assert!(input.bit() != 0 && input.code() < 32);
        }
        assert_eq!(IoOutput::from_code(IoOutput::ALL.len() as u32), None);
    }
}
