//! ROS 2 without ROS 2 installed: the standard messages in CDR, and rmw_zenoh's conventions
//! for topics (key `<domain>/<topic>/<dds type>/<type hash>`), liveliness tokens
//! (`@ros2_lv/…` for the node and each publisher) and the attachment every sample carries
//! (sequence number, source time, publisher gid). A machine with rmw_zenoh (Jazzy 0.2.4 or
//! newer, Kilted, Rolling) then sees the cell's node and its topics in `ros2 node list`,
//! `ros2 topic list` and `ros2 topic echo`.

use serde::{Deserialize, Serialize};
use zenoh::Wait as _;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::qos::CongestionControl;

use sandcell_ipc::msg::{CloudHeader, Heartbeat, JointState, Point, ServiceState, WrenchSample};

use crate::config::Ros2Config;

/// A standard message type: its name, its DDS name in keys, its type hash (RIHS01, the same in
/// Jazzy, Kilted and Lyrical).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageType {
    /// `pkg/msg/Name`.
    pub name: &'static str,
    /// `pkg::msg::dds_::Name_`.
    pub dds: &'static str,
    /// `RIHS01_…`.
    pub hash: &'static str,
}

/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: MessageType = MessageType {
    name: "sensor_msgs/msg/JointState",
    dds: "sensor_msgs::msg::dds_::JointState_",
    hash: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
};
/// `geometry_msgs/msg/WrenchStamped`.
pub const WRENCH_STAMPED: MessageType = MessageType {
    name: "geometry_msgs/msg/WrenchStamped",
    dds: "geometry_msgs::msg::dds_::WrenchStamped_",
    hash: "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77",
};
/// `sensor_msgs/msg/PointCloud2`.
pub const POINT_CLOUD2: MessageType = MessageType {
    name: "sensor_msgs/msg/PointCloud2",
    dds: "sensor_msgs::msg::dds_::PointCloud2_",
    hash: "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5",
};
/// `diagnostic_msgs/msg/DiagnosticArray`.
pub const DIAGNOSTIC_ARRAY: MessageType = MessageType {
    name: "diagnostic_msgs/msg/DiagnosticArray",
    dds: "diagnostic_msgs::msg::dds_::DiagnosticArray_",
    hash: "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
};

/// The joints' names in `JointState` (the cell's joint order: CELL.md's x, y, θ1, θ2).
pub const JOINT_NAMES: [&str; 4] = ["x", "y", "theta1", "theta2"];

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// A time from nanoseconds.
    pub fn from_ns(ns: u64) -> Self {
        Self { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
    }

    /// The time in nanoseconds (0 for a time before the epoch).
    pub fn ns(&self) -> u64 {
        u64::try_from(self.sec).map_or(0, |s| s * 1_000_000_000 + u64::from(self.nanosec))
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The sample's time: the cell time of the sample (as every sandcell stamp has it).
    pub stamp: Time,
    /// The frame.
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointStateMsg {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (m for x, y; rad for θ1, θ2).
    pub position: Vec<f64>,
    /// Velocities.
    pub velocity: Vec<f64>,
    /// Forces and torques.
    pub effort: Vec<f64>,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Vector3 {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
}

impl From<[f64; 3]> for Vector3 {
    fn from(v: [f64; 3]) -> Self {
        Self { x: v[0], y: v[1], z: v[2] }
    }
}

/// `geometry_msgs/msg/Wrench`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Wrench {
    /// N.
    pub force: Vector3,
    /// N·m.
    pub torque: Vector3,
}

/// `geometry_msgs/msg/WrenchStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WrenchStampedMsg {
    /// Stamp and frame.
    pub header: Header,
    /// The wrench.
    pub wrench: Wrench,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PointField {
    /// The field's name (x, y, z, intensity, …).
    pub name: String,
    /// Byte offset in a point.
    pub offset: u32,
    /// [`FLOAT32`] and the others of `sensor_msgs/msg/PointField`.
    pub datatype: u8,
    /// Elements.
    pub count: u32,
}

/// `PointField.datatype` of a 32-bit float.
pub const FLOAT32: u8 = 7;
/// `PointField.datatype` of a 64-bit float.
pub const FLOAT64: u8 = 8;

/// A `uint8[]` of CDR, written and read whole.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Bytes(pub Vec<u8>);

impl Serialize for Bytes {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_bytes(&self.0)
    }
}

impl<'de> Deserialize<'de> for Bytes {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Bytes;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a uint8[] sequence")
            }
            fn visit_bytes<E: serde::de::Error>(self, v: &[u8]) -> Result<Bytes, E> {
                Ok(Bytes(v.to_vec()))
            }
            fn visit_borrowed_bytes<E: serde::de::Error>(self, v: &'de [u8]) -> Result<Bytes, E> {
                Ok(Bytes(v.to_vec()))
            }
            fn visit_byte_buf<E: serde::de::Error>(self, v: Vec<u8>) -> Result<Bytes, E> {
                Ok(Bytes(v))
            }
        }
        deserializer.deserialize_bytes(Visit)
    }
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PointCloud2Msg {
    /// Stamp and frame.
    pub header: Header,
    /// Rows (1: unorganised).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The fields of a point.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: Bytes,
    /// No invalid points.
    pub is_dense: bool,
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// Key.
    pub key: String,
    /// Value.
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// 0 OK, 1 WARN, 2 ERROR, 3 STALE.
    pub level: u8,
    /// What is described.
    pub name: String,
    /// In words.
    pub message: String,
    /// The hardware, if any.
    pub hardware_id: String,
    /// Figures.
    pub values: Vec<KeyValue>,
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticArrayMsg {
    /// Stamp.
    pub header: Header,
    /// One status per thing described.
    pub status: Vec<DiagnosticStatus>,
}

/// The encapsulation header of little-endian plain CDR.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A message as the bytes of a ROS 2 sample: the encapsulation header, then the message in
/// little-endian CDR (aligned from after the header).
pub fn to_cdr<T: Serialize>(message: &T) -> Result<Vec<u8>, cdr_encoding::Error> {
    let mut bytes = CDR_LE.to_vec();
    cdr_encoding::to_writer::<_, byteorder::LittleEndian, _>(&mut bytes, message)?;
    Ok(bytes)
}

/// A ROS 2 sample's bytes as a message.
pub fn from_cdr<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    let (header, body) = bytes
        .split_at_checked(4)
        .ok_or_else(|| format!("{} bytes: shorter than the CDR header", bytes.len()))?;
    let result = match header {
        [0x00, 0x01, _, _] => cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body),
        [0x00, 0x00, _, _] => cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body),
        other => return Err(format!("encapsulation {other:02x?} is not plain CDR")),
    };
    result.map(|(message, _)| message).map_err(|e| e.to_string())
}

/// `/` in a name as rmw_zenoh's liveliness tokens write it.
fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// A ROS 2 name made of a cell's name: letters, digits and `_`.
pub fn ros_name(name: &str) -> String {
    let mut out: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '_' }).collect();
    if out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert(0, '_');
    }
    out
}

/// The publisher gid rmw_zenoh derives from an entity's token: XXH3-128, low half first.
pub fn gid(token: &str) -> [u8; 16] {
    let hash = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let mut gid = [0; 16];
    gid[..8].copy_from_slice(&(hash as u64).to_le_bytes());
    gid[8..].copy_from_slice(&((hash >> 64) as u64).to_le_bytes());
    gid
}

/// The attachment of a sample: sequence number, source time (ns since the epoch), gid.
pub fn attachment(seq: i64, source_time_ns: i64, gid: &[u8; 16]) -> [u8; 33] {
    let mut out = [0; 33];
    out[..8].copy_from_slice(&seq.to_le_bytes());
    out[8..16].copy_from_slice(&source_time_ns.to_le_bytes());
    out[16] = 16;
    out[17..].copy_from_slice(gid);
    out
}

/// A ROS 2 publisher: data key, liveliness token, gid, sequence.
struct Ros2Publisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    gid: [u8; 16],
    seq: i64,
}

impl std::fmt::Debug for Ros2Publisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ros2Publisher").field("key", &self.publisher.key_expr()).finish()
    }
}

impl Ros2Publisher {
    fn publish<T: Serialize>(&mut self, message: &T) -> anyhow::Result<()> {
        let bytes = to_cdr(message).map_err(|e| anyhow::anyhow!("CDR: {e}"))?;
        self.seq += 1;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as i64);
        self.publisher
            .put(bytes)
            .attachment(ZBytes::from(attachment(self.seq, now, &self.gid).to_vec()))
            .wait()
            .map_err(|e| anyhow::anyhow!("publishing on {}: {e}", self.publisher.key_expr()))
    }
}

/// rmw_zenoh's QoS of the mirror's publishers in a token: reliable, volatile, keep last 10.
const QOS: &str = "::,10:,:,:,,";

/// Where the mirror publishes: the node and its topics.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ros2Names {
    /// The domain id.
    pub domain_id: u32,
    /// The node's namespace (`/sandcell/<cell>`).
    pub namespace: String,
    /// The node's name.
    pub node: String,
}

impl Ros2Names {
    /// The names for a cell.
    pub fn new(config: &Ros2Config, cell: &str) -> Self {
        Self {
            domain_id: config.domain_id,
            namespace: config
                .namespace
                .clone()
                .unwrap_or_else(|| format!("/sandcell/{}", ros_name(cell))),
            node: "gateway".to_owned(),
        }
    }

    /// A topic's full name: absolute as given, relative in the node's namespace.
    pub fn topic(&self, topic: &str) -> String {
        match topic.strip_prefix('/') {
            Some(_) => topic.to_owned(),
            None if self.namespace == "/" => format!("/{topic}"),
            None => format!("{}/{topic}", self.namespace),
        }
    }

    /// The data key of a topic.
    pub fn data_key(&self, topic: &str, ty: &MessageType) -> String {
        let full = self.topic(topic);
        format!("{}/{}/{}/{}", self.domain_id, full.trim_matches('/'), ty.dds, ty.hash)
    }

    fn entity(&self, zid: &str, id: u32, kind: &str) -> String {
        format!(
            "@ros2_lv/{}/{zid}/0/{id}/{kind}/%/{}/{}",
            self.domain_id,
            mangle(&self.namespace),
            self.node
        )
    }

    /// The node's liveliness token.
    pub fn node_token(&self, zid: &str) -> String {
        self.entity(zid, 0, "NN")
    }

    /// A publisher's liveliness token.
    pub fn publisher_token(&self, zid: &str, id: u32, topic: &str, ty: &MessageType) -> String {
        self.endpoint_token(zid, id, "MP", topic, ty)
    }

    /// A subscriber's liveliness token.
    pub fn subscriber_token(&self, zid: &str, id: u32, topic: &str, ty: &MessageType) -> String {
        self.endpoint_token(zid, id, "MS", topic, ty)
    }

    fn endpoint_token(
        &self,
        zid: &str,
        id: u32,
        kind: &str,
        topic: &str,
        ty: &MessageType,
    ) -> String {
        format!(
            "{}/{}/{}/{}/{QOS}",
            self.entity(zid, id, kind),
            mangle(&self.topic(topic)),
            ty.dds,
            ty.hash
        )
    }
}

/// How often `/diagnostics` carries every service's newest status (ROS 2's convention: 1 Hz).
pub const DIAGNOSTICS_PERIOD: std::time::Duration = std::time::Duration::from_secs(1);

/// The mirror: the node's token and a publisher per topic.
#[derive(Debug)]
pub struct Ros2Mirror {
    _node: zenoh::liveliness::LivelinessToken,
    joint_states: Ros2Publisher,
    wrench: Ros2Publisher,
    diagnostics: Ros2Publisher,
    scan: Ros2Publisher,
    model_cloud: Ros2Publisher,
    statuses: std::collections::BTreeMap<String, (DiagnosticStatus, u64)>,
    diagnostics_due: std::time::Instant,
}

/// The mirror's topics.
pub const TOPICS: [(&str, MessageType); 5] = [
    ("joint_states", JOINT_STATE),
    ("wrench", WRENCH_STAMPED),
    ("/diagnostics", DIAGNOSTIC_ARRAY),
    ("scan", POINT_CLOUD2),
    ("model_cloud", POINT_CLOUD2),
];

impl Ros2Mirror {
    /// Declares the node and its publishers.
    pub fn new(session: &zenoh::Session, config: &Ros2Config, cell: &str) -> anyhow::Result<Self> {
        let names = Ros2Names::new(config, cell);
        let zid = session.zid().to_string();
        let token = |key: String| {
            session
                .liveliness()
                .declare_token(key.clone())
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring the ROS 2 token {key}: {e}"))
        };
        let node = token(names.node_token(&zid))?;
        let mut publishers = Vec::new();
        for (id, (topic, ty)) in (1..).zip(TOPICS) {
            let key = names.data_key(topic, &ty);
            let publisher = session
                .declare_publisher(key.clone())
                .encoding(Encoding::from("application/cdr"))
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(|e| anyhow::anyhow!("declaring the ROS 2 publisher {key}: {e}"))?;
            let token_key = names.publisher_token(&zid, id, topic, &ty);
            publishers.push(Ros2Publisher {
                publisher,
                gid: gid(&token_key),
                _token: token(token_key)?,
                seq: 0,
            });
        }
        tracing::info!(namespace = names.namespace, domain_id = names.domain_id, "ROS 2 mirror");
        let mut publishers = publishers.into_iter();
        let mut next = || publishers.next().ok_or_else(|| anyhow::anyhow!("a ROS 2 topic short"));
        Ok(Self {
            _node: node,
            joint_states: next()?,
            wrench: next()?,
            diagnostics: next()?,
            scan: next()?,
            model_cloud: next()?,
            statuses: std::collections::BTreeMap::new(),
            diagnostics_due: std::time::Instant::now(),
        })
    }

    /// A joint state as `sensor_msgs/JointState`.
    pub fn joint_state(&mut self, j: &JointState) -> anyhow::Result<()> {
        self.joint_states.publish(&joint_state_msg(j))
    }

    /// A wrench as `geometry_msgs/WrenchStamped`.
    pub fn wrench(&mut self, w: &WrenchSample) -> anyhow::Result<()> {
        self.wrench.publish(&wrench_msg(w))
    }

    /// A service's heartbeat: its status in the next `/diagnostics`.
    pub fn heartbeat(&mut self, beat: &Heartbeat) {
        let status = diagnostic_status(beat);
        self.statuses.insert(status.name.clone(), (status, beat.stamp.cell_time_ns));
    }

    /// Every service's newest status as one `diagnostic_msgs/DiagnosticArray`, once a
    /// [`DIAGNOSTICS_PERIOD`]; a service whose heartbeats stopped is dropped from it.
    pub fn diagnostics_if_due(&mut self) -> anyhow::Result<()> {
        let now = std::time::Instant::now();
        if now < self.diagnostics_due || self.statuses.is_empty() {
            return Ok(());
        }
        self.diagnostics_due = now + DIAGNOSTICS_PERIOD;
        let stamp = self.statuses.values().map(|(_, t)| *t).max().unwrap_or(0);
        let message = DiagnosticArrayMsg {
            header: Header { stamp: Time::from_ns(stamp), frame_id: String::new() },
            status: self.statuses.values().map(|(s, _)| s.clone()).collect(),
        };
        self.statuses.clear();
        self.diagnostics.publish(&message)
    }

    /// A cloud as `sensor_msgs/PointCloud2` (a capture on `scan`, the model's on
    /// `model_cloud`).
    pub fn cloud(
        &mut self,
        header: &CloudHeader,
        points: &[Point],
        merged: bool,
    ) -> anyhow::Result<()> {
        let message = point_cloud_msg(header, points);
        if merged { self.model_cloud.publish(&message) } else { self.scan.publish(&message) }
    }
}

/// A joint state as ROS 2 has it.
pub fn joint_state_msg(j: &JointState) -> JointStateMsg {
    JointStateMsg {
        header: Header { stamp: Time::from_ns(j.stamp.cell_time_ns), frame_id: String::new() },
        name: JOINT_NAMES.iter().map(|&n| n.to_owned()).collect(),
        position: j.q.to_vec(),
        velocity: j.qd.to_vec(),
        effort: j.tau.to_vec(),
    }
}

/// A wrench as ROS 2 has it, in the sensor's frame.
pub fn wrench_msg(w: &WrenchSample) -> WrenchStampedMsg {
    WrenchStampedMsg {
        header: Header { stamp: Time::from_ns(w.stamp.cell_time_ns), frame_id: "ft_sensor".into() },
        wrench: Wrench { force: w.force.into(), torque: w.torque.into() },
    }
}

/// A heartbeat as a diagnostic status.
pub fn diagnostic_status(beat: &Heartbeat) -> DiagnosticStatus {
    let state = beat.state();
    let level = match state {
        Some(ServiceState::Ready | ServiceState::Busy) => 0,
        Some(ServiceState::Starting | ServiceState::Stopping) => 1,
        // Degraded: it runs but says something is wrong (its fault text is the message).
        Some(ServiceState::Degraded) | None => 2,
    };
    let value = |key: &str, value: String| KeyValue { key: key.to_owned(), value };
    DiagnosticStatus {
        level,
        name: format!("sandcell/{}", beat.service.as_str()),
        message: match beat.fault.as_str() {
            "" => state.map_or("unknown state", ServiceState::name).to_owned(),
            fault => fault.to_owned(),
        },
        hardware_id: String::new(),
        values: vec![
            value("pid", beat.pid.to_string()),
            value("ticks", beat.ticks.to_string()),
            value("deadline_misses", beat.deadline_misses.to_string()),
            value("max_tick_ns", beat.max_tick_ns.to_string()),
            value("mean_tick_ns", beat.mean_tick_ns.to_string()),
        ],
    }
}

/// The fields of a cloud's point: x y z intensity, f32.
fn cloud_fields() -> Vec<PointField> {
    ["x", "y", "z", "intensity"]
        .iter()
        .zip((0..).step_by(4))
        .map(|(&name, offset)| PointField {
            name: name.into(),
            offset,
            datatype: FLOAT32,
            count: 1,
        })
        .collect()
}

/// A cloud as ROS 2 has it, in the frame its header names.
pub fn point_cloud_msg(header: &CloudHeader, points: &[Point]) -> PointCloud2Msg {
    let mut data = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in [p.x, p.y, p.z, p.intensity] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    let frame = header.frame().map_or("world", |f| f.name());
    PointCloud2Msg {
        header: Header { stamp: Time::from_ns(header.stamp.cell_time_ns), frame_id: frame.into() },
        height: 1,
        width: points.len() as u32,
        fields: cloud_fields(),
        is_bigendian: false,
        point_step: 16,
        row_step: (points.len() * 16) as u32,
        data: Bytes(data),
        is_dense: true,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_and_tokens_follow_rmw_zenoh() {
        let names = Ros2Names::new(&Ros2Config::default(), "cell-a");
        assert_eq!(names.namespace, "/sandcell/cell_a");
        assert_eq!(
            names.data_key("joint_states", &JOINT_STATE),
            "0/sandcell/cell_a/joint_states/sensor_msgs::msg::dds_::JointState_/\
             RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
        );
        assert!(names.data_key("/diagnostics", &DIAGNOSTIC_ARRAY).starts_with("0/diagnostics/"));
        assert_eq!(names.node_token("aa"), "@ros2_lv/0/aa/0/0/NN/%/%sandcell%cell_a/gateway");
        let token = names.publisher_token("aa", 2, "wrench", &WRENCH_STAMPED);
        assert_eq!(token.split('/').count(), 13, "{token}");
        assert!(token.contains("/MP/%/%sandcell%cell_a/gateway/%sandcell%cell_a%wrench/"));
    }

    #[test]
    fn the_gid_is_xxh3_128_of_the_token_low_half_first() {
        // rmw_zenoh's design document's talker, and its gid.
        let token = "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/\
                     std_msgs::msg::dds_::String_/\
                     RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/\
                     ::,7:,:,:,,";
        let hex: String = gid(token).iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, "ac170f31eadcd9ff0cd86d7a17907d1c");
        let a = attachment(1, 1_700_000_000_123_456_789, &gid(token));
        assert_eq!(&a[..8], &1i64.to_le_bytes());
        assert_eq!(a[16], 16);
    }

    #[test]
    fn messages_round_trip_through_cdr_with_the_header_first() {
        let js = JointStateMsg {
            header: Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "base".into() },
            name: vec!["j1".into(), "j2".into()],
            position: vec![1.0, 2.0],
            velocity: vec![],
            effort: vec![],
        };
        let bytes = to_cdr(&js).unwrap();
        // Header, stamp, frame "base\0" (len 5), then the names' count at offset 16 of the body.
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&bytes[4..12], &[1, 0, 0, 0, 2, 0, 0, 0]);
        assert_eq!(&bytes[12..21], &[5, 0, 0, 0, b'b', b'a', b's', b'e', 0]);
        assert_eq!(from_cdr::<JointStateMsg>(&bytes).unwrap(), js);
        let cloud = PointCloud2Msg {
            data: Bytes(vec![1, 2, 3]),
            fields: cloud_fields(),
            ..Default::default()
        };
        assert_eq!(from_cdr::<PointCloud2Msg>(&to_cdr(&cloud).unwrap()).unwrap(), cloud);
        assert!(from_cdr::<JointStateMsg>(&[0, 1]).unwrap_err().contains("shorter"));
    }
}
