//! `sandcell service scanner-ros2 --config FILE`: the scanner's services (`scanner/command`,
//! `scanner/cloud`) answered from a ROS 2 `sensor_msgs/PointCloud2` topic, so that any scanner
//! with a ROS 2 driver (on rmw_zenoh) feeds the cell. A capture is the first cloud that arrives
//! once the settle time after its request has passed (the robot has stopped shaking and the
//! scanner has exposed a frame taken at the view).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    CloudFrame, CloudHeader, MAX_CLOUD_POINTS, Point, ReplyCode, ReplyStatus, ScannerReply,
    ScannerRequest, ServiceState,
};
use sandcell_ipc::port::Request;
use sandcell_ipc::runtime::{Runtime, RuntimeOptions, mono_now_ns};
use sandcell_ipc::services::{JOINT_STATE, SCANNER_CLOUD, SCANNER_COMMAND};
use serde::Deserialize;
use zenoh::Wait as _;

use crate::config::Mode;
use crate::ros2::{FLOAT32, FLOAT64, POINT_CLOUD2, PointCloud2Msg, Ros2Names, from_cdr};
use crate::session;

/// The settings of `[devices.scanner.ros2]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct Ros2ScannerConfig {
    /// The scanner driver's `PointCloud2` topic (absolute, e.g. `/scanner/points`).
    pub topic: String,
    /// The ROS 2 domain id.
    #[serde(default)]
    pub domain_id: u32,
    /// The Zenoh session's mode: rmw_zenoh's nodes are peers of the router on their host.
    #[serde(default)]
    pub mode: Mode,
    /// Endpoints to connect to (default: rmw_zenoh's router on this host).
    #[serde(default = "default_connect")]
    pub connect: Vec<String>,
    /// Time from the capture request to the first cloud taken, ms.
    #[serde(default = "default_settle_ms")]
    pub settle_ms: u64,
    /// A capture with no cloud this long after its settle time fails, ms.
    #[serde(default = "default_timeout_ms")]
    pub timeout_ms: u64,
    /// The cloud's frame in the cell's world frame: translation, m.
    #[serde(default)]
    pub translation: [f64; 3],
    /// The cloud's frame in the cell's world frame: roll, pitch, yaw, rad.
    #[serde(default)]
    pub rotation_rpy: [f64; 3],
}

fn default_connect() -> Vec<String> {
    vec!["tcp/localhost:7447".to_owned()]
}
fn default_settle_ms() -> u64 {
    200
}
fn default_timeout_ms() -> u64 {
    5000
}

impl Ros2ScannerConfig {
    /// Parses and checks the settings; `key` names them in errors.
    pub fn parse(text: &str, key: &str) -> Result<Self, String> {
        let config: Self = toml::from_str(text).map_err(|e| format!("{key}: {e}"))?;
        if !config.topic.starts_with('/') || config.topic.ends_with('/') || config.topic.len() < 2 {
            return Err(format!(
                "{key}.topic = {:?}: give the driver's topic by its absolute name, e.g. /scanner/points",
                config.topic
            ));
        }
        if config.connect.is_empty() && config.mode == Mode::Client {
            return Err(format!("{key}.connect: a client needs an endpoint to connect to"));
        }
        if config.timeout_ms == 0 {
            return Err(format!("{key}.timeout-ms: give at least 1"));
        }
        if config.domain_id > 232 {
            return Err(format!("{key}.domain-id = {}: ROS 2 takes 0 … 232", config.domain_id));
        }
        Ok(config)
    }

    /// Reads the settings from a file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The cloud's frame in the world frame.
    pub fn world_from_cloud(&self) -> Isometry3<f64> {
        let [r, p, y] = self.rotation_rpy;
        Isometry3::from_parts(
            Translation3::from(self.translation),
            UnitQuaternion::from_euler_angles(r, p, y),
        )
    }
}

/// Arguments of `sandcell service scanner-ros2`.
#[derive(Debug, Args, Clone)]
pub struct ScannerRos2Args {
    /// The `[devices.scanner.ros2]` settings, as the supervisor writes them.
    #[arg(long)]
    pub config: PathBuf,
}

/// A cloud as it arrived.
#[derive(Debug)]
struct Arrived {
    at: Instant,
    bytes: Vec<u8>,
}

/// A capture request waiting for its cloud.
struct Waiting {
    request: Request<ScannerRequest, ScannerReply>,
    take_after: Instant,
    give_up: Instant,
}

/// A `PointCloud2`'s points (fields x, y, z and, if present, intensity; f32 or f64, either
/// byte order), invalid points left out, in the world frame.
pub fn points_of(
    cloud: &PointCloud2Msg,
    world_from_cloud: &Isometry3<f64>,
) -> Result<Vec<Point>, String> {
    let field = |name: &str| cloud.fields.iter().find(|f| f.name == name);
    let read = |f: &crate::ros2::PointField| -> Result<(usize, u8), String> {
        match f.datatype {
            FLOAT32 | FLOAT64 => Ok((f.offset as usize, f.datatype)),
            other => Err(format!(
                "field {} has datatype {other}: x, y, z and intensity must be float32 or float64",
                f.name
            )),
        }
    };
    let mut xyz = Vec::new();
    for name in ["x", "y", "z"] {
        let f = field(name).ok_or_else(|| format!("the cloud has no field {name:?}"))?;
        xyz.push(read(f)?);
    }
    let intensity = field("intensity").map(read).transpose()?;
    let step = cloud.point_step as usize;
    let count = cloud.width as usize * cloud.height as usize;
    let rows = cloud.row_step as usize;
    let widest = xyz
        .iter()
        .chain(&intensity)
        .map(|(o, t)| o + if *t == FLOAT64 { 8 } else { 4 })
        .max()
        .unwrap_or(0);
    if step < widest
        || cloud.data.0.len() < rows * cloud.height as usize
        || rows < step * cloud.width as usize
    {
        return Err(format!(
            "{} bytes of data for {}×{} points of {} bytes (rows of {}): the cloud is malformed",
            cloud.data.0.len(),
            cloud.width,
            cloud.height,
            cloud.point_step,
            cloud.row_step
        ));
    }
    let value = |bytes: &[u8], (offset, ty): (usize, u8)| -> f64 {
        if ty == FLOAT64 {
            let b: [u8; 8] = bytes[offset..offset + 8].try_into().unwrap_or_default();
            if cloud.is_bigendian { f64::from_be_bytes(b) } else { f64::from_le_bytes(b) }
        } else {
            let b: [u8; 4] = bytes[offset..offset + 4].try_into().unwrap_or_default();
            f64::from(if cloud.is_bigendian {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            })
        }
    };
    let mut points = Vec::with_capacity(count.min(MAX_CLOUD_POINTS));
    for row in 0..cloud.height as usize {
        for column in 0..cloud.width as usize {
            let start = row * rows + column * step;
            let bytes = &cloud.data.0[start..start + step];
            let p = Point3::new(value(bytes, xyz[0]), value(bytes, xyz[1]), value(bytes, xyz[2]));
            if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) {
                continue;
            }
            let w = world_from_cloud * p;
            let i = intensity.map_or(0.5, |f| value(bytes, f)) as f32;
            points.push(Point { x: w.x as f32, y: w.y as f32, z: w.z as f32, intensity: i });
        }
    }
    if points.len() > MAX_CLOUD_POINTS {
        return Err(format!(
            "{} valid points: a capture holds at most {MAX_CLOUD_POINTS}; lower the driver's resolution",
            points.len()
        ));
    }
    Ok(points)
}

/// Serves captures from the topic until SIGTERM/SIGINT.
pub fn run(args: ScannerRos2Args) -> anyhow::Result<()> {
    let config = Ros2ScannerConfig::load(&args.config).map_err(anyhow::Error::msg)?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new("scanner-ros2", domain))?;
    let server = SCANNER_COMMAND.server(&rt.node)?;
    let mut clouds = SCANNER_CLOUD.sender(&rt.node)?;
    let joint_state = JOINT_STATE.receiver(&rt.node, 1)?;
    let what = format!("{} connecting to [{}]", config.mode.name(), config.connect.join(", "));
    let zenoh = session::open(session::plain_config(config.mode, &config.connect, &[])?, &what)?;
    // Any type hash: a driver of another ROS 2 release is heard as well.
    let names = Ros2Names {
        domain_id: config.domain_id,
        namespace: "/".into(),
        node: "sandcell_scanner".into(),
    };
    let data_key =
        format!("{}/{}/{}/*", config.domain_id, config.topic.trim_matches('/'), POINT_CLOUD2.dds);
    let (tx, arrivals) = crossbeam_channel::bounded::<Arrived>(4);
    let _subscriber = zenoh
        .declare_subscriber(data_key.clone())
        .callback(move |sample| {
            // The newest clouds are kept; a full queue drops this one (the next one comes).
            let _ = tx.try_send(Arrived {
                at: Instant::now(),
                bytes: sample.payload().to_bytes().into_owned(),
            });
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribing to {data_key}: {e}"))?;
    // The ROS 2 graph sees a subscriber (and a buffer-aware publisher sends on the plain key).
    let zid = zenoh.zid().to_string();
    let tokens =
        [names.node_token(&zid), names.subscriber_token(&zid, 1, &config.topic, &POINT_CLOUD2)];
    let _tokens = tokens
        .iter()
        .map(|t| zenoh.liveliness().declare_token(t.clone()).wait())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("declaring the ROS 2 tokens: {e}"))?;
    tracing::info!(topic = config.topic, key = data_key, "taking captures from ROS 2");
    let world_from_cloud = config.world_from_cloud();
    let origin = sandcell_cell::CellGeometry::default().scanner.position;
    let settle = Duration::from_millis(config.settle_ms);
    let timeout = Duration::from_millis(config.timeout_ms);
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(mono_now_ns())?;
    let mut waiting: Vec<Waiting> = Vec::new();
    let mut recent: Vec<Arrived> = Vec::new();
    let mut captures = 0u64;
    let mut live_state = None;
    while !rt.shutdown_requested() {
        server.wait(Duration::from_millis(10))?;
        clouds.connect_new_receivers()?;
        if let Some(state) = joint_state.latest()? {
            live_state = Some(state);
        }
        while let Some(request) = server.receive()? {
            let asked = *request.payload();
            if let Err(message) = asked.capture_purpose() {
                let reply = ScannerReply {
                    request_id: asked.request_id,
                    status: ReplyStatus::error(ReplyCode::InvalidRequest, &message),
                    ..ScannerReply::default()
                };
                server.reply(&request, reply)?;
                continue;
            }
            let now = Instant::now();
            waiting.push(Waiting {
                request,
                take_after: now + settle,
                give_up: now + settle + timeout,
            });
        }
        recent.extend(arrivals.try_iter());
        // Only clouds that a waiting capture could still take are kept.
        let oldest = waiting.iter().map(|w| w.take_after).min();
        recent.retain(|a| oldest.is_some_and(|o| a.at >= o));
        let mut still = Vec::new();
        for wait in waiting {
            let asked = *wait.request.payload();
            let mut reply =
                ScannerReply { request_id: asked.request_id, ..ScannerReply::default() };
            let taken = recent.iter().find(|a| a.at >= wait.take_after);
            match taken {
                None if Instant::now() < wait.give_up => {
                    still.push(wait);
                    continue;
                }
                None => {
                    let message = format!(
                        "no PointCloud2 on {} within {timeout:?} after the settle time: is the \
                         scanner's ROS 2 driver publishing (`ros2 topic hz {}`), on domain {} and \
                         reachable at [{}]?",
                        config.topic,
                        config.topic,
                        config.domain_id,
                        config.connect.join(", ")
                    );
                    tracing::warn!(%message, "capture failed");
                    reply.status = ReplyStatus::error(ReplyCode::Failed, &message);
                }
                Some(arrived) => {
                    let points = from_cdr::<PointCloud2Msg>(&arrived.bytes)
                        .map_err(|e| {
                            format!("the PointCloud2 on {} does not decode: {e}", config.topic)
                        })
                        .and_then(|cloud| points_of(&cloud, &world_from_cloud));
                    match points {
                        Err(message) => {
                            tracing::warn!(%message, "capture failed");
                            reply.status = ReplyStatus::error(ReplyCode::Failed, &message);
                        }
                        Ok(points) => {
                            captures += 1;
                            let mut header = CloudHeader {
                                cloud_id: captures,
                                scan_set_id: asked.scan_set_id,
                                request_id: asked.request_id,
                                q_at_capture: live_state.map_or([0.0; 4], |s| s.q),
                                scanner_origin: origin,
                                view_index: asked.view_index,
                                view_count: asked.view_count,
                                purpose: asked.purpose,
                                frame: CloudFrame::World.code(),
                                face_id: asked.face_id,
                                ..CloudHeader::default()
                            };
                            header.stamp.cell_time_ns =
                                live_state.map_or_else(mono_now_ns, |s| s.stamp.cell_time_ns);
                            match clouds.send_from_slice(header, &points) {
                                Ok(_) => {
                                    reply.cloud_id = captures;
                                    reply.point_count = points.len() as u64;
                                    reply.status = ReplyStatus::ok();
                                    tracing::info!(
                                        cloud = captures,
                                        points = points.len(),
                                        "captured"
                                    );
                                }
                                Err(e) => {
                                    reply.status =
                                        ReplyStatus::error(ReplyCode::Failed, &e.to_string())
                                }
                            }
                        }
                    }
                }
            }
            server.reply(&wait.request, reply)?;
        }
        waiting = still;
        rt.heartbeat.beat_if_due(mono_now_ns())?;
    }
    rt.stop();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros2::{Bytes, PointField};

    fn cloud(points: &[[f32; 4]]) -> PointCloud2Msg {
        let mut data = Vec::new();
        for p in points {
            for v in p {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        PointCloud2Msg {
            height: 1,
            width: points.len() as u32,
            fields: ["x", "y", "z", "intensity"]
                .iter()
                .zip([0, 4, 8, 12])
                .map(|(n, o)| PointField {
                    name: (*n).into(),
                    offset: o,
                    datatype: FLOAT32,
                    count: 1,
                })
                .collect(),
            point_step: 16,
            row_step: 16 * points.len() as u32,
            data: Bytes(data),
            ..Default::default()
        }
    }

    #[test]
    fn points_are_taken_into_the_world_frame_and_invalid_ones_left_out() {
        let msg = cloud(&[[1.0, 0.0, 0.0, 0.2], [f32::NAN, 0.0, 0.0, 1.0]]);
        let config = Ros2ScannerConfig::parse(
            "topic = \"/points\"\ntranslation = [0.0, 0.0, 1.0]\nrotation-rpy = [0.0, 0.0, 1.5707963267948966]\n",
            "devices.scanner.ros2",
        )
        .unwrap();
        let points = points_of(&msg, &config.world_from_cloud()).unwrap();
        assert_eq!(points.len(), 1);
        assert!(
            points[0].x.abs() < 1e-6
                && (points[0].y - 1.0).abs() < 1e-6
                && (points[0].z - 1.0).abs() < 1e-6
        );
        assert_eq!(points[0].intensity, 0.2);
    }

    #[test]
    fn a_malformed_cloud_and_bad_settings_are_named() {
        let mut msg = cloud(&[[1.0, 2.0, 3.0, 0.0]]);
        msg.data.0.truncate(8);
        assert!(points_of(&msg, &Isometry3::identity()).unwrap_err().contains("malformed"));
        msg.fields.retain(|f| f.name != "z");
        assert!(points_of(&msg, &Isometry3::identity()).unwrap_err().contains("\"z\""));
        let error =
            Ros2ScannerConfig::parse("topic = \"points\"\n", "devices.scanner.ros2").unwrap_err();
        assert!(error.contains("devices.scanner.ros2.topic"), "{error}");
        assert!(Ros2ScannerConfig::parse("", "k").unwrap_err().contains("topic"));
    }
}
