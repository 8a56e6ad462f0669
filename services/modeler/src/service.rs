//! The modeler process: collects the views of a scan set from the scanner's cloud service,
//! builds the model on request, publishes it with the merged cloud, and replies.

use core::time::Duration;

use clap::Args;
use sandcell_cell::CellGeometry;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    CloudFrame, CloudHeader, CloudPurpose, ModelerOp, ModelerReply, ModelerRequest, Point,
    ReplyCode, ReplyStatus, ServiceState,
};
use sandcell_ipc::runtime::{Runtime, RuntimeOptions};
use sandcell_ipc::services::{MERGED_CLOUD, MODELER_COMMAND, OBJECT_MODEL, SCANNER_CLOUD};

use crate::convert::{cloud_from_points, object_model, renumber};
use crate::pipeline::{ModelParams, View, build_model};

/// Arguments of `sandcell service modeler`.
#[derive(Debug, Args, Clone)]
pub struct ModelerArgs {
    /// Number every model's faces in another order, drawn from this seed, instead of the order
    /// they were fitted in: a re-scan that numbers the faces otherwise (tests of a resumed
    /// batch). Also given by `$SANDCELL_MODELER_FACE_ORDER`, which a supervisor hands on to
    /// the modeler it starts.
    #[arg(long)]
    pub face_order: Option<u64>,
}

/// The environment variable of `--face-order`.
pub const FACE_ORDER_ENV: &str = "SANDCELL_MODELER_FACE_ORDER";

/// The views of the scan set being collected.
#[derive(Debug, Default)]
struct ScanSet {
    id: u64,
    views: Vec<Option<View>>,
}

/// Runs the modeler until SIGTERM/SIGINT.
pub fn run(args: ModelerArgs) -> anyhow::Result<()> {
    let face_order = match (args.face_order, std::env::var(FACE_ORDER_ENV)) {
        (Some(seed), _) => Some(seed),
        (None, Ok(text)) if !text.is_empty() => Some(text.parse().map_err(|_| {
            anyhow::anyhow!("${FACE_ORDER_ENV} = {text:?}: give a whole number (a seed)")
        })?),
        _ => None,
    };
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new("modeler", domain))?;
    let clouds = SCANNER_CLOUD.receiver(&rt.node, 4)?;
    let server = MODELER_COMMAND.server(&rt.node)?;
    let mut models = OBJECT_MODEL.sender(&rt.node)?;
    let mut merged = MERGED_CLOUD.sender(&rt.node)?;
    let geometry = CellGeometry::default();
    let params = ModelParams::default();
    let mut scan_set: Option<ScanSet> = None;
    let mut next_model_id = 1u64;
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(rt.clock.now_ns())?;
    while !rt.shutdown_requested() {
        // Requests first, then the samples they name: a sample is published before the reply
        // that lets the supervisor ask about it, so it is queued by the time its request is.
        let mut requests = Vec::new();
        while let Some(request) = server.receive()? {
            requests.push(request);
        }
        while let Some(sample) = clouds.receive()? {
            let header = *sample.user_header();
            rt.clock.observe(header.stamp.cell_time_ns);
            let Some(set) = scan_set.as_mut() else { continue };
            if header.purpose() != Some(CloudPurpose::Model) || header.scan_set_id != set.id {
                continue;
            }
            let index = header.view_index as usize;
            if index >= set.views.len() {
                tracing::warn!(
                    view = index,
                    views = set.views.len(),
                    "view index beyond the scan set; ignored"
                );
                continue;
            }
            set.views[index] =
                Some(View { cloud: cloud_from_points(sample.payload()), q: header.q_at_capture });
            tracing::info!(
                scan_set = set.id,
                view = index,
                points = sample.payload().len(),
                "view collected"
            );
        }
        for request in requests {
            let asked = *request.payload();
            let mut reply =
                ModelerReply { request_id: asked.request_id, ..ModelerReply::default() };
            reply.status = match ModelerOp::from_code(asked.op) {
                Some(ModelerOp::BeginScanSet) => {
                    if !(1..=64).contains(&asked.view_count) {
                        ReplyStatus::error(
                            ReplyCode::InvalidRequest,
                            &format!("a scan set has 1 to 64 views, not {}", asked.view_count),
                        )
                    } else {
                        scan_set = Some(ScanSet {
                            id: asked.scan_set_id,
                            views: vec![None; asked.view_count as usize],
                        });
                        ReplyStatus::ok()
                    }
                }
                Some(ModelerOp::Reset) => {
                    scan_set = None;
                    ReplyStatus::ok()
                }
                Some(ModelerOp::Build) => {
                    rt.heartbeat.set_state(ServiceState::Busy);
                    rt.heartbeat.beat(rt.clock.now_ns())?;
                    let status = build(
                        &scan_set,
                        &asked,
                        &geometry,
                        &params,
                        next_model_id,
                        &mut reply,
                        &mut models,
                        &mut merged,
                        face_order,
                    );
                    if status.is_ok() {
                        next_model_id += 1;
                    }
                    rt.heartbeat.set_state(ServiceState::Ready);
                    status
                }
                None => ReplyStatus::error(
                    ReplyCode::InvalidRequest,
                    &format!("unknown modeler operation code {}", asked.op),
                ),
            };
            if !reply.status.is_ok() {
                tracing::warn!(request = asked.request_id, error = %reply.status.message, "request refused");
            }
            server.reply(&request, reply)?;
        }
        rt.heartbeat.record_tick(0, 0);
        rt.heartbeat.beat_if_due(rt.clock.now_ns())?;
        // A service that (re)started after the model was published still gets it.
        models.connect_new_receivers()?;
        // Wake on a request; clouds are drained on the next round (at most 20 ms later).
        server.wait(Duration::from_millis(20))?;
    }
    rt.stop();
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn build(
    scan_set: &Option<ScanSet>,
    asked: &ModelerRequest,
    geometry: &CellGeometry,
    params: &ModelParams,
    model_id: u64,
    reply: &mut ModelerReply,
    models: &mut sandcell_ipc::port::Sender<sandcell_ipc::msg::ObjectModel>,
    merged: &mut sandcell_ipc::port::SliceSender<CloudHeader, Point>,
    face_order: Option<u64>,
) -> ReplyStatus {
    let Some(set) = scan_set.as_ref().filter(|s| s.id == asked.scan_set_id) else {
        return ReplyStatus::error(
            ReplyCode::OutOfOrder,
            &format!(
                "scan set {} was not begun: send begin_scan_set and capture its views first",
                asked.scan_set_id
            ),
        );
    };
    let missing: Vec<usize> =
        set.views.iter().enumerate().filter(|(_, v)| v.is_none()).map(|(i, _)| i).collect();
    if !missing.is_empty() {
        return ReplyStatus::error(
            ReplyCode::OutOfOrder,
            &format!(
                "scan set {} lacks views {missing:?} of {}: capture them first",
                set.id,
                set.views.len()
            ),
        );
    }
    let views: Vec<View> = set.views.iter().flatten().cloned().collect();
    let model = match build_model(&views, geometry, params) {
        Ok(model) => model,
        Err(error) => return ReplyStatus::error(ReplyCode::Failed, &error.to_string()),
    };
    let mut wire = match object_model(&model, model_id, set.id) {
        Ok(wire) => wire,
        Err(message) => return ReplyStatus::error(ReplyCode::Failed, &message),
    };
    if let Some(seed) = face_order {
        renumber(&mut wire, seed);
    }
    let header = CloudHeader {
        cloud_id: model_id,
        scan_set_id: set.id,
        view_count: views.len() as u32,
        purpose: CloudPurpose::Merged.code(),
        frame: CloudFrame::Object.code(),
        face_id: -1,
        ..CloudHeader::default()
    };
    let points = &model.merged;
    let sent = merged
        .send_from_fn(header, points.len(), |i| {
            let p = points.points[i];
            Point { x: p[0], y: p[1], z: p[2], intensity: points.intensity[i] }
        })
        .and_then(|_| models.send(wire));
    if let Err(error) = sent {
        return ReplyStatus::error(ReplyCode::Failed, &error.to_string());
    }
    reply.model_id = model_id;
    reply.face_count = wire.face_count;
    reply.views_used = views.len() as u32;
    reply.registration_rms_m = wire.registration_rms_m;
    tracing::info!(model = model_id, faces = wire.face_count, "model published");
    ReplyStatus::ok()
}
