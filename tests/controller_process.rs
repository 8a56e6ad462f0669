//! The controller as a process, with the simulator and the planner as processes: one face
//! planned, driven to and sanded through the segments, the robot back at the scan station;
//! requests out of order refused.

mod common;

use std::time::Duration;

use common::{Proc, spawn, watch_box_model};
use sandcell_ipc::msg::{
    ControllerOp, ControllerReply, ControllerRequest, DeviceOp, DeviceRequest, PlannerOp,
    PlannerRequest, ReplyCode, SegmentOutcome,
};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{
    CONTROLLER_COMMAND, JOINT_STATE, OBJECT_MODEL, PLANNER_COMMAND, ROBOT_COMMAND, SENSOR_COMMAND,
};
use sandcell_ipc::testing::TestDomain;

/// A planner config with a contact phase of `seconds`, in a directory the test removes.
struct PlannerConfigFile(std::path::PathBuf);

impl PlannerConfigFile {
    fn new(name: &str, seconds: f64) -> Self {
        let dir = std::env::temp_dir().join(format!("sandcell-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("planner.toml");
        std::fs::write(&file, format!("[contact]\nduration-s = {seconds}\n")).unwrap();
        Self(file)
    }
}

impl Drop for PlannerConfigFile {
    fn drop(&mut self) {
        if let Some(dir) = self.0.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

fn stop(process: &mut Proc) {
    // SAFETY: plain syscall on a child this test started.
    assert_eq!(unsafe { libc::kill(process.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    process.wait_success(Duration::from_secs(10));
}

/// Drives one face of the watch box: plan, to the scan station, the four sanding segments,
/// back to the scan station. Returns the final replies of the six segments.
pub fn sand_one_face(domain: &TestDomain, clock: &str, sand_s: f64) -> Vec<ControllerReply> {
    let config = PlannerConfigFile::new(&format!("ctl-{clock}"), sand_s);
    let config_arg = config.0.to_string_lossy().into_owned();
    let mut sim = spawn(domain, "sim", &["service", "sim", "--clock", clock]);
    let mut planner = spawn(domain, "planner", &["service", "planner", "--config", &config_arg]);
    let mut controller = spawn(domain, "controller", &["service", "controller", "--clock", clock]);
    let mut finals = Vec::new();
    {
        let node = create_node("test-supervisor", domain.domain()).unwrap();
        let mut models = OBJECT_MODEL.sender(&node).unwrap();
        let states = JOINT_STATE.receiver(&node, 4).unwrap();
        let planner_client = PLANNER_COMMAND.client(&node).unwrap();
        let controller_client = CONTROLLER_COMMAND.client(&node).unwrap();
        let robot = ROBOT_COMMAND.client(&node).unwrap();
        let sensor = SENSOR_COMMAND.client(&node).unwrap();
        let device =
            |op: DeviceOp| DeviceRequest { request_id: op.code() as u64, op: op.code(), arg: 0 };
        let reply = sensor.call(device(DeviceOp::Bias), Duration::from_secs(20)).unwrap();
        assert!(reply.status.is_ok(), "{:?}", reply.status);
        let reply = robot.call(device(DeviceOp::Release), Duration::from_secs(20)).unwrap();
        assert!(reply.status.is_ok(), "{:?}", reply.status);

        // Out of order: a segment nobody published.
        let refused = controller_client
            .call(
                ControllerRequest {
                    request_id: 1,
                    segment_id: 77,
                    op: ControllerOp::Execute.code(),
                    reserved: 0,
                },
                Duration::from_secs(20),
            )
            .unwrap();
        assert_eq!(refused.status.code(), Some(ReplyCode::OutOfOrder), "{:?}", refused.status);
        assert!(refused.status.message.as_str().contains("segment 77"), "{:?}", refused.status);

        models.send(watch_box_model(1)).unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let q_now = || {
            let deadline = std::time::Instant::now() + Duration::from_secs(10);
            loop {
                if let Some(state) = states.latest().unwrap() {
                    return state.q;
                }
                assert!(std::time::Instant::now() < deadline, "no joint state");
                std::thread::sleep(Duration::from_millis(5));
            }
        };
        let plan_call = |request_id: u64, op: PlannerOp, face_id: i32| {
            let request = PlannerRequest {
                request_id,
                model_id: 1,
                q_start: q_now(),
                op: op.code(),
                face_id,
            };
            let reply = planner_client.call(request, Duration::from_secs(60)).unwrap();
            assert!(reply.status.is_ok(), "{op:?}: {:?}", reply.status);
            reply
        };
        let plan = plan_call(10, PlannerOp::Plan, -1);
        let face = plan.order[0] as i32;
        let execute = |request_id: u64, segment_id: u64| {
            let request = ControllerRequest {
                request_id,
                segment_id,
                op: ControllerOp::Execute.code(),
                reserved: 0,
            };
            let pending = controller_client.request(request).unwrap();
            let accepted = controller_client.wait_reply(&pending, Duration::from_secs(20)).unwrap();
            assert!(accepted.status.is_ok(), "segment {segment_id}: {:?}", accepted.status);
            assert_eq!(accepted.outcome, SegmentOutcome::Accepted.code());
            controller_client.wait_reply(&pending, Duration::from_secs(240)).unwrap()
        };
        let mut request_id = 100;
        for op in [PlannerOp::ToScanStation, PlannerOp::Segments, PlannerOp::ToScanStation] {
            let published = plan_call(request_id, op, face);
            for k in 0..published.segment_count as u64 {
                request_id += 1;
                finals.push(execute(request_id, published.first_segment_id + k));
            }
        }
    }
    for process in [&mut controller, &mut planner, &mut sim] {
        stop(process);
    }
    finals
}

#[test]
fn the_controller_process_sands_a_face_through_the_planned_segments_in_lockstep() {
    let domain = TestDomain::new("ctl");
    let finals = sand_one_face(&domain, "lockstep", 5.0);
    for reply in &finals {
        println!(
            "segment {}: outcome {} in {:.2} s, contact force {:.2} ± {:.2} N, RMS error {:.2} N",
            reply.segment_id,
            reply.outcome,
            reply.duration_s,
            reply.contact_force_mean_n,
            reply.contact_force_std_n,
            reply.force_rms_error_n
        );
    }
    assert_eq!(finals.len(), 6, "station, transition, approach, sand, retract, station");
    for reply in &finals {
        assert!(reply.status.is_ok(), "segment {}: {:?}", reply.segment_id, reply.status);
        assert_eq!(reply.outcome, SegmentOutcome::Completed.code());
    }
    let sand = &finals[3];
    assert!((sand.contact_force_mean_n + 25.0).abs() < 0.5, "{sand:?}");
    assert!(sand.force_rms_error_n < 2.0, "{sand:?}");
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
