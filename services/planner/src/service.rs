//! The planner process: keeps the newest object models, plans a job on request (face order and
//! poses; the faces it cannot sand listed in the reply with the reason), and publishes the
//! trajectory segments the supervisor asks for (refused, with the reason, for a face left out).

use core::time::Duration;
use std::path::PathBuf;

use clap::Args;
use nalgebra::{Point3, Vector3};
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    ContactSetpoint, FeedPoint, MAX_FACES, MAX_FEED_POINTS, MAX_WAYPOINTS, ObjectModel, PlannerOp,
    PlannerReply, PlannerRequest, ReplyCode, ReplyStatus, ServiceState, TrajectoryHeader,
    UnreachableCode, Waypoint,
};
use sandcell_ipc::port::SliceSender;
use sandcell_ipc::runtime::{Runtime, RuntimeOptions};
use sandcell_ipc::services::{OBJECT_MODEL, PLANNER_COMMAND, TRAJECTORY};

use crate::config::{ContactConfig, PlannerConfig};
use crate::job::{
    JobFace, JobPlan, PlanError, Segment, SegmentKind, dock_segment, job_face, scan_view_segment,
};
use crate::reach::Unreachable;

const _: () = assert!(crate::config::MAX_FEED_POINTS == MAX_FEED_POINTS);

/// Arguments of `sandcell service planner`.
#[derive(Debug, Args, Clone)]
pub struct PlannerArgs {
    /// The planner's configuration file (defaults for every key not given).
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Why a request is refused: the reply code and a message for a person.
struct Refusal(ReplyCode, String);

/// Models kept for requests (the newest last).
const KEPT_MODELS: usize = 4;

/// The plan in force.
struct Current {
    plan_id: u64,
    model_id: u64,
    plan: JobPlan,
}

/// Runs the planner until SIGTERM/SIGINT.
pub fn run(args: PlannerArgs) -> anyhow::Result<()> {
    let config = match &args.config {
        Some(path) => PlannerConfig::load(path)?,
        None => PlannerConfig::default(),
    };
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new("planner", domain))?;
    let models = OBJECT_MODEL.receiver(&rt.node, KEPT_MODELS)?;
    let server = PLANNER_COMMAND.server(&rt.node)?;
    let mut trajectories = TRAJECTORY.sender(&rt.node)?;
    let mut kept: Vec<ObjectModel> = Vec::new();
    let mut current: Option<Current> = None;
    // Ids of this planner's life, apart from any earlier planner's: the controller keeps the
    // segments it received and copies new ones on a thread of its own, so a restarted planner
    // counting from 1 again could have the controller run an old segment of the same id.
    let first_id = first_id();
    let (mut next_plan_id, mut next_segment_id) = (first_id, first_id);
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(rt.clock.now_ns())?;
    while !rt.shutdown_requested() {
        // Requests first, then the samples they name: a sample is published before the reply
        // that lets the supervisor ask about it, so it is queued by the time its request is.
        let mut requests = Vec::new();
        while let Some(request) = server.receive()? {
            requests.push(request);
        }
        while let Some(sample) = models.receive()? {
            let model = *sample.payload();
            rt.clock.observe(model.stamp.cell_time_ns);
            kept.retain(|m| m.model_id != model.model_id);
            kept.push(model);
            if kept.len() > KEPT_MODELS {
                kept.remove(0);
            }
            tracing::info!(model = model.model_id, faces = model.face_count, "model received");
        }
        for request in requests {
            let asked = *request.payload();
            let mut reply =
                PlannerReply { request_id: asked.request_id, ..PlannerReply::default() };
            rt.heartbeat.set_state(ServiceState::Busy);
            rt.heartbeat.beat(rt.clock.now_ns())?;
            let outcome = match PlannerOp::from_code(asked.op) {
                Some(PlannerOp::Plan) => plan(&config, &kept, &asked, next_plan_id).map(|c| {
                    next_plan_id += 1;
                    describe(&c, &mut reply);
                    current = Some(c);
                }),
                Some(PlannerOp::Segments) => with_plan(&current, &asked).and_then(|c| {
                    let face = face_id(&asked)?;
                    let segments = c.plan.sanding_segments(&asked.q_start, face).map_err(failed)?;
                    publish(
                        &mut trajectories,
                        c.plan_id,
                        &c.plan.config().contact,
                        &segments,
                        &mut next_segment_id,
                        &mut reply,
                    )
                }),
                Some(PlannerOp::ToScanStation) => with_plan(&current, &asked).and_then(|c| {
                    let face = u32::try_from(asked.face_id).ok();
                    let segment = c.plan.to_scan_station(&asked.q_start, face).map_err(failed)?;
                    publish(
                        &mut trajectories,
                        c.plan_id,
                        &c.plan.config().contact,
                        &[segment],
                        &mut next_segment_id,
                        &mut reply,
                    )
                }),
                // Moves made before any model: to a scan view, to the dock.
                Some(op @ (PlannerOp::ScanView | PlannerOp::Dock)) => {
                    let segment = if op == PlannerOp::Dock {
                        dock_segment(&config, &asked.q_start).map_err(failed)
                    } else {
                        usize::try_from(asked.face_id)
                            .map_err(|_| {
                                Refusal(
                                    ReplyCode::InvalidRequest,
                                    format!(
                                        "scan view {} does not exist: views are 0-based",
                                        asked.face_id
                                    ),
                                )
                            })
                            .and_then(|view| {
                                scan_view_segment(&config, &asked.q_start, view).map_err(failed)
                            })
                    };
                    segment.and_then(|segment| {
                        let plan_id = current.as_ref().map_or(0, |c| c.plan_id);
                        publish(
                            &mut trajectories,
                            plan_id,
                            &config.contact,
                            &[segment],
                            &mut next_segment_id,
                            &mut reply,
                        )
                    })
                }
                Some(PlannerOp::Reset) => {
                    current = None;
                    Ok(())
                }
                None => Err(Refusal(
                    ReplyCode::InvalidRequest,
                    format!("unknown planner operation code {}", asked.op),
                )),
            };
            rt.heartbeat.set_state(ServiceState::Ready);
            reply.status = match outcome {
                Ok(()) => ReplyStatus::ok(),
                Err(Refusal(code, message)) => {
                    tracing::warn!(request = asked.request_id, error = %message, "request refused");
                    ReplyStatus::error(code, &message)
                }
            };
            if let Some(c) = &current {
                reply.plan_id = c.plan_id;
            }
            server.reply(&request, reply)?;
        }
        rt.heartbeat.record_tick(0, 0);
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        server.wait(Duration::from_millis(20))?;
    }
    rt.stop();
    Ok(())
}

fn failed(error: PlanError) -> Refusal {
    let code = match error {
        PlanError::UnknownFace(_) | PlanError::Unreachable(_) => ReplyCode::InvalidRequest,
        _ => ReplyCode::Failed,
    };
    Refusal(code, error.to_string())
}

fn face_id(asked: &PlannerRequest) -> Result<u32, Refusal> {
    u32::try_from(asked.face_id).map_err(|_| {
        Refusal(
            ReplyCode::InvalidRequest,
            format!("segments need a face id, not {}", asked.face_id),
        )
    })
}

fn with_plan<'a>(
    current: &'a Option<Current>,
    asked: &PlannerRequest,
) -> Result<&'a Current, Refusal> {
    match current {
        Some(c) if asked.model_id == 0 || asked.model_id == c.model_id => Ok(c),
        Some(c) => Err(Refusal(
            ReplyCode::OutOfOrder,
            format!(
                "the plan in force is for model {}, not {}: plan model {} first",
                c.model_id, asked.model_id, asked.model_id
            ),
        )),
        None => Err(Refusal(
            ReplyCode::OutOfOrder,
            "there is no plan: send plan with a model first".to_owned(),
        )),
    }
}

/// The job faces and hull points of a model from the wire.
pub fn job_input(model: &ObjectModel) -> (Vec<Point3<f64>>, Vec<JobFace>) {
    let hull =
        model.faces().iter().flat_map(|f| f.polygon().iter().map(|v| Point3::from(*v))).collect();
    let faces = model
        .faces()
        .iter()
        .filter(|f| f.sandable != 0)
        .map(|f| {
            let n = Vector3::from(f.normal);
            job_face(
                f.face_id,
                format!("face {} (normal {:.2}, {:.2}, {:.2})", f.face_id, n.x, n.y, n.z),
                n,
                Point3::from(f.centroid),
            )
        })
        .collect();
    (hull, faces)
}

fn plan(
    config: &PlannerConfig,
    kept: &[ObjectModel],
    asked: &PlannerRequest,
    plan_id: u64,
) -> Result<Current, Refusal> {
    let Some(model) =
        kept.iter().rev().find(|m| asked.model_id == 0 || m.model_id == asked.model_id)
    else {
        let ids: Vec<u64> = kept.iter().map(|m| m.model_id).collect();
        return Err(Refusal(
            ReplyCode::OutOfOrder,
            format!(
                "model {} has not been received (have {ids:?}): build it first",
                asked.model_id
            ),
        ));
    };
    let (hull, faces) = job_input(model);
    let started = std::time::Instant::now();
    let plan = JobPlan::new(config, &hull, faces, &asked.q_start).map_err(failed)?;
    let report = plan.order();
    for face in plan.unreachable() {
        tracing::warn!(plan = plan_id, face = face.face_id, reason = %face.reason, "face left out");
    }
    tracing::info!(
        plan = plan_id,
        model = model.model_id,
        faces = report.order.len(),
        unreachable = plan.unreachable().len(),
        cost = report.cost,
        ga_cost = report.genetic_cost,
        optimum = report.optimum_cost,
        ga_gap_percent = report.genetic_gap().map(|g| g * 100.0),
        ms = started.elapsed().as_secs_f64() * 1e3,
        "job planned"
    );
    Ok(Current { plan_id, model_id: model.model_id, plan })
}

fn describe(current: &Current, reply: &mut PlannerReply) {
    let report = current.plan.order();
    let faces = current.plan.faces();
    reply.order_cost = report.cost;
    reply.face_count = report.order.len().min(MAX_FACES) as u32;
    for (slot, &i) in reply.order.iter_mut().zip(&report.order) {
        *slot = faces[i].face_id;
    }
    for face in current.plan.unreachable() {
        reply.push_unreachable(face.face_id, wire_code(&face.reason), &face.reason.to_string());
    }
}

/// The wire code of a reason.
fn wire_code(reason: &Unreachable) -> UnreachableCode {
    match reason {
        Unreachable::JointLimit { .. } => UnreachableCode::JointLimit,
        Unreachable::BeyondReach { .. } => UnreachableCode::BeyondReach,
        Unreachable::Collision { .. } => UnreachableCode::Collision,
        Unreachable::NoPath { .. } => UnreachableCode::NoPath,
    }
}

fn publish(
    sender: &mut SliceSender<TrajectoryHeader, Waypoint>,
    plan_id: u64,
    contact: &ContactConfig,
    segments: &[Segment],
    next_segment_id: &mut u64,
    reply: &mut PlannerReply,
) -> Result<(), Refusal> {
    if let Some(long) = segments.iter().find(|s| s.samples.len() > MAX_WAYPOINTS) {
        return Err(Refusal(
            ReplyCode::Failed,
            format!(
                "a {:?} segment of {} waypoints exceeds the {MAX_WAYPOINTS} a segment carries",
                long.kind,
                long.samples.len()
            ),
        ));
    }
    reply.first_segment_id = *next_segment_id;
    for segment in segments {
        let header = header(plan_id, contact, segment, *next_segment_id);
        let samples = &segment.samples;
        sender
            .send_from_fn(header, samples.len(), |i| {
                let s = samples[i];
                Waypoint { t_s: s.t_s, q: s.q, qd: s.qd, qdd: s.qdd }
            })
            .map_err(|e| Refusal(ReplyCode::Failed, format!("publishing segment: {e}")))?;
        tracing::info!(
            segment = *next_segment_id,
            kind = ?segment.kind,
            face = ?segment.face_id,
            waypoints = samples.len(),
            method = segment.method.map(|m| m.name()),
            "segment published"
        );
        *next_segment_id += 1;
        reply.segment_count += 1;
    }
    Ok(())
}

fn header(
    plan_id: u64,
    settings: &ContactConfig,
    segment: &Segment,
    segment_id: u64,
) -> TrajectoryHeader {
    use sandcell_ipc::msg::SegmentKind as Wire;
    let kind = match segment.kind {
        SegmentKind::Transition => Wire::Transition,
        SegmentKind::Approach => Wire::Approach,
        SegmentKind::Sand => Wire::Sand,
        SegmentKind::Retract => Wire::Retract,
    };
    let mut contact = ContactSetpoint::default();
    if segment.kind == SegmentKind::Sand {
        contact.force_n = settings.force_n;
        contact.position_m = segment.contact_x_m;
        contact.duration_s = settings.duration_s;
        for (slot, &(t_s, feed_m)) in contact.feed.iter_mut().zip(&settings.feed) {
            *slot = FeedPoint { t_s, feed_m };
        }
        contact.feed_count = settings.feed.len().min(MAX_FEED_POINTS) as u32;
    }
    let duration_s = match segment.kind {
        SegmentKind::Sand => contact.duration_s,
        _ => segment.samples.last().map_or(0.0, |s| s.t_s),
    };
    TrajectoryHeader {
        segment_id,
        plan_id,
        contact,
        duration_s,
        kind: kind.code(),
        target_face: segment.face_id.map_or(-1, |id| id as i32),
        ..TrajectoryHeader::default()
    }
}

/// The first plan and segment id of a planner started now: its start in ms since the Unix epoch
/// times 1,000, so that a planner started again (at least a millisecond later) counts on from
/// beyond every id an earlier one published unless it published more than a thousand a
/// millisecond.
fn first_id() -> u64 {
    let ms = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64);
    ms.saturating_mul(1000).max(1)
}
