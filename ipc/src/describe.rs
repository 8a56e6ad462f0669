//! Every sandcell message as JSON (codes decoded to names), and as one line of text made from
//! it. Clouds and trajectories are summarised: count, bounds, header; for a recording a cloud is
//! also a whole `foxglove.PointCloud`, whose JSON Schema is here beside it.

use crate::msg::{
    BeltState, CellState, CloudFrame, CloudHeader, CloudPurpose, CommandMode, ControlPhase,
    ControllerStatus, DriveStatus, Health, Heartbeat, InspectionResult, IoInput, IoLink, IoOutput,
    IoState, JobState, JointCommand, JointState, ObjectModel, Point, SegmentKind, SensorStatus,
    ServiceState, Stamp, TrajectoryHeader, Verdict, Waypoint, WrenchSample, belt_flags,
    drive_flags, fail_reasons, machine_known, safety_flags, sensor_flags, slice_bytes,
};
use base64::Engine as _;
use serde_json::{Value, json};

/// A message as JSON.
pub trait Describe {
    /// The message, every field, codes as names.
    fn json(&self) -> Value;
}

/// A header-and-slice message, summarised.
pub trait DescribeSlice<P> {
    /// The header and a summary of the elements.
    fn json(&self, elements: &[P]) -> Value;

    /// What a recording keeps as JSON: the summary, or for a cloud every point (as
    /// `foxglove.PointCloud`).
    fn record_json(&self, elements: &[P]) -> Value {
        self.json(elements)
    }
}

fn stamp(s: &Stamp) -> Value {
    json!({ "seq": s.seq, "cell_time_s": s.cell_time_ns as f64 * 1e-9, "publish_mono_ns": s.publish_mono_ns })
}

fn name_or<T: Copy>(decoded: Option<T>, name: impl Fn(T) -> &'static str, code: u32) -> Value {
    match decoded {
        Some(value) => json!(name(value)),
        None => json!(format!("unknown ({code})")),
    }
}

fn flags(bits: u32, names: &[(u32, &str)]) -> Value {
    json!(names.iter().filter(|(bit, _)| bits & bit != 0).map(|(_, n)| *n).collect::<Vec<_>>())
}

impl Describe for JointState {
    fn json(&self) -> Value {
        json!({
            "stamp": stamp(&self.stamp), "tick": self.tick, "q": self.q, "qd": self.qd,
            "tau": self.tau,
            "drive_flags": flags(self.drive_flags, &[
                (drive_flags::BRAKED, "braked"),
                (drive_flags::WATCHDOG_TRIPPED, "watchdog_tripped"),
                (drive_flags::AT_LIMIT, "at_limit"),
                (drive_flags::SATURATED, "saturated"),
                (drive_flags::SAFE_TORQUE_OFF, "safe_torque_off"),
            ]),
        })
    }
}

impl Describe for JointCommand {
    fn json(&self) -> Value {
        json!({
            "stamp": stamp(&self.stamp), "tick": self.tick, "tau": self.tau,
            "mode": name_or(CommandMode::from_code(self.mode), CommandMode::name, self.mode),
        })
    }
}

impl Describe for WrenchSample {
    fn json(&self) -> Value {
        json!({
            "stamp": stamp(&self.stamp), "sensor_sequence": self.sensor_sequence,
            "force": self.force, "torque": self.torque, "sensor_status": self.sensor_status,
            "sensor_flags": flags(self.sensor_flags, &[
                (sensor_flags::FAULT, "fault"),
                (sensor_flags::SATURATED, "saturated"),
                (sensor_flags::UNBIASED, "unbiased"),
            ]),
        })
    }
}

impl Describe for DriveStatus {
    fn json(&self) -> Value {
        let axes: Vec<Value> = (0..self.statusword.len())
            .map(|axis| {
                json!({
                    "statusword": format!("{:#06x}", self.statusword[axis]),
                    "error_code": format!("{:#06x}", self.error_code[axis]),
                    "in_op": self.in_op & (1 << axis) != 0,
                })
            })
            .collect();
        json!({
            "stamp": stamp(&self.stamp), "cycles": self.cycles, "late_cycles": self.late_cycles,
            "lost_frames": self.lost_frames, "wkc_errors": self.wkc_errors,
            "quick_stops": self.quick_stops, "max_round_trip_us": self.max_round_trip_ns as f64 * 1e-3,
            "axes": axes, "stopped": self.stopped != 0, "fault": self.fault.as_str(),
        })
    }
}

impl Describe for SensorStatus {
    fn json(&self) -> Value {
        json!({
            "stamp": stamp(&self.stamp), "received": self.received, "lost": self.lost,
            "rejected": self.rejected, "out_of_order": self.out_of_order,
            "faulted": self.faulted, "silences": self.silences,
            "start_requests": self.start_requests, "last_status": self.last_status,
            "silent": self.silent != 0, "fault": self.fault.as_str(),
        })
    }
}

/// The I/O module's signals by name: every input and output with its value.
fn io_signals(inputs: u32, outputs: u32) -> Value {
    let inputs: serde_json::Map<String, Value> =
        IoInput::ALL.iter().map(|i| (i.name().to_owned(), json!(inputs & i.bit() != 0))).collect();
    let outputs: serde_json::Map<String, Value> = IoOutput::ALL
        .iter()
        .map(|o| (o.name().to_owned(), json!(outputs & o.bit() != 0)))
        .collect();
    json!({ "inputs": inputs, "outputs": outputs })
}

fn belt(flags_bits: u32, fault_code: u32, frequency_hz: f64) -> Value {
    json!({
        "frequency_hz": frequency_hz,
        "flags": flags(flags_bits, &[
            (belt_flags::RUNNING, "running"),
            (belt_flags::AT_SPEED, "at_speed"),
            (belt_flags::FAULT, "fault"),
        ]),
        "fault_code": fault_code,
    })
}

impl Describe for IoState {
    fn json(&self) -> Value {
        let mut value = io_signals(self.inputs, self.outputs);
        value["stamp"] = stamp(&self.stamp);
        value["link"] = name_or(IoLink::from_code(self.link), IoLink::name, self.link);
        value
    }
}

impl Describe for BeltState {
    fn json(&self) -> Value {
        let mut value = belt(self.flags, self.fault_code, self.frequency_hz);
        value["stamp"] = stamp(&self.stamp);
        value["setpoint_hz"] = json!(self.setpoint_hz);
        value
    }
}

impl Describe for ObjectModel {
    fn json(&self) -> Value {
        let faces: Vec<Value> = self
            .faces
            .iter()
            .take((self.face_count as usize).min(self.faces.len()))
            .map(|f| {
                json!({
                    "face_id": f.face_id, "normal": f.normal, "offset_m": f.offset_m,
                    "centroid": f.centroid, "area_m2": f.area_m2, "fit_rms_m": f.fit_rms_m,
                    "points": f.point_count, "vertices": f.vertex_count,
                    "sandable": f.sandable != 0,
                })
            })
            .collect();
        json!({
            "stamp": stamp(&self.stamp), "model_id": self.model_id,
            "scan_set_id": self.scan_set_id, "registration_rms_m": self.registration_rms_m,
            "face_count": self.face_count, "faces": faces,
        })
    }
}

impl Describe for ControllerStatus {
    fn json(&self) -> Value {
        json!({
            "stamp": stamp(&self.stamp), "tick": self.tick, "segment_id": self.segment_id,
            "z_q": self.z_q, "u": self.u, "contact_force_n": self.contact_force_n,
            "force_setpoint_n": self.force_setpoint_n, "task_position_m": self.task_position_m,
            "task_setpoint_m": self.task_setpoint_m, "compute_ns": self.compute_ns,
            "phase": name_or(ControlPhase::from_code(self.phase), ControlPhase::name, self.phase),
            "safety_flags": safety_flags::describe(self.safety_flags),
        })
    }
}

impl Describe for InspectionResult {
    fn json(&self) -> Value {
        let reasons = [
            (fail_reasons::OVEREXPOSED, "overexposed"),
            (fail_reasons::NOT_MOVED, "not_moved"),
            (fail_reasons::LOW_COVERAGE, "low_coverage"),
        ];
        json!({
            "stamp": stamp(&self.stamp), "face_id": self.face_id, "attempt": self.attempt,
            "verdict": name_or(Verdict::from_code(self.verdict), Verdict::name, self.verdict),
            "fail_reasons": flags(self.fail_reasons, &reasons),
            "overexposed_fraction": self.overexposed_fraction,
            "displacement_m": self.displacement_m, "coverage": self.coverage,
            "points_before": self.points_before, "points_after": self.points_after,
            "before_cloud_id": self.before_cloud_id, "after_cloud_id": self.after_cloud_id,
        })
    }
}

impl Describe for CellState {
    fn json(&self) -> Value {
        let services: Vec<Value> = self
            .services
            .iter()
            .take((self.service_count as usize).min(self.services.len()))
            .map(|s| {
                json!({
                    "name": s.name.as_str(), "pid": s.pid, "restarts": s.restarts,
                    "health": name_or(Health::from_code(s.health), Health::name, s.health),
                    "heartbeat_age_ms": (s.heartbeat_age_ms != u32::MAX).then_some(s.heartbeat_age_ms),
                })
            })
            .collect();
        json!({
            "stamp": stamp(&self.stamp),
            "state": name_or(JobState::from_code(self.state), JobState::name, self.state),
            "object": self.object_index + 1, "objects": self.object_count,
            "view": self.view_index + 1, "views": self.view_count,
            "face_id": self.face_id, "face_position": self.face_position + 1,
            "faces": self.face_count, "attempt": self.attempt, "fault": self.fault.as_str(),
            "io": (self.machine_known & machine_known::IO != 0)
                .then(|| io_signals(self.io_inputs, self.io_outputs)),
            "belt": (self.machine_known & machine_known::BELT != 0)
                .then(|| belt(self.belt_flags, self.belt_fault_code, self.belt_frequency_hz)),
            "services": services,
            "slips": self.slips, "slipped_ms": self.slipped_ns as f64 * 1e-6,
            "host_stalls": self.host_stalls,
        })
    }
}

impl Describe for Heartbeat {
    fn json(&self) -> Value {
        json!({
            "stamp": stamp(&self.stamp), "service": self.service.as_str(), "pid": self.pid,
            "state": name_or(ServiceState::from_code(self.state), ServiceState::name, self.state),
            "ticks": self.ticks, "deadline_misses": self.deadline_misses,
            "max_tick_us": self.max_tick_ns as f64 * 1e-3,
            "mean_tick_us": self.mean_tick_ns as f64 * 1e-3, "fault": self.fault.as_str(),
            "max_late_us": self.max_late_ns as f64 * 1e-3, "slips": self.slips,
            "slipped_ms": self.slipped_ns as f64 * 1e-6,
        })
    }
}

/// Smallest and largest of each coordinate.
fn bounds(points: impl Iterator<Item = [f64; 3]>) -> Value {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut any = false;
    for p in points.filter(|p| p.iter().all(|v| v.is_finite())) {
        any = true;
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    if any { json!({ "min": lo, "max": hi }) } else { Value::Null }
}

impl DescribeSlice<Point> for CloudHeader {
    fn record_json(&self, points: &[Point]) -> Value {
        point_cloud(self, points)
    }

    fn json(&self, points: &[Point]) -> Value {
        let overexposed =
            points.iter().filter(|p| p.intensity >= crate::msg::OVEREXPOSED_INTENSITY).count();
        json!({
            "stamp": stamp(&self.stamp), "cloud_id": self.cloud_id,
            "scan_set_id": self.scan_set_id, "request_id": self.request_id,
            "purpose": name_or(CloudPurpose::from_code(self.purpose), CloudPurpose::name, self.purpose),
            "frame": name_or(CloudFrame::from_code(self.frame), CloudFrame::name, self.frame),
            "view": self.view_index, "views": self.view_count, "face_id": self.face_id,
            "q_at_capture": self.q_at_capture, "scanner_origin": self.scanner_origin,
            "points": points.len(), "overexposed": overexposed,
            "bounds_m": bounds(points.iter().map(|p| [f64::from(p.x), f64::from(p.y), f64::from(p.z)])),
        })
    }
}

impl DescribeSlice<Waypoint> for TrajectoryHeader {
    fn json(&self, waypoints: &[Waypoint]) -> Value {
        let joint_bounds = |pick: fn(&Waypoint) -> [f64; 4]| {
            let mut lo = [f64::INFINITY; 4];
            let mut hi = [f64::NEG_INFINITY; 4];
            for w in waypoints {
                for (k, v) in pick(w).into_iter().enumerate() {
                    lo[k] = lo[k].min(v);
                    hi[k] = hi[k].max(v);
                }
            }
            if waypoints.is_empty() { Value::Null } else { json!({ "min": lo, "max": hi }) }
        };
        json!({
            "stamp": stamp(&self.stamp), "segment_id": self.segment_id, "plan_id": self.plan_id,
            "kind": name_or(SegmentKind::from_code(self.kind), SegmentKind::name, self.kind),
            "target_face": self.target_face, "duration_s": self.duration_s,
            "contact_force_n": self.contact.force_n, "contact_duration_s": self.contact.duration_s,
            "waypoints": waypoints.len(),
            "start_q": waypoints.first().map(|w| w.q), "end_q": waypoints.last().map(|w| w.q),
            "q_bounds": joint_bounds(|w| w.q), "qd_bounds": joint_bounds(|w| w.qd),
        })
    }
}

/// Foxglove's `foxglove.PointCloud` as a JSON Schema.
pub fn point_cloud_schema() -> Value {
    let vector = |names: &[&str]| {
        let props: serde_json::Map<String, Value> =
            names.iter().map(|n| ((*n).to_owned(), json!({ "type": "number" }))).collect();
        json!({ "type": "object", "properties": props })
    };
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "foxglove.PointCloud",
        "type": "object",
        "properties": {
            "timestamp": { "type": "object", "properties": {
                "sec": { "type": "integer" }, "nsec": { "type": "integer" } } },
            "frame_id": { "type": "string" },
            "pose": { "type": "object", "properties": {
                "position": vector(&["x", "y", "z"]),
                "orientation": vector(&["x", "y", "z", "w"]) } },
            "point_stride": { "type": "integer" },
            "fields": { "type": "array", "items": { "type": "object", "properties": {
                "name": { "type": "string" }, "offset": { "type": "integer" },
                "type": { "type": "integer" } } } },
            "data": { "type": "string", "contentEncoding": "base64" }
        }
    })
}

/// A cloud as a `foxglove.PointCloud` JSON message.
pub fn point_cloud(header: &CloudHeader, points: &[Point]) -> Value {
    const FLOAT32: u32 = 7;
    let t = header.stamp.cell_time_ns;
    let frame = match CloudFrame::from_code(header.frame) {
        Some(CloudFrame::Object) => "object",
        _ => "world",
    };
    let fields: Vec<Value> = ["x", "y", "z", "intensity"]
        .iter()
        .enumerate()
        .map(|(i, name)| json!({ "name": name, "offset": 4 * i, "type": FLOAT32 }))
        .collect();
    json!({
        "timestamp": { "sec": t / 1_000_000_000, "nsec": t % 1_000_000_000 },
        "frame_id": frame,
        "pose": { "position": { "x": 0.0, "y": 0.0, "z": 0.0 },
                  "orientation": { "x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0 } },
        "point_stride": 16,
        "fields": fields,
        "data": base64::engine::general_purpose::STANDARD.encode(slice_bytes(points)),
    })
}

/// One line of text from a JSON value: `key=value` pairs, numbers to five significant digits,
/// nested objects as `key.sub=value`.
pub fn text(value: &Value) -> String {
    let mut out = Vec::new();
    flatten("", value, &mut out);
    out.join(" ")
}

fn flatten(prefix: &str, value: &Value, out: &mut Vec<String>) {
    match value {
        Value::Object(map) => {
            for (key, v) in map {
                let key = if prefix.is_empty() { key.clone() } else { format!("{prefix}.{key}") };
                if matches!(v, Value::Array(items) if items.iter().any(Value::is_object)) {
                    if let Value::Array(items) = v {
                        for (i, item) in items.iter().enumerate() {
                            flatten(&format!("{key}[{i}]"), item, out);
                        }
                    }
                } else {
                    flatten(&key, v, out);
                }
            }
        }
        other => out.push(format!("{prefix}={}", scalar(other))),
    }
}

fn scalar(value: &Value) -> String {
    match value {
        Value::Number(n) if n.is_f64() => number(n.as_f64().unwrap_or(f64::NAN)),
        Value::Array(items) => {
            format!("[{}]", items.iter().map(scalar).collect::<Vec<_>>().join(" "))
        }
        Value::String(s) if s.is_empty() => "\"\"".into(),
        Value::String(s) if s.contains(' ') => format!("{s:?}"),
        Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

fn number(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let magnitude = v.abs();
    if (1e-3..1e6).contains(&magnitude) {
        let digits = (4 - magnitude.log10().floor() as i32).max(0) as usize;
        format!("{v:.digits$}")
    } else {
        format!("{v:.4e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_is_flat_and_numbers_are_short() {
        let value = json!({ "a": 1, "b": { "c": 0.000123456, "d": [1.5, 2.25] }, "e": "x y",
            "f": [{ "g": 1 }, { "g": 2 }] });
        assert_eq!(
            text(&value),
            "a=1 b.c=1.2346e-4 b.d=[1.5000 2.2500] e=\"x y\" f[0].g=1 f[1].g=2"
        );
        assert_eq!(number(12345.678), "12346");
        assert_eq!(number(-25.0), "-25.000");
    }

    #[test]
    fn codes_are_named_and_unknown_codes_say_so() {
        let state = JointState { drive_flags: drive_flags::BRAKED, ..JointState::default() };
        assert_eq!(state.json()["drive_flags"], json!(["braked"]));
        let status = ControllerStatus { phase: 99, ..ControllerStatus::default() };
        assert_eq!(status.json()["phase"], json!("unknown (99)"));
    }
}
