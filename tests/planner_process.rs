//! The planner as a process: an object model in, the face order and trajectory segments out;
//! bad requests refused with the reason, faces the cell cannot sand listed in the plan reply.

mod common;

use std::time::Duration;

use common::{once_model_received, spawn, watch_box_model};
use sandcell_ipc::msg::{
    PlannerOp, PlannerReply, PlannerRequest, ReplyCode, SegmentKind, UnreachableCode,
};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{OBJECT_MODEL, PLANNER_COMMAND, TRAJECTORY};
use sandcell_ipc::testing::TestDomain;

#[test]
fn the_planner_process_orders_the_faces_and_publishes_the_segments_of_one() {
    let domain = TestDomain::new("planner");
    let mut planner = spawn(&domain, "planner", &["service", "planner"]);
    let last_segment_id;
    {
        let node = create_node("test-supervisor", domain.domain()).unwrap();
        let mut models = OBJECT_MODEL.sender(&node).unwrap();
        let trajectories = TRAJECTORY.receiver(&node, 16).unwrap();
        let client = PLANNER_COMMAND.client(&node).unwrap();
        let call = |request_id: u64, op: PlannerOp, model_id: u64, face_id: i32, q: [f64; 4]| {
            let request =
                PlannerRequest { request_id, model_id, q_start: q, op: op.code(), face_id };
            client.call(request, Duration::from_secs(120)).expect("planner reply")
        };
        let start = sandcell_cell::CellGeometry::default().scan_views(sandcell_cell::SCAN_TURNS)[0];

        // Before any plan: refused, and the reason says what to do.
        let reply = call(1, PlannerOp::Segments, 0, 0, start);
        assert_eq!(reply.status.code(), Some(ReplyCode::OutOfOrder), "{:?}", reply.status);
        assert!(reply.status.message.as_str().contains("send plan"), "{:?}", reply.status);
        let reply = call(2, PlannerOp::Plan, 5, -1, start);
        assert_eq!(reply.status.code(), Some(ReplyCode::OutOfOrder), "{:?}", reply.status);
        assert!(reply.status.message.as_str().contains("model 5"), "{:?}", reply.status);

        models.send(watch_box_model(5)).unwrap();
        let plan: PlannerReply =
            once_model_received(&models, || call(3, PlannerOp::Plan, 5, -1, start));
        assert!(plan.status.is_ok(), "{:?}", plan.status);
        assert_eq!(plan.face_count, 13);
        let mut order = plan.order[..13].to_vec();
        order.sort_unstable();
        order.dedup();
        assert_eq!(order.len(), 13, "every sandable face once: {:?}", &plan.order[..13]);
        assert!(plan.order_cost > 0.0 && plan.plan_id > 0);

        // The first face: to its inspection pose, then its four sanding segments.
        let first = plan.order[0];
        let to_station = call(4, PlannerOp::ToScanStation, 5, first as i32, start);
        assert!(to_station.status.is_ok(), "{:?}", to_station.status);
        assert_eq!(to_station.segment_count, 1);
        let sample = trajectories.receive().unwrap().expect("the segment precedes the reply");
        assert_eq!(sample.user_header().segment_id, to_station.first_segment_id);
        let inspect = sample.payload().last().unwrap().q;
        assert_eq!(sample.payload()[0].q, start);
        drop(sample);

        let reply = call(5, PlannerOp::Segments, 5, first as i32, inspect);
        assert!(reply.status.is_ok(), "{:?}", reply.status);
        assert_eq!(reply.segment_count, 4);
        last_segment_id = reply.first_segment_id + 3;
        let mut kinds = Vec::new();
        let mut last_q = inspect;
        for k in 0..4 {
            let sample = trajectories.receive().unwrap().expect("four segments");
            let header = *sample.user_header();
            assert_eq!(header.segment_id, reply.first_segment_id + k);
            assert_eq!(header.plan_id, plan.plan_id);
            assert_eq!(header.target_face, first as i32);
            let waypoints = sample.payload();
            assert_eq!(waypoints[0].q, last_q, "segment {k} starts where the last ended");
            last_q = waypoints.last().unwrap().q;
            if header.kind() == Some(SegmentKind::Sand) {
                assert_eq!(header.contact.force_n, -25.0);
                assert_eq!(header.contact.feed_count, 4);
                assert_eq!(header.contact.position_m, waypoints[0].q[0]);
                assert!(header.duration_s > 10.0);
            } else {
                assert!((header.duration_s - waypoints.last().unwrap().t_s).abs() < 1e-12);
            }
            kinds.push(header.kind().unwrap());
        }
        assert_eq!(
            kinds,
            [
                SegmentKind::Transition,
                SegmentKind::Approach,
                SegmentKind::Sand,
                SegmentKind::Retract
            ]
        );

        // Bad requests: a face not in the plan, a face id missing.
        let reply = call(6, PlannerOp::Segments, 5, 99, inspect);
        assert_eq!(reply.status.code(), Some(ReplyCode::InvalidRequest), "{:?}", reply.status);
        assert!(reply.status.message.as_str().contains("face 99"), "{:?}", reply.status);
        let reply = call(7, PlannerOp::Segments, 5, -1, inspect);
        assert_eq!(reply.status.code(), Some(ReplyCode::InvalidRequest), "{:?}", reply.status);

        // A model with a sandable face pointing down is planned without it: the reply lists
        // it with the reason, and its segments are refused with the reason.
        let mut bad = watch_box_model(6);
        let bottom = bad.faces[..bad.face_count as usize]
            .iter()
            .position(|f| f.normal[2] < -0.9)
            .expect("the box has a bottom");
        bad.faces[bottom].sandable = 1;
        models.send(bad).unwrap();
        let reply = once_model_received(&models, || call(8, PlannerOp::Plan, 6, -1, start));
        assert!(reply.status.is_ok(), "{:?}", reply.status);
        assert!(reply.plan_id > plan.plan_id, "a new plan");
        assert_eq!(reply.face_count, 13, "every other face is planned");
        assert!(!reply.order[..13].contains(&(bottom as u32)));
        let unreachable: Vec<_> = reply.unreachable().collect();
        assert_eq!(unreachable.len(), 1, "{unreachable:?}");
        let (face, code, reason) = unreachable[0];
        assert_eq!((face, code), (bottom as u32, Some(UnreachableCode::JointLimit)));
        assert_eq!(reason, "θ1 would need -1.571 rad at the contact pose, limit -0.170 rad");
        let refused = call(9, PlannerOp::Segments, 6, bottom as i32, start);
        assert_eq!(refused.status.code(), Some(ReplyCode::InvalidRequest), "{:?}", refused.status);
        assert!(refused.status.message.as_str().ends_with(reason), "{:?}", refused.status);
        assert_eq!(refused.segment_count, 0);
        assert_eq!(refused.unreachable().count(), 0, "only plan replies list them");

        // A model none of whose faces can be sanded: an empty order, every face with its
        // reason, not an error.
        let mut upside_down = watch_box_model(7);
        for face in &mut upside_down.faces[..upside_down.face_count as usize] {
            face.sandable = u32::from(face.normal[2] < -0.9);
        }
        models.send(upside_down).unwrap();
        let reply = once_model_received(&models, || call(10, PlannerOp::Plan, 7, -1, start));
        assert!(reply.status.is_ok(), "{:?}", reply.status);
        assert_eq!((reply.face_count, reply.order_cost), (0, 0.0));
        let unreachable: Vec<_> = reply.unreachable().collect();
        assert_eq!(unreachable.len(), 1, "{unreachable:?}");
        assert_eq!(unreachable[0].0, bottom as u32);
    }
    // SAFETY: plain syscall on the child this test started.
    assert_eq!(unsafe { libc::kill(planner.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    planner.wait_success(Duration::from_secs(10));

    // A planner started again counts its segments on from beyond the last one's: the controller
    // keeps the segments it got, and must never run an old one for a new one of the same id.
    let mut again = spawn(&domain, "planner", &["service", "planner"]);
    {
        let node = create_node("test-supervisor", domain.domain()).unwrap();
        let mut models = OBJECT_MODEL.sender(&node).unwrap();
        let client = PLANNER_COMMAND.client(&node).unwrap();
        let start = sandcell_cell::CellGeometry::default().scan_views(sandcell_cell::SCAN_TURNS)[0];
        let call = |request_id: u64, op: PlannerOp, face_id: i32| {
            let request =
                PlannerRequest { request_id, model_id: 5, q_start: start, op: op.code(), face_id };
            client.call(request, Duration::from_secs(120)).expect("planner reply")
        };
        models.send(watch_box_model(5)).unwrap();
        let plan: PlannerReply = once_model_received(&models, || call(1, PlannerOp::Plan, -1));
        assert!(plan.status.is_ok(), "{:?}", plan.status);
        let to_station = call(2, PlannerOp::ToScanStation, plan.order[0] as i32);
        assert!(to_station.status.is_ok(), "{:?}", to_station.status);
        assert!(
            to_station.first_segment_id > last_segment_id,
            "segment {} of the new planner, {last_segment_id} of the last",
            to_station.first_segment_id
        );
    }
    // SAFETY: plain syscall on the child this test started.
    assert_eq!(unsafe { libc::kill(again.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    again.wait_success(Duration::from_secs(10));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
