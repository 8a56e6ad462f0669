//! The inspector process: keeps the newest object model and the recent inspection clouds, and
//! judges a face on request.

use std::collections::VecDeque;

use core::time::Duration;
use std::time::Instant;

use clap::Args;
use nalgebra::{Point3, Vector3};
use sandcell_cell::{CellGeometry, world_from_object};
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    CloudFrame, CloudPurpose, InspectionResult, InspectorReply, InspectorRequest, ObjectModel,
    ReplyCode, ReplyStatus, ServiceState, Verdict, fail_reasons,
};
use sandcell_ipc::runtime::{Runtime, RuntimeOptions};
use sandcell_ipc::services::{INSPECTION, INSPECTOR_COMMAND, OBJECT_MODEL, SCANNER_CLOUD};

use crate::{FaceGeometry, FailReason, InspectParams, Sample, inspect};

/// Inspection clouds kept for requests (the before- and after-scans of the last faces).
const KEPT_CLOUDS: usize = 8;
/// How long a request may wait for a cloud it names.
const CLOUD_WAIT: Duration = Duration::from_secs(1);

/// Arguments of `sandcell service inspector`.
#[derive(Debug, Args, Clone)]
pub struct InspectorArgs {}

/// A kept inspection cloud, object frame.
#[derive(Debug)]
struct Kept {
    cloud_id: u64,
    points: Vec<Sample>,
}

/// Runs the inspector until SIGTERM/SIGINT.
pub fn run(_args: InspectorArgs) -> anyhow::Result<()> {
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new("inspector", domain))?;
    let clouds = SCANNER_CLOUD.receiver(&rt.node, 4)?;
    let models = OBJECT_MODEL.receiver(&rt.node, 2)?;
    let server = INSPECTOR_COMMAND.server(&rt.node)?;
    let mut results = INSPECTION.sender(&rt.node)?;
    let geometry = CellGeometry::default();
    let mut model: Option<ObjectModel> = None;
    let mut kept: VecDeque<Kept> = VecDeque::new();
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(rt.clock.now_ns())?;
    // Requests whose clouds have not arrived yet, with the time they may wait until.
    let mut waiting = Vec::new();
    while !rt.shutdown_requested() {
        // Requests first, then the samples they name: a sample is published before the reply
        // that lets the supervisor ask about it, so it is queued by the time its request is.
        // Not so for an inspector started again, which gets the last captures as the cloud
        // service's history when the scanner next looks for new readers (every 100 ms), and
        // the model when the modeler next does: a request naming a cloud or a model not yet
        // here waits for it up to CLOUD_WAIT.
        let mut requests = std::mem::take(&mut waiting);
        while let Some(request) = server.receive()? {
            requests.push((request, Instant::now() + CLOUD_WAIT));
        }
        if let Some(newest) = models.latest()? {
            model = Some(newest);
        }
        while let Some(sample) = clouds.receive()? {
            let header = *sample.user_header();
            if header.purpose() != Some(CloudPurpose::Inspect) {
                continue;
            }
            let object_from_world = match header.frame() {
                Some(CloudFrame::Object) => nalgebra::Isometry3::identity(),
                _ => world_from_object(&geometry, &header.q_at_capture).inverse(),
            };
            let points = sample
                .payload()
                .iter()
                .map(|p| {
                    let q = object_from_world
                        * Point3::new(f64::from(p.x), f64::from(p.y), f64::from(p.z));
                    ([q.x as f32, q.y as f32, q.z as f32], p.intensity)
                })
                .collect();
            kept.push_back(Kept { cloud_id: header.cloud_id, points });
            if kept.len() > KEPT_CLOUDS {
                kept.pop_front();
            }
        }
        for (request, wait_until) in requests {
            let asked = *request.payload();
            let here = |id| store_has(&kept, id);
            let model_here = model.as_ref().is_some_and(|m| m.model_id == asked.model_id);
            if !(here(asked.before_cloud_id) && here(asked.after_cloud_id) && model_here)
                && Instant::now() < wait_until
            {
                waiting.push((request, wait_until));
                continue;
            }
            let (result, status) = handle(&asked, model.as_ref(), &kept);
            if let Some(result) = result {
                results.send(result)?;
            }
            let reply = InspectorReply {
                request_id: asked.request_id,
                result: result.unwrap_or_default(),
                status,
            };
            server.reply(&request, reply)?;
        }
        rt.heartbeat.record_tick(0, 0);
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        // A tool that subscribes late still gets the newest result.
        results.connect_new_receivers()?;
        server.wait(Duration::from_millis(20))?;
    }
    rt.stop();
    Ok(())
}

fn store_has(kept: &VecDeque<Kept>, cloud_id: u64) -> bool {
    kept.iter().any(|k| k.cloud_id == cloud_id)
}

fn handle(
    asked: &InspectorRequest,
    model: Option<&ObjectModel>,
    kept: &VecDeque<Kept>,
) -> (Option<InspectionResult>, ReplyStatus) {
    let refuse = |code, message: String| (None, ReplyStatus::error(code, &message));
    let Some(model) = model.filter(|m| m.model_id == asked.model_id) else {
        return refuse(
            ReplyCode::OutOfOrder,
            format!(
                "model {} is not the newest model received: build it before inspecting",
                asked.model_id
            ),
        );
    };
    let Some(face) = model.faces().get(asked.face_id as usize) else {
        return refuse(
            ReplyCode::InvalidRequest,
            format!(
                "face {} does not exist: model {} has {} faces",
                asked.face_id, model.model_id, model.face_count
            ),
        );
    };
    let find = |id: u64, which: &str| {
        kept.iter().rev().find(|k| k.cloud_id == id).ok_or_else(|| {
            format!("the {which} cloud {id} is not among the last {KEPT_CLOUDS} inspection clouds: capture it again")
        })
    };
    let (before, after) =
        match (find(asked.before_cloud_id, "before"), find(asked.after_cloud_id, "after")) {
            (Ok(b), Ok(a)) => (b, a),
            // Not arrived within CLOUD_WAIT: gone (a restarted inspector gets only the
            // scanner's last two captures).
            (Err(message), _) | (_, Err(message)) => {
                return refuse(ReplyCode::Missing, message);
            }
        };
    let params = InspectParams {
        max_overexposed_fraction: asked.max_overexposed_fraction,
        min_displacement_m: asked.min_displacement_m,
        ..InspectParams::default()
    };
    if !(params.max_overexposed_fraction > 0.0
        && params.max_overexposed_fraction <= 1.0
        && params.min_displacement_m >= 0.0)
    {
        return refuse(
            ReplyCode::InvalidRequest,
            format!(
                "thresholds out of range: overexposed fraction {} (0..=1), displacement {} m (≥ 0)",
                params.max_overexposed_fraction, params.min_displacement_m
            ),
        );
    }
    let geometry = FaceGeometry {
        normal: Vector3::from(face.normal),
        offset: face.offset_m,
        polygon: face.polygon().iter().map(|v| Point3::from(*v)).collect(),
    };
    match inspect(&geometry, &before.points, &after.points, &params) {
        Err(error) => refuse(ReplyCode::Failed, error.to_string()),
        Ok(inspection) => {
            let mut reasons = 0;
            for reason in &inspection.reasons {
                reasons |= match reason {
                    FailReason::Overexposed => fail_reasons::OVEREXPOSED,
                    FailReason::NotMoved => fail_reasons::NOT_MOVED,
                    FailReason::LowCoverage => fail_reasons::LOW_COVERAGE,
                };
            }
            let result = InspectionResult {
                before_cloud_id: asked.before_cloud_id,
                after_cloud_id: asked.after_cloud_id,
                overexposed_fraction: inspection.overexposed_fraction,
                displacement_m: inspection.displacement_m,
                coverage: inspection.coverage,
                points_before: inspection.points_before as u64,
                points_after: inspection.points_after as u64,
                face_id: asked.face_id,
                attempt: asked.attempt,
                verdict: if inspection.passed() {
                    Verdict::Pass.code()
                } else {
                    Verdict::Fail.code()
                },
                fail_reasons: reasons,
                ..InspectionResult::default()
            };
            let status = if inspection.passed() {
                ReplyStatus::ok()
            } else {
                // The inspection itself succeeded; the verdict says fail, the message why.
                ReplyStatus {
                    code: ReplyCode::Ok.code(),
                    message: inspection.explain(&params).as_str().into(),
                }
            };
            tracing::info!(
                face = asked.face_id,
                attempt = asked.attempt,
                passed = inspection.passed(),
                "inspected"
            );
            (Some(result), status)
        }
    }
}
