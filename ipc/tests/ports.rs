//! In-process tests of the typed ports, each in a domain of its own.

use core::time::Duration;

use sandcell_ipc::msg::{
    CloudHeader, DeviceReply, DeviceRequest, Point, ReplyStatus, WrenchSample,
};
use sandcell_ipc::port::SendError;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{ROBOT_COMMAND, SCANNER_CLOUD, WRENCH};
use sandcell_ipc::testing::TestDomain;

#[test]
fn samples_arrive_in_order_with_sequence_numbers_and_wake_the_reader() {
    let test = TestDomain::new("order");
    {
        let node = create_node("pub", test.domain()).unwrap();
        let reader = WRENCH.receiver(&node, 64).unwrap();
        let mut writer = WRENCH.sender(&node).unwrap();
        for i in 0..50 {
            let sample = WrenchSample { sensor_sequence: i, ..Default::default() };
            assert_eq!(writer.send(sample).unwrap(), i + 1);
        }
        assert!(
            reader.wait(Duration::from_millis(100)).unwrap(),
            "the sender's notification wakes the reader"
        );
        let mut seqs = vec![];
        while let Some(sample) = reader.receive().unwrap() {
            assert_eq!(sample.payload().sensor_sequence + 1, sample.payload().stamp.seq);
            assert!(sample.payload().stamp.publish_mono_ns > 0);
            seqs.push(sample.payload().stamp.seq);
        }
        assert_eq!(seqs, (1..=50).collect::<Vec<_>>());
    }
    assert!(test.domain().leftovers().is_empty(), "left: {:?}", test.domain().leftovers());
}

#[test]
fn two_domains_do_not_see_each_other() {
    let a = TestDomain::new("doma");
    let b = TestDomain::new("domb");
    {
        let node_a = create_node("a", a.domain()).unwrap();
        let node_b = create_node("b", b.domain()).unwrap();
        let reader_a = WRENCH.receiver(&node_a, 16).unwrap();
        let reader_b = WRENCH.receiver(&node_b, 16).unwrap();
        let mut writer_a = WRENCH.sender(&node_a).unwrap();
        writer_a.send(WrenchSample::default()).unwrap();
        assert!(!reader_b.wait(Duration::from_millis(20)).unwrap());
        assert!(reader_b.receive().unwrap().is_none());
        assert!(reader_a.receive().unwrap().is_some());
    }
}

#[test]
fn a_cloud_above_capacity_is_refused_with_the_numbers() {
    let test = TestDomain::new("cap");
    let node = create_node("scanner", test.domain()).unwrap();
    let mut clouds = SCANNER_CLOUD.sender(&node).unwrap();
    let too_many = clouds.capacity() + 1;
    let error =
        clouds.send_from_fn(CloudHeader::default(), too_many, |_| Point::default()).unwrap_err();
    assert!(matches!(error, SendError::OverCapacity { requested, .. } if requested == too_many));
    assert!(error.to_string().contains("2500000"), "{error}");
}

#[test]
fn clouds_arrive_whole_with_their_header() {
    let test = TestDomain::new("cloud");
    let node = create_node("scanner", test.domain()).unwrap();
    let reader = SCANNER_CLOUD.receiver(&node, 2).unwrap();
    let mut clouds = SCANNER_CLOUD.sender(&node).unwrap();
    let header = CloudHeader { cloud_id: 7, view_index: 2, view_count: 9, ..Default::default() };
    clouds.send_from_fn(header, 1000, |i| Point { x: i as f32, ..Default::default() }).unwrap();
    let sample = reader.receive().unwrap().expect("cloud");
    assert_eq!(sample.user_header().cloud_id, 7);
    assert_eq!(sample.user_header().view_index, 2);
    assert_eq!(sample.user_header().stamp.seq, 1);
    assert_eq!(sample.payload().len(), 1000);
    assert_eq!(sample.payload()[999].x, 999.0);
}

#[test]
fn a_request_gets_its_reply() {
    let test = TestDomain::new("rpc");
    let node = create_node("robot", test.domain()).unwrap();
    let server = ROBOT_COMMAND.server(&node).unwrap();
    let client = ROBOT_COMMAND.client(&node).unwrap();
    let pending = client.request(DeviceRequest { request_id: 42, op: 1, arg: 0 }).unwrap();
    assert!(server.wait(Duration::from_millis(100)).unwrap());
    let request = server.receive().unwrap().expect("request");
    assert_eq!(request.payload().request_id, 42);
    server.reply(&request, DeviceReply { request_id: 42, status: ReplyStatus::ok() }).unwrap();
    let reply = client.wait_reply(&pending, Duration::from_secs(1)).unwrap();
    assert_eq!(reply.request_id, 42);
    assert!(reply.status.is_ok());
}

#[test]
fn heartbeats_carry_the_loop_statistics_and_are_rate_limited() {
    use sandcell_ipc::msg::ServiceState;
    use sandcell_ipc::runtime::HeartbeatSender;
    use sandcell_ipc::services::HEARTBEAT;

    let test = TestDomain::new("hb");
    let node = create_node("controller", test.domain()).unwrap();
    let beats = HEARTBEAT.receiver(&node, 16).unwrap();
    let mut heartbeat = HeartbeatSender::new(&node, "controller").unwrap();
    heartbeat.set_state(ServiceState::Ready);
    heartbeat.record_tick(120_000, 0);
    heartbeat.record_tick(450_000, 2);
    assert!(heartbeat.beat_if_due(1_000).unwrap(), "the first heartbeat is due at once");
    assert!(!heartbeat.beat_if_due(2_000).unwrap(), "the next one waits for the period");
    heartbeat.set_fault(Some("wrench stream silent for 4 ms"));
    heartbeat.beat(3_000).unwrap();

    let first = beats.receive().unwrap().expect("first heartbeat");
    let first = first.payload();
    assert_eq!(first.service.as_str(), "controller");
    assert_eq!(first.pid, std::process::id());
    assert_eq!(first.state(), Some(ServiceState::Ready));
    assert_eq!((first.ticks, first.deadline_misses, first.max_tick_ns), (2, 2, 450_000));
    assert_eq!(first.mean_tick_ns, 285_000, "the mean of the ticks since the last heartbeat");
    let second = beats.receive().unwrap().expect("second heartbeat");
    let second = second.payload();
    assert_eq!(second.state(), Some(ServiceState::Degraded));
    assert_eq!(second.fault.as_str(), "wrench stream silent for 4 ms");
    assert_eq!(second.max_tick_ns, 0, "the maximum restarts with every heartbeat");
    assert_eq!(second.mean_tick_ns, 0, "and so does the mean");
    assert!(beats.receive().unwrap().is_none());
}

#[test]
fn a_call_without_a_server_says_so_instead_of_hanging() {
    use sandcell_ipc::port::CallError;
    let test = TestDomain::new("noserver");
    let node = create_node("supervisor", test.domain()).unwrap();
    let client = ROBOT_COMMAND.client(&node).unwrap();
    let error = client
        .call(DeviceRequest { request_id: 1, op: 1, arg: 0 }, Duration::from_millis(100))
        .unwrap_err();
    assert!(matches!(error, CallError::NoServer { .. }), "{error}");
    assert!(error.to_string().contains("sandcell/robot/command"), "{error}");
}
