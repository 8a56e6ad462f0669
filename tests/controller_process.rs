//! The controller as a process, with the simulator and the planner as processes: one face
//! planned, driven to and sanded through the segments, the robot back at the scan station;
//! requests out of order refused.

mod common;

use common::sand_one_face;
use sandcell_ipc::msg::SegmentOutcome;
use sandcell_ipc::testing::TestDomain;

#[test]
fn the_controller_process_sands_a_face_through_the_planned_segments_in_lockstep() {
    let domain = TestDomain::new("ctl");
    let (finals, _) = sand_one_face(&domain, "lockstep", 5.0);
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
