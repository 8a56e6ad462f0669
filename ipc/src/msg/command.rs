//! Requests from the supervisor to each service, and their replies (request-response).
//!
//! Every request carries a `request_id` chosen by the supervisor; the reply repeats it. A reply's
//! [`ReplyStatus`] says whether the request was carried out and, if not, why, in words a person
//! can act on.

use iceoryx2::prelude::ZeroCopySend;

use super::{InspectionResult, JOINTS, MAX_FACES, MessageText, ShortText, codes::wire_enum};

wire_enum! {
    /// Outcome class of a request.
    pub enum ReplyCode {
        /// Carried out.
        Ok = 0 => "ok",
        /// An argument is out of range or unknown; nothing was changed.
        InvalidRequest = 1 => "invalid_request",
        /// The request does not fit the service's state (for example: sand before plan);
        /// nothing was changed.
        OutOfOrder = 2 => "out_of_order",
        /// The operation was attempted and failed (the message says why).
        Failed = 3 => "failed",
        /// The service is working on another request.
        Busy = 4 => "busy",
        /// An input the request names (a cloud) is not here and cannot come any more;
        /// nothing was changed.
        Missing = 5 => "missing",
        /// The device behind the service does not answer now (a fieldbus device lost or
        /// slow); nothing is known to have changed: ask again once it answers.
        Unavailable = 6 => "unavailable",
    }
}

/// Status of a reply.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("sandcell/ReplyStatus")]
pub struct ReplyStatus {
    /// [`ReplyCode`] code.
    pub code: u32,
    /// What went wrong and what to do; empty for [`ReplyCode::Ok`].
    pub message: MessageText,
}

impl ReplyStatus {
    /// Success.
    pub fn ok() -> Self {
        Self { code: ReplyCode::Ok.code(), message: MessageText::empty() }
    }

    /// A failure of class `code` with a message.
    pub fn error(code: ReplyCode, message: &str) -> Self {
        Self { code: code.code(), message: MessageText::new(message) }
    }

    /// The decoded [`ReplyCode`]; `None` for an unknown code.
    pub fn code(&self) -> Option<ReplyCode> {
        ReplyCode::from_code(self.code)
    }

    /// True for [`ReplyCode::Ok`].
    pub fn is_ok(&self) -> bool {
        self.code == ReplyCode::Ok.code()
    }
}

// ---------------------------------------------------------------------------------------------
// Scanner

wire_enum! {
    /// What the scanner is asked to do.
    pub enum ScannerOp {
        /// Capture one view and publish it on the cloud service.
        Capture = 0 => "capture",
    }
}

/// A request to the scanner (simulated or replayed from files).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ScannerRequest")]
pub struct ScannerRequest {
    /// Chosen by the supervisor, repeated in the reply and in the cloud's header.
    pub request_id: u64,
    /// The scan set the view belongs to.
    pub scan_set_id: u64,
    /// [`ScannerOp`] code.
    pub op: u32,
    /// [`super::CloudPurpose`] code of the capture.
    pub purpose: u32,
    /// Index of the view within its scan set, 0-based.
    pub view_index: u32,
    /// Number of views of the scan set.
    pub view_count: u32,
    /// For inspection captures: the face; −1 otherwise.
    pub face_id: i32,
    /// Always 0.
    pub reserved: u32,
}

impl ScannerRequest {
    /// The purpose of a valid capture request, or what is wrong with it in words. Every
    /// scanner (simulated, replayed from files, real) checks its requests with this.
    pub fn capture_purpose(&self) -> Result<super::CloudPurpose, String> {
        use super::CloudPurpose;
        if ScannerOp::from_code(self.op) != Some(ScannerOp::Capture) {
            return Err(format!("unknown scanner operation code {}", self.op));
        }
        let purpose = CloudPurpose::from_code(self.purpose)
            .filter(|p| *p != CloudPurpose::Merged)
            .ok_or_else(|| {
                format!("capture purpose code {} is not model (0) or inspect (1)", self.purpose)
            })?;
        if self.view_count == 0 || self.view_index >= self.view_count {
            return Err(format!(
                "view {} of {} is out of range: the index must be below the count",
                self.view_index, self.view_count
            ));
        }
        if purpose == CloudPurpose::Inspect && self.face_id < 0 {
            return Err(format!("an inspection capture needs its face, not {}", self.face_id));
        }
        Ok(purpose)
    }
}

/// The scanner's reply: the cloud is on the cloud service when this arrives.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ScannerReply")]
pub struct ScannerReply {
    /// The request answered.
    pub request_id: u64,
    /// Id of the published cloud (0 on failure).
    pub cloud_id: u64,
    /// Points in the published cloud.
    pub point_count: u64,
    /// Outcome.
    pub status: ReplyStatus,
}

// ---------------------------------------------------------------------------------------------
// Modeler

wire_enum! {
    /// What the modeler is asked to do.
    pub enum ModelerOp {
        /// Start collecting the views of a scan set (drops any views collected before).
        BeginScanSet = 0 => "begin_scan_set",
        /// Build the model from the views collected; publishes the model and the merged cloud.
        Build = 1 => "build",
        /// Forget every view and model.
        Reset = 2 => "reset",
    }
}

/// A request to the modeler.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ModelerRequest")]
pub struct ModelerRequest {
    /// Chosen by the supervisor.
    pub request_id: u64,
    /// The scan set to collect or build.
    pub scan_set_id: u64,
    /// [`ModelerOp`] code.
    pub op: u32,
    /// Number of views the scan set has.
    pub view_count: u32,
}

/// The modeler's reply: on success the model is on the model service when this arrives.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ModelerReply")]
pub struct ModelerReply {
    /// The request answered.
    pub request_id: u64,
    /// Id of the published model (0: none).
    pub model_id: u64,
    /// Worst per-view registration RMS error, m.
    pub registration_rms_m: f64,
    /// Faces in the model.
    pub face_count: u32,
    /// Views that went into the model.
    pub views_used: u32,
    /// Outcome.
    pub status: ReplyStatus,
}

// ---------------------------------------------------------------------------------------------
// Planner

wire_enum! {
    /// What the planner is asked to do.
    pub enum PlannerOp {
        /// Plan the face order and all paths for a model, starting at `q_start`.
        Plan = 0 => "plan",
        /// Publish the segments (transition, approach, sand, retract) to the face `face_id`
        /// of the current plan, starting at `q_start`.
        Segments = 1 => "segments",
        /// Publish a transition from `q_start` to the scan-station pose for inspecting `face_id`
        /// (or, for −1, to the first scan view).
        ToScanStation = 2 => "to_scan_station",
        /// Forget the plan.
        Reset = 3 => "reset",
        /// Publish a move from `q_start` to view `face_id` of the scan set (0-based), checked
        /// against the scan envelope in place of the object; needs no model or plan.
        ScanView = 4 => "scan_view",
        /// Publish a move from `q_start` to the docking pose, checked against the scan envelope
        /// in place of the object; needs no model or plan.
        Dock = 5 => "dock",
    }
}

/// A request to the planner.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/PlannerRequest")]
pub struct PlannerRequest {
    /// Chosen by the supervisor.
    pub request_id: u64,
    /// The model to plan for.
    pub model_id: u64,
    /// Measured joint positions to start from [m, m, rad, rad].
    pub q_start: [f64; JOINTS],
    /// [`PlannerOp`] code.
    pub op: u32,
    /// Target face (for `Segments`, `ToScanStation`); −1 for none.
    pub face_id: i32,
}

wire_enum! {
    /// Why the planner leaves a face of the model out of the plan (see
    /// [`PlannerReply::unreachable`]).
    pub enum UnreachableCode {
        /// A revolute joint (θ1, θ2) would have to leave its limits to present the face.
        JointLimit = 0 => "joint_limit",
        /// A carriage (x, y) would have to travel past its end to present the face.
        BeyondReach = 1 => "beyond_reach",
        /// A pose the face needs (contact, standoff, the approach between them, inspection)
        /// collides with a body of the cell.
        Collision = 2 => "collision",
        /// No collision-free path between the scan station and the face's standoff pose.
        NoPath = 3 => "no_path",
    }
}

/// A face of the model that the plan leaves out, and why.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("sandcell/UnreachableFace")]
pub struct UnreachableFace {
    /// The model's face id.
    pub face_id: u32,
    /// [`UnreachableCode`] code.
    pub code: u32,
    /// The reason in words, with the numbers (which joint, the value it would need and its
    /// limit; which bodies collide at which pose).
    pub reason: MessageText,
}

/// The planner's reply.
///
/// To `plan`: the order of the faces the cell can sand (`face_count`, `order`) and the faces it
/// cannot (`unreachable_count`, `unreachable`; read them with [`PlannerReply::unreachable`]).
/// Every sandable face of the model is in exactly one of the two. Unreachable faces do not fail
/// a plan: a model none of whose faces can be sanded is planned with an empty order.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("sandcell/PlannerReply")]
pub struct PlannerReply {
    /// The request answered.
    pub request_id: u64,
    /// Id of the plan (0: none).
    pub plan_id: u64,
    /// Cost of the face order (eq. 12), weighted joint units squared.
    pub order_cost: f64,
    /// Id of the first segment published by this request (0: none).
    pub first_segment_id: u64,
    /// Number of segments published by this request.
    pub segment_count: u32,
    /// Faces in the planned order.
    pub face_count: u32,
    /// The planned face order; only the first `face_count` are valid.
    pub order: [u32; MAX_FACES],
    /// Outcome. A request for the segments of an unreachable face is refused with the reason.
    pub status: ReplyStatus,
    /// Faces the plan leaves out (replies to `plan` only).
    pub unreachable_count: u32,
    /// Always 0.
    pub reserved: u32,
    /// The faces left out, in the model's order; only the first `unreachable_count` are valid.
    pub unreachable: [UnreachableFace; MAX_FACES],
}

impl Default for PlannerReply {
    fn default() -> Self {
        Self {
            request_id: 0,
            plan_id: 0,
            order_cost: 0.0,
            first_segment_id: 0,
            segment_count: 0,
            face_count: 0,
            order: [0; MAX_FACES],
            status: ReplyStatus::default(),
            unreachable_count: 0,
            reserved: 0,
            unreachable: [UnreachableFace::default(); MAX_FACES],
        }
    }
}

impl PlannerReply {
    /// The faces the plan leaves out, in the model's order: each face's id, its reason code
    /// (`None` for a code this build does not know) and the reason in words. A count beyond
    /// [`MAX_FACES`] (from a foreign writer) is read as [`MAX_FACES`].
    ///
    /// ```
    /// use sandcell_ipc::msg::{PlannerReply, UnreachableCode};
    ///
    /// let mut reply = PlannerReply::default();
    /// let reason = "θ1 would need -0.262 rad at the contact pose, limit -0.170 rad";
    /// assert!(reply.push_unreachable(4, UnreachableCode::JointLimit, reason));
    /// let faces: Vec<_> = reply.unreachable().collect();
    /// assert_eq!(faces, [(4, Some(UnreachableCode::JointLimit), reason)]);
    /// ```
    pub fn unreachable(&self) -> impl Iterator<Item = (u32, Option<UnreachableCode>, &str)> {
        let count = (self.unreachable_count as usize).min(MAX_FACES);
        self.unreachable[..count]
            .iter()
            .map(|u| (u.face_id, UnreachableCode::from_code(u.code), u.reason.as_str()))
    }

    /// Adds a face to those the plan leaves out (the reason is cut to
    /// [`MessageText::CAPACITY`] bytes); false, and nothing added, when [`MAX_FACES`] are
    /// listed already.
    pub fn push_unreachable(&mut self, face_id: u32, code: UnreachableCode, reason: &str) -> bool {
        let count = self.unreachable_count as usize;
        let Some(slot) = self.unreachable.get_mut(count) else {
            return false;
        };
        *slot = UnreachableFace { face_id, code: code.code(), reason: MessageText::new(reason) };
        self.unreachable_count += 1;
        true
    }
}

// ---------------------------------------------------------------------------------------------
// Controller

wire_enum! {
    /// What the controller is asked to do.
    pub enum ControllerOp {
        /// Execute the segment `segment_id` (already published by the planner).
        Execute = 0 => "execute",
        /// Stop the current segment and hold position.
        Hold = 1 => "hold",
        /// Clear a safe stop after the cause is gone.
        Reset = 2 => "reset",
    }
}

/// A request to the controller.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ControllerRequest")]
pub struct ControllerRequest {
    /// Chosen by the supervisor.
    pub request_id: u64,
    /// The segment to execute.
    pub segment_id: u64,
    /// [`ControllerOp`] code.
    pub op: u32,
    /// Always 0.
    pub reserved: u32,
}

wire_enum! {
    /// How a segment ended.
    pub enum SegmentOutcome {
        /// Accepted; the final reply follows when the segment ends.
        Accepted = 0 => "accepted",
        /// Executed to its end.
        Completed = 1 => "completed",
        /// Ended by a safe stop (see the safety flags).
        SafeStopped = 2 => "safe_stopped",
        /// Ended by a hold request.
        Held = 3 => "held",
    }
}

/// The controller's reply to a request; for `Execute` a first reply says `Accepted` and a
/// second one reports how the segment ended.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/ControllerReply")]
pub struct ControllerReply {
    /// The request answered.
    pub request_id: u64,
    /// The segment concerned.
    pub segment_id: u64,
    /// Mean contact force while in contact, N.
    pub contact_force_mean_n: f64,
    /// Standard deviation of the contact force while in contact, N.
    pub contact_force_std_n: f64,
    /// RMS of f_e − f_d while in contact, N.
    pub force_rms_error_n: f64,
    /// Cell time spent on the segment, s.
    pub duration_s: f64,
    /// [`SegmentOutcome`] code.
    pub outcome: u32,
    /// [`super::safety_flags`] bits of a safe stop.
    pub safety_flags: u32,
    /// Outcome of the request.
    pub status: ReplyStatus,
}

// ---------------------------------------------------------------------------------------------
// Inspector

/// A request to the inspector: judge one face from its scans before and after sanding.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/InspectorRequest")]
pub struct InspectorRequest {
    /// Chosen by the supervisor.
    pub request_id: u64,
    /// The model the face belongs to.
    pub model_id: u64,
    /// The cloud scanned before sanding.
    pub before_cloud_id: u64,
    /// The cloud scanned after sanding.
    pub after_cloud_id: u64,
    /// Pass threshold: the overexposed fraction must be below this, 0..1.
    pub max_overexposed_fraction: f64,
    /// Pass threshold: the surface must have moved inwards by at least this, m.
    pub min_displacement_m: f64,
    /// The face to judge.
    pub face_id: u32,
    /// The sanding attempt, 1-based.
    pub attempt: u32,
}

/// The inspector's reply.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/InspectorReply")]
pub struct InspectorReply {
    /// The request answered.
    pub request_id: u64,
    /// The result (also published on the inspection service).
    pub result: InspectionResult,
    /// Outcome of the request.
    pub status: ReplyStatus,
}

// ---------------------------------------------------------------------------------------------
// Devices: robot drives, force sensor

wire_enum! {
    /// What a device driver is asked to do.
    pub enum DeviceOp {
        /// Force sensor: take the current reading as the bias (tare).
        Bias = 0 => "bias",
        /// Drives: brake and hold.
        Brake = 1 => "brake",
        /// Drives: release the brake and accept torque commands again.
        Release = 2 => "release",
        /// Simulator: serve the devices of the [`served_devices`] mask `arg` besides the robot;
        /// a device left out is served by its hardware driver (the supervisor's device swap).
        Serve = 4 => "serve",
    }
}

/// Bits of the `arg` of [`DeviceOp::Serve`].
pub mod served_devices {
    /// The force sensor (`sensor/wrench`, `sensor/command`).
    pub const SENSOR: u32 = 1 << 0;
    /// The scanner (`scanner/command`, `scanner/cloud`).
    pub const SCANNER: u32 = 1 << 1;
    /// The I/O module (`io/state`, `io/command`).
    pub const IO: u32 = 1 << 2;
    /// The belt's frequency converter (`belt/state`, `belt/command`).
    pub const BELT: u32 = 1 << 3;
}

/// A request to a device driver.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/DeviceRequest")]
pub struct DeviceRequest {
    /// Chosen by the supervisor.
    pub request_id: u64,
    /// [`DeviceOp`] code.
    pub op: u32,
    /// Argument of the operation (the device mask for `Serve`).
    pub arg: u32,
}

/// A device driver's reply.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/DeviceReply")]
pub struct DeviceReply {
    /// The request answered.
    pub request_id: u64,
    /// Outcome.
    pub status: ReplyStatus,
}

// ---------------------------------------------------------------------------------------------
// Simulator

wire_enum! {
    /// A drill the simulator is asked to run: what a real cell's surroundings would do to it
    /// (tests, commissioning, operator training). Only the simulator serves these.
    pub enum SimOp {
        /// Hold input `input` (an [`super::IoInput`] code) at `value` (0 or 1) over what the
        /// simulation says, until released: the air supply lost, the emergency-stop chain
        /// opened, the guard door opened, a part taken from the dock.
        HoldInput = 0 => "hold_input",
        /// Let the simulation drive input `input` again.
        ReleaseInput = 1 => "release_input",
        /// Press the panel's button `input` (cycle start or reset) for `value` ms.
        PressButton = 2 => "press_button",
        /// Trip the belt's converter with fault code `value` (not 0).
        BeltFault = 3 => "belt_fault",
        /// The part feeder: `value` 1 puts the next part on the dock and presses cycle start
        /// whenever the dock is empty (the default), 0 leaves the dock empty.
        Feeder = 4 => "feeder",
        /// The gripper cylinder: `value` 1 jams it (it stays where it is, its end-position
        /// sensors with it), 0 frees it.
        JamGripper = 5 => "jam_gripper",
        /// A servo drive faults with error code `value` (not 0), the axis `input` (0: x,
        /// 1: y, 2: θ1, 3: θ2): only when the simulator serves its robot as EtherCAT drives.
        DriveFault = 6 => "drive_fault",
        /// A link to a device served over its hardware protocol is cut for `value` ms (not
        /// 0), the link `input` (a [`SimLink`] code): the Net F/T box falls silent, or the
        /// Modbus I/O module's or converter's connections are reset and new ones refused.
        CutLink = 7 => "cut_link",
    }
}

wire_enum! {
    /// A link of the simulator to a hardware driver (the EtherCAT segment is cut at its
    /// network interface instead).
    pub enum SimLink {
        /// The force sensor as a Net F/T box: its UDP stream.
        Netft = 0 => "netft",
        /// The I/O module as a Modbus TCP server: its connections.
        ModbusIo = 1 => "modbus_io",
        /// The belt's converter as a Modbus TCP server: its connections.
        ModbusBelt = 2 => "modbus_belt",
    }
}

wire_enum! {
    /// When a drill takes effect: `delay_ms` of cell time after its condition first holds
    /// (counted from when the simulator received the request).
    pub enum SimTrigger {
        /// From now.
        Now = 0 => "now",
        /// From the next moment the object touches the belt.
        InContact = 1 => "in_contact",
        /// From the next moment the robot moves (a joint faster than 5 mm/s or 0.01 rad/s) out
        /// of contact.
        Moving = 2 => "moving",
        /// From the next moment the robot is at rest, out of contact, with its drives enabled.
        AtRest = 3 => "at_rest",
    }
}

/// A drill for the simulator; the reply is a [`DeviceReply`], sent when the drill is armed
/// (it takes effect later when its trigger says so).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("sandcell/SimRequest")]
pub struct SimRequest {
    /// Chosen by the caller.
    pub request_id: u64,
    /// [`SimOp`] code.
    pub op: u32,
    /// The [`super::IoInput`] code the drill concerns (`HoldInput`, `ReleaseInput`,
    /// `PressButton`), the axis (`DriveFault`), the [`SimLink`] code (`CutLink`); 0 otherwise.
    pub input: u32,
    /// The drill's value (see [`SimOp`]).
    pub value: u32,
    /// [`SimTrigger`] code.
    pub trigger: u32,
    /// Cell time after the trigger, ms.
    pub delay_ms: u32,
    /// Always 0.
    pub reserved: u32,
}

// ---------------------------------------------------------------------------------------------
// Supervisor

wire_enum! {
    /// What the supervisor is asked to do (by an operator's tool).
    pub enum SupervisorOp {
        /// Stop at the end of the current step; the robot holds.
        Pause = 0 => "pause",
        /// Go on from where the job paused.
        Resume = 1 => "resume",
        /// End the batch: the robot holds, the journal keeps what was done.
        Abort = 2 => "abort",
        /// Serve `device` by `backend` from now on (commissioning); refused while the robot is
        /// in contact.
        Swap = 3 => "swap",
        /// Go on, the part in the gripper taken as a new one: the faces the journal has done on
        /// the object are sanded again.
        ResumeAsNewPart = 4 => "resume as a new part",
        /// Acknowledge a safety stop once its cause is gone (the emergency-stop chain closed,
        /// the door shut, the air back), as the panel's reset button does; `resume` goes on.
        Reset = 5 => "reset",
    }
}

wire_enum! {
    /// A device of the cell.
    pub enum Device {
        /// The robot drives (and the fixture).
        Robot = 0 => "robot",
        /// The force/torque sensor.
        Sensor = 1 => "sensor",
        /// The structured-light scanner.
        Scanner = 2 => "scanner",
        /// The digital I/O module (gripper, back plate, safety circuit, operator panel).
        Io = 3 => "io",
        /// The belt motor's frequency converter.
        Belt = 4 => "belt",
    }
}

/// A request to the supervisor.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/SupervisorRequest")]
pub struct SupervisorRequest {
    /// Chosen by the caller.
    pub request_id: u64,
    /// [`SupervisorOp`] code.
    pub op: u32,
    /// For `Swap`: the [`Device`] code.
    pub device: u32,
    /// For `Swap`: the backend's name as in the cell config (`sim`, `netft`, `files`, …).
    pub backend: ShortText,
    /// Always 0.
    pub reserved: u32,
}

/// The supervisor's reply.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("sandcell/SupervisorReply")]
pub struct SupervisorReply {
    /// The request answered.
    pub request_id: u64,
    /// [`super::JobState`] code after the request.
    pub state: u32,
    /// Outcome; a refusal says why (for example: the robot is in contact).
    pub status: ReplyStatus,
    /// Always 0.
    pub reserved: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unreachable_faces_of_a_plan_reply_round_trip_through_its_bytes() {
        let mut reply = PlannerReply { face_count: 2, ..PlannerReply::default() };
        reply.order[..2].copy_from_slice(&[1, 2]);
        let limit = "θ1 would need -0.262 rad at the contact pose, limit -0.170 rad";
        let collision = "at the standoff pose the jaw +x comes within 1.2 mm of the guard \
                         (allowed 5.0 mm)";
        assert!(reply.push_unreachable(4, UnreachableCode::JointLimit, limit));
        assert!(reply.push_unreachable(7, UnreachableCode::Collision, collision));
        // Copied byte for byte, as shared memory carries it.
        // SAFETY: a reply has no padding (pinned in `msg::layout_tests`): every byte is defined.
        let bytes = unsafe {
            core::slice::from_raw_parts(
                (&reply as *const PlannerReply).cast::<u8>(),
                size_of::<PlannerReply>(),
            )
        }
        .to_vec();
        let mut copy = PlannerReply::default();
        // SAFETY: the sizes match and every byte of a reply is an integer, float or text byte.
        unsafe {
            core::ptr::copy_nonoverlapping(
                bytes.as_ptr(),
                (&mut copy as *mut PlannerReply).cast::<u8>(),
                bytes.len(),
            );
        }
        assert_eq!(copy, reply);
        let faces: Vec<_> = copy.unreachable().collect();
        assert_eq!(
            faces,
            [
                (4, Some(UnreachableCode::JointLimit), limit),
                (7, Some(UnreachableCode::Collision), collision)
            ]
        );
        assert_eq!(copy.order[..copy.face_count as usize], [1, 2]);
    }

    #[test]
    fn an_unknown_code_and_a_foreign_count_are_read_safely_and_a_full_list_refuses_more() {
        let mut reply = PlannerReply::default();
        for face in 0..MAX_FACES as u32 {
            assert!(reply.push_unreachable(face, UnreachableCode::NoPath, "no path"));
        }
        assert!(!reply.push_unreachable(99, UnreachableCode::NoPath, "no path"));
        assert_eq!(reply.unreachable().count(), MAX_FACES);
        reply.unreachable[0].code = 999;
        reply.unreachable_count = 10_000;
        let first = reply.unreachable().next().unwrap();
        assert_eq!(first, (0, None, "no path"));
        assert_eq!(reply.unreachable().count(), MAX_FACES);
        // A reason longer than the text's capacity is cut, not refused.
        let mut reply = PlannerReply::default();
        assert!(reply.push_unreachable(1, UnreachableCode::Collision, &"x".repeat(400)));
        let (_, _, reason) = reply.unreachable().next().unwrap();
        assert!(reason.len() <= MessageText::CAPACITY && reason.ends_with('…'), "{reason}");
    }
}
