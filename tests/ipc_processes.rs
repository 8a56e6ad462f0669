//! The wire contract across real processes: streams, large clouds, domain isolation, cleanup.

mod common;

use std::process::Stdio;
use std::time::Duration;

use common::{shm_bytes_used, spawn, spawn_with};
use sandcell_ipc::testing::TestDomain;

#[test]
fn ten_thousand_wrench_samples_at_1khz_arrive_in_order_without_a_gap() {
    let domain = TestDomain::new("stream");
    let mut listener = spawn(&domain, "listener", &["probe", "listen", "--count", "10000"]);
    listener.wait_ready();
    let mut streamer =
        spawn(&domain, "streamer", &["probe", "stream", "--count", "10000", "--rate-hz", "1000"]);
    let sent = streamer.json(Duration::from_secs(60));
    let received = listener.json(Duration::from_secs(60));
    streamer.wait_success(Duration::from_secs(10));
    listener.wait_success(Duration::from_secs(10));

    assert_eq!(sent["sent"], 10_000);
    assert_eq!(received["received"], 10_000, "{received}");
    assert_eq!(received["first_seq"], 1, "{received}");
    assert_eq!(received["last_seq"], 10_000, "{received}");
    assert_eq!(received["gaps"], 0, "{received}");
    assert_eq!(received["out_of_order"], 0, "{received}");
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

#[test]
fn a_two_million_point_cloud_reaches_three_processes_intact_from_one_copy() {
    const POINTS: u64 = 2_000_000;
    const CLOUD_BYTES: u64 = POINTS * 16;
    let domain = TestDomain::new("cloud");
    let mut receivers: Vec<_> = (0..3)
        .map(|i| spawn(&domain, &format!("receiver {i}"), &["probe", "cloud-recv"]))
        .collect();
    for receiver in &receivers {
        receiver.wait_ready();
    }
    let shm_before = shm_bytes_used(&domain);
    let mut sender = spawn_with(
        &domain,
        "sender",
        &["probe", "cloud-send", "--points", "2000000", "--hold-until-stdin-closes"],
        Stdio::piped(),
    );
    let sent = sender.json(Duration::from_secs(60));
    for receiver in &mut receivers {
        let got = receiver.json(Duration::from_secs(60));
        assert_eq!(got["points"], POINTS, "{}: {got}", receiver.name);
        assert_eq!(got["checksum"], sent["checksum"], "{}: {got}", receiver.name);
        receiver.wait_success(Duration::from_secs(10));
    }

    // The sender built the cloud in shared memory: its private memory holds no copy of it.
    let anon = sent["rss_anon_kib"].as_u64().unwrap() * 1024;
    assert!(anon < CLOUD_BYTES / 4, "sender's private memory {anon} B holds a copy of the cloud");
    // One copy in shared memory for three subscribers, not one each.
    let shm_cloud = shm_bytes_used(&domain) - shm_before;
    assert!(
        shm_cloud > CLOUD_BYTES * 9 / 10 && shm_cloud < CLOUD_BYTES + CLOUD_BYTES / 2,
        "shared memory holds {shm_cloud} B for a {CLOUD_BYTES} B cloud and 3 subscribers"
    );

    sender.close_stdin();
    sender.wait_success(Duration::from_secs(10));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

#[test]
fn two_domains_side_by_side_do_not_see_each_other() {
    let a = TestDomain::new("sidea");
    let b = TestDomain::new("sideb");
    let mut listener_a = spawn(&a, "listener a", &["probe", "listen", "--count", "500"]);
    let mut listener_b = spawn(
        &b,
        "listener b",
        &["probe", "listen", "--count", "500", "--idle-timeout-ms", "1500"],
    );
    listener_a.wait_ready();
    listener_b.wait_ready();
    let mut streamer = spawn(&a, "streamer a", &["probe", "stream", "--count", "500"]);
    streamer.wait_success(Duration::from_secs(30));

    let got_a = listener_a.json(Duration::from_secs(30));
    let got_b = listener_b.json(Duration::from_secs(30));
    assert_eq!(got_a["received"], 500, "{got_a}");
    assert_eq!(got_b["received"], 0, "domain b saw domain a's samples: {got_b}");
    listener_a.wait_success(Duration::from_secs(10));
    listener_b.wait_success(Duration::from_secs(10));
    for domain in [&a, &b] {
        assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
    }
}

#[test]
fn sigterm_stops_a_process_cleanly_and_it_leaves_nothing_behind() {
    let domain = TestDomain::new("term");
    let mut listener = spawn(&domain, "listener", &["probe", "listen", "--count", "1000000000"]);
    listener.wait_ready();
    assert!(!domain.domain().leftovers().is_empty(), "the running listener has resources");
    // SAFETY: plain syscall; the pid is the child this test started and has not reaped.
    let rc = unsafe { libc::kill(listener.pid() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(rc, 0);
    let summary = listener.json(Duration::from_secs(10));
    assert_eq!(summary["received"], 0, "{summary}");
    listener.wait_success(Duration::from_secs(10));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
