//! A live cell moves only by its own processes: a stray process publishing joint commands into
//! a running quick cell (lockstep) does not move the robot (the simulator obeys the controller
//! only, its per-publisher counts show it, and it reports the stray in its heartbeat and log),
//! and the batch passes every face; `cellscope replay` refuses the live cell's domain, and its
//! joint commands whatever the flags. (The real-time case: `tests/end_to_end.rs`.)

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::cell::{CellDir, cell_command, faces_done, wait_for};
use common::spawn;
use common::stray::{Stray, sim_publishers};
use sandcell_ipc::msg::JobState;
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::HEARTBEAT;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::control;
use sandcell_supervisor::journal::Record;

fn cellscope(domain: &TestDomain, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_cellscope")).args(args).envs(domain.env()).output().unwrap()
}

#[test]
fn a_stray_publisher_and_a_replay_cannot_move_a_live_cells_robot() {
    let domain = TestDomain::new("stray");
    let cell = CellDir::new("stray");
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    wait_for("a face done", Duration::from_secs(300), || !faces_done(&cell.journal()).is_empty());
    // Paused at its next step, so that most faces are still to come when the stray starts (in
    // lockstep a quick face takes a fraction of a second); the paused cell's controller goes
    // on holding the robot, so its joint commands flow for the recording.
    let (ok, text) = cell_command(&domain, &config, &["pause"]);
    assert!(ok, "{text}");
    wait_for("paused", Duration::from_secs(120), || {
        control::cell_state(domain.domain(), Duration::from_secs(2))
            .is_ok_and(|s| s.state() == Some(JobState::Paused))
    });
    let state = control::cell_state(domain.domain(), Duration::from_secs(5)).unwrap();
    let pid_of = |name: &str| {
        state.services().iter().find(|s| s.name.as_str() == name).map(|s| s.pid).unwrap()
    };
    let (sim, controller) = (pid_of("sim"), pid_of("controller"));

    // A recording of the live cell's joint commands, replayed into it: refused.
    let dir = common::TempFolder::new(&format!("{}-strays", domain.name()));
    let file = dir.0.join("commands.mcap");
    let recorded = cellscope(
        &domain,
        &[
            "record",
            "-o",
            file.to_str().unwrap(),
            "--duration-s",
            "1",
            "sandcell/robot/joint_command",
        ],
    );
    assert!(recorded.status.success(), "{}", String::from_utf8_lossy(&recorded.stderr));
    let refused = cellscope(&domain, &["replay", file.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{text}");
    assert!(
        text.contains(&format!(
            "domain {:?} is live: cell {:?} runs there (its supervisor is pid {})",
            domain.name(),
            domain.name(),
            supervisor.pid()
        )) && text.contains("commands (sandcell/robot/joint_command)"),
        "{text}"
    );
    let refused = cellscope(&domain, &["replay", file.to_str().unwrap(), "--into-live-cell"]);
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{text}");
    assert!(
        text.contains(
            "sandcell/robot/joint_command command the cell: never replayed into a live cell"
        ) && text.contains("whatever the flags"),
        "{text}"
    );

    // A stray answering every tick with full torque, for two faces.
    let node = create_node("test", domain.domain()).unwrap();
    let beats = HEARTBEAT.receiver(&node, 256).unwrap();
    let me = std::process::id();
    let stray = Stray::start(&domain);
    let reported = format!("joint commands from an unknown publisher (pid {me}) ignored");
    let deadline = Instant::now() + Duration::from_secs(120);
    let mut seen = false;
    while !seen {
        assert!(Instant::now() < deadline, "no heartbeat of the simulator reported the stray");
        beats.wait(Duration::from_millis(100)).unwrap();
        while let Some(beat) = beats.receive().unwrap() {
            let beat = beat.payload();
            seen |= beat.pid == sim && beat.fault.as_str() == reported;
        }
    }
    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(ok, "{text}");
    let done = faces_done(&cell.journal()).len();
    assert!(done <= 11, "{done} faces done before the stray started");
    wait_for("two more faces done", Duration::from_secs(300), || {
        faces_done(&cell.journal()).len() >= done + 2
    });
    let sent = stray.stop();
    drop((beats, node));

    supervisor.wait_success(Duration::from_secs(600));
    let records = cell.journal();
    let done = faces_done(&records);
    assert_eq!(done.len(), 13, "every face of the watch box: {done:?}");
    assert!(done.iter().all(|(_, passed)| *passed), "{done:?}");
    assert!(
        !records.iter().any(|r| matches!(r, Record::Incident { .. })),
        "the stray caused no incident: {records:?}"
    );
    let (publishers, reports) = sim_publishers(&cell.0.join("state/logs/sim.log"), me);
    println!("the stray sent {sent} joint commands; the simulator counted {publishers:?}");
    assert_eq!(reports, 1, "the stray reported once in the simulator's log");
    let stray_count = publishers.iter().find(|p| p.0 == me).expect("the stray counted");
    assert!(!stray_count.1 && stray_count.2 > 0 && stray_count.2 <= sent, "{publishers:?}");
    let obeyed: Vec<_> = publishers.iter().filter(|p| p.1).collect();
    assert!(
        obeyed.len() == 1 && obeyed[0].0 == controller && obeyed[0].2 > 10_000,
        "only the controller obeyed: {publishers:?}"
    );
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
