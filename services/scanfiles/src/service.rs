//! `sandcell service scanner-files --folder DIR`: the scanner's services (`scanner/command`,
//! `scanner/cloud`) answered from a scan folder.

use core::time::Duration;
use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use sandcell_cell::CellGeometry;
use sandcell_ipc::Domain;
use sandcell_ipc::msg::{
    CloudFrame, CloudHeader, ReplyCode, ReplyStatus, ScannerReply, ServiceState,
};
use sandcell_ipc::runtime::{Runtime, RuntimeOptions, mono_now_ns};
use sandcell_ipc::services::{JOINT_STATE, SCANNER_CLOUD, SCANNER_COMMAND};

use crate::replay::Replayer;

/// Arguments of `sandcell service scanner-files`.
#[derive(Debug, Args, Clone)]
pub struct ScannerFilesArgs {
    /// The scan folder: PCD/PLY files and their views.toml.
    #[arg(long)]
    pub folder: PathBuf,
}

/// How far the robot may be from a file's capture pose before the replay warns, per joint.
const POSE_TOLERANCE: f64 = 1e-3;

/// Serves captures from the folder until SIGTERM/SIGINT.
pub fn run(args: ScannerFilesArgs) -> anyhow::Result<()> {
    let origin = CellGeometry::default().scanner.position;
    let mut replay = Replayer::load(&args.folder, origin)
        .with_context(|| format!("cannot replay the scan folder {}", args.folder.display()))?;
    let domain = Domain::from_env_or(sandcell_ipc::domain::DEFAULT_DOMAIN)?;
    let mut rt = Runtime::start(RuntimeOptions::new("scanner-files", domain))?;
    let server = SCANNER_COMMAND.server(&rt.node)?;
    let mut clouds = SCANNER_CLOUD.sender(&rt.node)?;
    let joint_state = JOINT_STATE.receiver(&rt.node, 1)?;
    tracing::info!(folder = %args.folder.display(), views = replay.views().len(), "replaying scans");
    rt.heartbeat.set_state(ServiceState::Ready);
    rt.heartbeat.beat(mono_now_ns())?;
    let mut captures = 0u64;
    let mut live_state = None;

    while !rt.shutdown_requested() {
        server.wait(Duration::from_millis(50))?;
        // A reader started again gets the last captures (the history).
        clouds.connect_new_receivers()?;
        if let Some(state) = joint_state.latest()? {
            live_state = Some(state);
        }
        while let Some(request) = server.receive()? {
            let asked = *request.payload();
            let mut reply =
                ScannerReply { request_id: asked.request_id, ..ScannerReply::default() };
            match replay.answer(&asked) {
                Err(message) => {
                    tracing::warn!(%message, "capture refused");
                    reply.status = ReplyStatus::error(ReplyCode::InvalidRequest, &message);
                }
                Ok(view) => {
                    if let Some(state) = live_state.filter(|s| {
                        s.q.iter().zip(view.q).any(|(a, b)| (a - b).abs() > POSE_TOLERANCE)
                    }) {
                        tracing::warn!(
                            file = %view.file.display(),
                            recorded = ?view.q,
                            robot = ?state.q,
                            "the robot is not where this scan was made"
                        );
                    }
                    captures += 1;
                    let mut header = CloudHeader {
                        cloud_id: captures,
                        scan_set_id: asked.scan_set_id,
                        request_id: asked.request_id,
                        q_at_capture: view.q,
                        scanner_origin: view.scanner_origin,
                        view_index: asked.view_index,
                        view_count: asked.view_count,
                        purpose: asked.purpose,
                        frame: CloudFrame::World.code(),
                        face_id: asked.face_id,
                        ..CloudHeader::default()
                    };
                    // The capture time on the cell's clock: the newest joint state's (the
                    // simulator's time in lockstep), else this host's monotonic clock.
                    header.stamp.cell_time_ns =
                        live_state.map_or_else(mono_now_ns, |s| s.stamp.cell_time_ns);
                    match clouds.send_from_slice(header, &view.points) {
                        Ok(_) => {
                            reply.cloud_id = captures;
                            reply.point_count = view.points.len() as u64;
                            reply.status = ReplyStatus::ok();
                            tracing::info!(
                                cloud = captures,
                                file = %view.file.display(),
                                points = view.points.len(),
                                "replayed"
                            );
                        }
                        Err(error) => {
                            reply.status = ReplyStatus::error(ReplyCode::Failed, &error.to_string())
                        }
                    }
                }
            }
            server.reply(&request, reply)?;
        }
        rt.heartbeat.beat_if_due(mono_now_ns())?;
    }
    rt.stop();
    Ok(())
}
