//! The modeler and inspector as processes: scan views in, object model out; face scans in,
//! verdicts out; requests out of order refused.

mod common;

use std::path::Path;
use std::time::Duration;

use common::spawn;
use nalgebra::Vector4;
use sandcell_ipc::msg::{
    CloudFrame, CloudHeader, CloudPurpose, InspectorRequest, ModelerOp, Point, ReplyCode, Verdict,
};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{INSPECTOR_COMMAND, MODELER_COMMAND, OBJECT_MODEL, SCANNER_CLOUD};
use sandcell_ipc::testing::TestDomain;
use sandcell_sim::SimConfig;
use sandcell_sim::dynamics::State;
use sandcell_sim::object::Object;
use sandcell_sim::world::World;

/// The simulated scanner's capture at joint angles `q`, with `header` filled in for it.
fn capture(world: &mut World, q: [f64; 4], header: CloudHeader) -> (CloudHeader, Vec<Point>) {
    world.set_state(State { q: Vector4::from(q), qd: Vector4::zeros() });
    let (points, _) = world.capture(header.cloud_id);
    (CloudHeader { q_at_capture: q, frame: CloudFrame::World.code(), ..header }, points)
}

#[test]
fn the_modeler_and_inspector_processes_turn_scans_into_a_model_and_verdicts() {
    let domain = TestDomain::new("clouds");
    let mut modeler = spawn(&domain, "modeler", &["service", "modeler"]);
    let mut inspector = spawn(&domain, "inspector", &["service", "inspector"]);
    {
        let node = create_node("test-supervisor", domain.domain()).unwrap();
        let mut clouds = SCANNER_CLOUD.sender(&node).unwrap();
        let models = OBJECT_MODEL.receiver(&node, 2).unwrap();
        let modeler_client = MODELER_COMMAND.client(&node).unwrap();
        let inspector_client = INSPECTOR_COMMAND.client(&node).unwrap();
        let call = |op: ModelerOp, scan_set_id: u64, view_count: u32| {
            common::modeler_call(&modeler_client, op, scan_set_id, view_count)
        };

        let out_of_order = call(ModelerOp::Build, 99, 9);
        assert_eq!(
            out_of_order.status.code(),
            Some(ReplyCode::OutOfOrder),
            "{:?}",
            out_of_order.status
        );
        assert!(out_of_order.status.message.as_str().contains("begin_scan_set"));
        assert_eq!(
            call(ModelerOp::BeginScanSet, 1, 0).status.code(),
            Some(ReplyCode::InvalidRequest)
        );

        let object =
            Object::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml"))
                .unwrap();
        let mut world = World::new(SimConfig::default(), object);
        assert!(call(ModelerOp::BeginScanSet, 1, 9).status.is_ok());
        let poses = sandcell_cell::CellGeometry::default().scan_views(sandcell_cell::SCAN_TURNS);
        for (view, q) in poses.iter().enumerate() {
            let header = CloudHeader {
                cloud_id: view as u64 + 1,
                scan_set_id: 1,
                view_index: view as u32,
                view_count: 9,
                purpose: CloudPurpose::Model.code(),
                face_id: -1,
                ..CloudHeader::default()
            };
            let (header, points) = capture(&mut world, *q, header);
            common::send_view(&mut clouds, &modeler_client, header, &points);
        }
        let built = call(ModelerOp::Build, 1, 9);
        assert!(built.status.is_ok(), "{:?}", built.status);
        assert_eq!(built.face_count, 14, "13 sandable faces and the held one");
        assert_eq!(built.views_used, 9);
        let model = models.receive().unwrap().expect("the model is published before the reply");
        let model = *model.payload();
        assert_eq!(model.model_id, built.model_id);
        assert_eq!(model.faces().iter().filter(|f| f.sandable == 1).count(), 13);

        // Inspect "side -x": turned to the scanner at θ2 = 0 it faces −x.
        let face = model
            .faces()
            .iter()
            .max_by(|a, b| (-a.normal[0]).total_cmp(&-b.normal[0]))
            .unwrap()
            .face_id;
        let inspect_header = |cloud_id: u64| CloudHeader {
            cloud_id,
            purpose: CloudPurpose::Inspect.code(),
            view_count: 1,
            face_id: face as i32,
            ..CloudHeader::default()
        };
        // Three inspection clouds fit the inspector's buffer of four, and a request naming a
        // cloud is taken after the clouds published before it.
        let mut publish = |world: &mut World, header: CloudHeader| {
            let (header, points) = capture(world, [0.0; 4], header);
            clouds.send_from_slice(header, &points).unwrap();
        };
        publish(&mut world, inspect_header(100));
        publish(&mut world, inspect_header(101));
        let truth = world.object().faces.iter().position(|f| f.name == "side -x").unwrap();
        for cell in &mut world.coat_mut().face_mut(truth).unwrap().cells {
            cell.thickness_m = 0.0;
        }
        publish(&mut world, inspect_header(102));
        let ask = |after: u64| InspectorRequest {
            request_id: after,
            model_id: model.model_id,
            before_cloud_id: 100,
            after_cloud_id: after,
            max_overexposed_fraction: 0.02,
            min_displacement_m: 0.15e-3,
            face_id: face,
            attempt: 1,
        };
        let unsanded = inspector_client.call(ask(101), Duration::from_secs(30)).unwrap();
        assert!(unsanded.status.is_ok());
        assert_eq!(unsanded.result.verdict(), Some(Verdict::Fail));
        assert!(
            unsanded.status.message.as_str().contains("coat left"),
            "{:?}",
            unsanded.status.message
        );
        let sanded = inspector_client.call(ask(102), Duration::from_secs(30)).unwrap();
        assert_eq!(
            sanded.result.verdict(),
            Some(Verdict::Pass),
            "{:?} {:?}",
            sanded.result,
            sanded.status
        );
        assert!((sanded.result.displacement_m + 0.2e-3).abs() < 0.05e-3, "{:?}", sanded.result);
        let unknown = inspector_client
            .call(InspectorRequest { after_cloud_id: 555, ..ask(102) }, Duration::from_secs(30))
            .unwrap();
        // A cloud that did not come: missing (the supervisor scans and sands the face again).
        assert_eq!(unknown.status.code(), Some(ReplyCode::Missing));
        assert!(unknown.status.message.as_str().contains("555"));
    }
    for process in [&mut modeler, &mut inspector] {
        // SAFETY: plain syscall on a child this test started.
        assert_eq!(unsafe { libc::kill(process.pid() as libc::pid_t, libc::SIGTERM) }, 0);
        process.wait_success(Duration::from_secs(10));
    }
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
