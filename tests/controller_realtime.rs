//! The controller and the simulator as processes in realtime mode: 10 s of sanding, every
//! joint state answered within its tick. Alone in its test binary, so that the machine is idle
//! but for the cell's processes (cargo runs test binaries one after another). Ignored by
//! default: it needs a host that keeps a 1 kHz loop on time (`cargo test --test
//! controller_realtime -- --ignored`).

mod common;

use common::sand_one_face;
use sandcell_ipc::msg::SegmentOutcome;
use sandcell_ipc::testing::TestDomain;

#[test]
#[ignore = "needs a host that runs a 1 kHz loop without multi-millisecond stalls: on the 2-core \
            VM of docs/benchmarks.md the simulator stalls up to 8 ms, which trips the drives' \
            5 ms watchdog or the controller's 3 ms joint-state limit; run with --ignored"]
fn in_realtime_10_s_of_sanding_miss_fewer_than_0_1_percent_of_the_ticks() {
    let domain = TestDomain::new("ctlrt");
    let (finals, health) = sand_one_face(&domain, "realtime", 10.0);
    let health = health.expect("the controller's heartbeat");
    let missed = health.deadline_misses as f64 / health.ticks as f64;
    let sand = &finals[3];
    println!(
        "realtime: {} ticks, {} missed ({:.3} %), slowest tick {:.1} µs; sanding {:.1} s at {:.2} ± {:.2} N",
        health.ticks,
        health.deadline_misses,
        100.0 * missed,
        health.max_tick_ns as f64 / 1e3,
        sand.duration_s,
        sand.contact_force_mean_n,
        sand.contact_force_std_n
    );
    assert!(finals.iter().all(|r| r.outcome == SegmentOutcome::Completed.code()), "{finals:?}");
    assert!(sand.duration_s >= 10.0);
    assert!((sand.contact_force_mean_n + 25.0).abs() < 0.5, "{sand:?}");
    assert!(health.ticks > 15_000, "{health:?}");
    assert!(missed < 0.001, "missed {:.3} % of the ticks", 100.0 * missed);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
