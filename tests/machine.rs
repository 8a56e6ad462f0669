//! The machine's own devices in the whole cell: the gripper at the dock, the back plate, the
//! belt and the safety circuit, in lockstep, each event injected by the simulator at a seeded
//! moment (`sandcell probe drill … --when … --after-ms N`; `$SANDCELL_DRILL_SEED` picks N).
//!
//! An emergency stop in contact (no torque commanded after the tick the chain opened, nothing
//! non-finite, the drives braked, the face resumed and passed, counted once), the guard door
//! opened in motion and at rest, the air lost while the part is held, a converter fault in
//! contact, a belt that never reaches speed, a gripper that does not confirm, no part at the
//! dock. (A face against a stopped belt: `tests/inspection.rs`; the devices' own physics:
//! `services/sim/src/devices.rs`; bad machine configs: `supervisor/src/config`.)

mod common;

use std::process::Stdio;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::cell::{CellDir, cell_command};
use common::{Proc, spawn};
use sandcell_ipc::msg::{CommandMode, IoInput, drive_flags};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{IO_STATE, JOINT_COMMAND, JOINT_STATE};
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::Record;
use serde_json::Value;

/// One batch at a time: each uses both cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A moment from the seed (`$SANDCELL_DRILL_SEED`, else a fixed one) for the drill `tag`:
/// `lo..hi` ms, printed so that a failure can be run again at the same moment.
fn seeded_ms(tag: &str, lo: u32, hi: u32) -> u32 {
    let seed: u64 =
        std::env::var("SANDCELL_DRILL_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(20_261);
    // SplitMix64 of the seed and the tag.
    let mut z = tag.bytes().fold(seed, |h, b| h.wrapping_mul(31).wrapping_add(u64::from(b)));
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    let ms = lo + (z % u64::from(hi - lo)) as u32;
    println!("{tag}: drill at {ms} ms (SANDCELL_DRILL_SEED={seed})");
    ms
}

/// A quick cell of the test's own under its supervisor (`run --json`).
struct Cell {
    domain: TestDomain,
    dir: CellDir,
    supervisor: Proc,
    events: Vec<Value>,
}

impl Cell {
    /// Starts the quick cell (its config changed by `edit`), paused before the first step
    /// when `paused`.
    fn start(tag: &str, edit: impl FnOnce(String) -> String, paused: bool) -> Self {
        let domain = TestDomain::new(tag);
        let dir = CellDir::with(tag, edit);
        let config = dir.config();
        let mut args = vec!["run", "--json", "--config", &config];
        if paused {
            args.push("--paused");
        }
        let supervisor = spawn(&domain, "supervisor", &args);
        Self { domain, dir, supervisor, events: Vec::new() }
    }

    /// Reads the supervisor's events until one named `name` for which `matches` holds.
    fn until(&mut self, name: &str, timeout: Duration, matches: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            assert!(!left.is_zero(), "no {name} event within {timeout:?}: {:#?}", self.tail());
            let Some(event) = self.supervisor.try_json(left) else {
                let state = self.cell(&["state"]).1;
                panic!("no {name} event within {timeout:?}; {state}\n{:#?}", self.tail());
            };
            self.events.push(event.clone());
            if event["event"] == name && matches(&event) {
                return event;
            }
            assert!(
                event["event"] != "fault" && event["event"] != "batch_ended",
                "the batch ended waiting for {name}: {:#?}",
                self.tail()
            );
        }
    }

    fn tail(&self) -> &[Value] {
        &self.events[self.events.len().saturating_sub(25)..]
    }

    /// `sandcell probe drill ARGS…` in the cell's domain.
    fn drill(&self, args: &[&str]) {
        let mut command = std::process::Command::new(env!("CARGO_BIN_EXE_sandcell"));
        command.args(["probe", "drill"]).args(args).envs(self.domain.env());
        let out = command.stderr(Stdio::piped()).output().unwrap();
        assert!(
            out.status.success(),
            "drill {args:?}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// `sandcell cell ARGS…` of this cell: (success, output).
    fn cell(&self, args: &[&str]) -> (bool, String) {
        cell_command(&self.domain, &self.dir.config(), args)
    }

    /// `sandcell cell ARGS…`, which must succeed (retried for 10 s: a drill takes effect at
    /// the simulator's next tick, and the supervisor sees it at its next look).
    fn cell_ok(&self, args: &[&str]) -> String {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let (ok, out) = self.cell(args);
            if ok {
                return out;
            }
            assert!(Instant::now() < deadline, "cell {args:?} refused: {out}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// The state `sandcell cell state` prints.
    fn state(&self) -> String {
        let (ok, out) = self.cell(&["state"]);
        assert!(ok, "{out}");
        out
    }

    /// Ends the batch (abort), waits for the supervisor and checks that nothing is left.
    fn finish(mut self) -> Vec<Record> {
        self.cell_ok(&["abort"]);
        let status = self.supervisor.wait_exit(Duration::from_secs(120));
        assert!(!status.success(), "an aborted batch ends unfinished");
        let records = self.dir.journal();
        assert!(
            self.domain.domain().leftovers().is_empty(),
            "{:?}",
            self.domain.domain().leftovers()
        );
        records
    }
}

/// The face of the newest `face_attempt` event.
fn current_face(events: &[Value]) -> u64 {
    events
        .iter()
        .rev()
        .find(|e| e["event"] == "face_attempt")
        .and_then(|e| e["face"]["id"].as_u64())
        .expect("a face was begun")
}

fn inspected_passed(face: u64) -> impl Fn(&Value) -> bool {
    move |e| e["face"]["id"].as_u64() == Some(face) && e["passed"] == true
}

/// Every joint state and joint command of the cell, received on a thread of the test.
struct Observer {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Observed>,
}

#[derive(Default)]
struct Observed {
    /// (seq, tick, drive flags, every value finite) of each joint state.
    states: Vec<(u64, u64, u32, bool)>,
    /// (seq, tick, torque mode, every value finite) of each joint command.
    commands: Vec<(u64, u64, bool, bool)>,
    /// (cell time ns, the emergency-stop chain closed) of each I/O state.
    chain: Vec<(u64, bool)>,
}

impl Observer {
    fn start(domain: &TestDomain) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let (flag, domain) = (stop.clone(), domain.domain().clone());
        let (ready_tx, ready) = std::sync::mpsc::channel();
        let thread = std::thread::spawn(move || {
            let node = create_node("test-observer", &domain).unwrap();
            let states = JOINT_STATE.receiver(&node, 1024).unwrap();
            let commands = JOINT_COMMAND.receiver(&node, 1024).unwrap();
            let io = IO_STATE.receiver(&node, 512).unwrap();
            ready_tx.send(()).unwrap();
            let mut seen = Observed::default();
            while !flag.load(Ordering::Relaxed) {
                states.wait(Duration::from_millis(1)).unwrap();
                while let Some(s) = states.receive().unwrap() {
                    let s = s.payload();
                    let finite = s.q.iter().chain(&s.qd).chain(&s.tau).all(|v| v.is_finite());
                    seen.states.push((s.stamp.seq, s.tick, s.drive_flags, finite));
                }
                while let Some(s) = io.receive().unwrap() {
                    let s = s.payload();
                    seen.chain.push((s.stamp.cell_time_ns, s.input(IoInput::EstopClosed)));
                }
                while let Some(c) = commands.receive().unwrap() {
                    let c = c.payload();
                    let torque = c.mode() == Some(CommandMode::Torque);
                    seen.commands.push((
                        c.stamp.seq,
                        c.tick,
                        torque,
                        c.tau.iter().all(|v| v.is_finite()),
                    ));
                }
            }
            seen
        });
        ready.recv_timeout(Duration::from_secs(20)).expect("the observer started");
        Self { stop, thread }
    }

    fn end(self) -> Observed {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.join().expect("the observer")
    }
}

fn incidents<'a>(records: &'a [Record], service: &str) -> Vec<&'a str> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Incident { service: s, what, .. } if s == service => Some(what.as_str()),
            _ => None,
        })
        .collect()
}

/// How often the part's face `face` was journalled done.
fn done_count(records: &[Record], face: u64) -> usize {
    records
        .iter()
        .filter(|r| matches!(r, Record::FaceDone { face: f, .. } if u64::from(*f) == face))
        .count()
}

#[test]
fn an_emergency_stop_in_contact_cuts_the_torque_and_the_face_resumes_after_reset_and_resume() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut cell = Cell::start("estop", |t| t, false);
    cell.until("part_taken", Duration::from_secs(120), |_| true);
    let observer = Observer::start(&cell.domain);
    let after = seeded_ms("estop", 300, 4000).to_string();
    cell.drill(&["estop-open", "--when", "in-contact", "--after-ms", &after]);
    let stop = cell.until("safety_stop", Duration::from_secs(300), |_| true);
    assert!(stop["reason"].as_str().unwrap().contains("emergency stop"), "{stop}");
    let face = current_face(&cell.events);
    let state = cell.state();
    assert!(state.starts_with("safe_stop") && state.contains("emergency-stop chain"), "{state}");
    assert!(state.contains("io: in:") && !state.contains("estop_closed"), "{state}");

    // Nothing ends the stop while the chain is open; reset first, then resume.
    let (resumed, why) = cell.cell(&["resume"]);
    assert!(!resumed && why.contains("not reset"), "{why}");
    let (reset, why) = cell.cell(&["reset"]);
    assert!(!reset && why.contains("chain"), "{why}");
    cell.drill(&["estop-close"]);
    cell.cell_ok(&["reset"]);
    cell.cell_ok(&["resume"]);
    cell.until("safety_cleared", Duration::from_secs(60), |_| true);
    cell.until("recovered", Duration::from_secs(60), |_| true);
    cell.until("inspected", Duration::from_secs(300), inspected_passed(face));
    let seen = observer.end();
    let records = cell.finish();

    // The tick the chain opened: the first state the drives reported without torque.
    let opened = seen
        .states
        .iter()
        .find(|s| s.2 & drive_flags::SAFE_TORQUE_OFF != 0)
        .map(|s| s.1)
        .expect("the drives reported safe torque off");
    // The tick the chain closed again (lockstep: a tick is 1 ms of cell time).
    let closed = seen
        .chain
        .iter()
        .find(|(ns, closed)| *closed && ns / 1_000_000 > opened)
        .map(|(ns, _)| ns / 1_000_000)
        .expect("the chain was closed again");
    // While it was open, every command braked.
    let during: Vec<_> = seen.commands.iter().filter(|c| (opened..closed).contains(&c.1)).collect();
    assert!(!during.is_empty(), "commands were seen while the chain was open");
    assert!(
        during.iter().all(|c| !c.2),
        "a torque command after tick {opened}, the chain closed at {closed}: {:?}",
        during.iter().find(|c| c.2)
    );
    // Seen without a gap: every command the controller sent in that time was checked.
    assert!(during.windows(2).all(|w| w[1].0 == w[0].0 + 1), "commands were missed");
    assert!(seen.states.iter().all(|s| s.3), "a non-finite joint state");
    assert!(seen.commands.iter().all(|c| c.3), "a non-finite joint command");
    assert!(
        seen.states
            .iter()
            .filter(|s| (opened..closed).contains(&s.1))
            .all(|s| s.2 & drive_flags::BRAKED != 0 && s.2 & drive_flags::SAFE_TORQUE_OFF != 0),
        "the drives were braked without torque while the chain was open"
    );
    // Journalled, and the face counted once, on its first attempt.
    assert!(incidents(&records, "safety").iter().any(|w| w.contains("emergency stop")));
    assert_eq!(done_count(&records, face), 1, "{records:?}");
    let attempts: Vec<u32> = records
        .iter()
        .filter_map(|r| match r {
            Record::Inspected { face: f, attempt, .. } if u64::from(*f) == face => Some(*attempt),
            _ => None,
        })
        .collect();
    assert_eq!(attempts, [1], "judged once, on its first attempt: {attempts:?}");
}

#[test]
fn the_guard_door_opened_in_motion_stops_and_at_rest_pauses_until_it_is_closed() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut cell = Cell::start("door", |t| t, false);
    cell.until("part_taken", Duration::from_secs(120), |_| true);
    // Well within the shortest move (a 45° turn of θ2 takes half a second).
    let after = seeded_ms("door-motion", 20, 200).to_string();
    cell.drill(&["door-open", "--when", "moving", "--after-ms", &after]);
    let stop = cell.until("safety_stop", Duration::from_secs(120), |_| true);
    assert!(stop["reason"].as_str().unwrap().contains("guard door"), "{stop}");
    cell.drill(&["door-close"]);
    // The panel's reset button this time.
    cell.drill(&["press-reset"]);
    cell.cell_ok(&["resume"]);
    cell.until("recovered", Duration::from_secs(60), |_| true);

    // At rest (the model being built after the last view): the cell pauses, and only a
    // closed door lets it go on.
    cell.until("scan_view", Duration::from_secs(300), |e| {
        e["view"] == e["views"].as_u64().unwrap() - 1
    });
    cell.drill(&["door-open"]);
    let held = cell.until("held", Duration::from_secs(300), |_| true);
    assert!(held["reason"].as_str().unwrap().contains("guard door is open"), "{held}");
    let state = cell.state();
    assert!(state.starts_with("paused") && state.contains("guard door"), "{state}");
    let (resumed, why) = cell.cell(&["resume"]);
    assert!(!resumed && why.contains("guard door is open"), "{why}");
    cell.drill(&["door-close"]);
    cell.cell_ok(&["resume"]);
    cell.until("inspected", Duration::from_secs(300), |e| e["passed"] == true);
    let records = cell.finish();
    let safety = incidents(&records, "safety");
    assert!(safety.iter().any(|w| w.contains("guard door")), "{safety:?}");
    let paused = incidents(&records, "supervisor");
    assert!(paused.iter().any(|w| w.contains("guard door is open")), "{paused:?}");
}

#[test]
fn the_air_lost_while_holding_the_part_stops_the_cell_until_it_is_back_and_reset() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut cell = Cell::start("air", |t| t, false);
    cell.until("part_taken", Duration::from_secs(120), |_| true);
    let after = seeded_ms("air", 100, 3000).to_string();
    // Any state: without air the gripper may not hold the part.
    cell.drill(&["air-lost", "--after-ms", &after]);
    let stop = cell.until("safety_stop", Duration::from_secs(120), |_| true);
    assert!(stop["reason"].as_str().unwrap().contains("air pressure"), "{stop}");
    let (reset, why) = cell.cell(&["reset"]);
    assert!(!reset && why.contains("air"), "{why}");
    cell.drill(&["air-back"]);
    cell.cell_ok(&["reset"]);
    cell.cell_ok(&["resume"]);
    cell.until("recovered", Duration::from_secs(60), |_| true);
    cell.until("inspected", Duration::from_secs(300), |e| e["passed"] == true);
    let records = cell.finish();
    assert!(incidents(&records, "safety").iter().any(|w| w.contains("air pressure")));
}

#[test]
fn a_converter_fault_in_contact_retracts_and_the_face_resumes_once_the_fault_is_reset() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut cell = Cell::start("beltfault", |t| t, false);
    cell.until("part_taken", Duration::from_secs(120), |_| true);
    let after = seeded_ms("beltfault", 200, 4000).to_string();
    cell.drill(&["belt-fault", "--code", "7", "--when", "in-contact", "--after-ms", &after]);
    let fault = cell.until("belt_fault", Duration::from_secs(300), |_| true);
    assert_eq!(fault["code"], 7, "{fault}");
    let face = current_face(&cell.events);
    cell.until("safe_stop", Duration::from_secs(60), |_| true);
    // No operator needed: the fault is reset on recovery and the face done again.
    cell.until("recovered", Duration::from_secs(60), |_| true);
    cell.until("inspected", Duration::from_secs(300), inspected_passed(face));
    let records = cell.finish();
    let belt = incidents(&records, "sim");
    assert!(belt.iter().any(|w| w.contains("faulted (code 7)")), "{belt:?}");
    assert!(belt.iter().any(|w| w.contains("fault 7 reset")), "{belt:?}");
    assert_eq!(done_count(&records, face), 1);
}

#[test]
fn a_belt_that_never_reaches_speed_keeps_the_face_off_it_with_the_reason() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // A converter that would take ten minutes to ramp up; the job waits 2 s.
    let sim = std::env::temp_dir().join(format!("sandcell-slowbelt-{}.toml", std::process::id()));
    let quick = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("cells/quick/sim.toml"),
    )
    .unwrap();
    std::fs::write(&sim, format!("{quick}\n[converter]\nramp-s = 600.0\n")).unwrap();
    let quick_sim = format!("\"{}/cells/quick/sim.toml\"", env!("CARGO_MANIFEST_DIR"));
    let slow_sim = format!("{:?}", sim.display().to_string());
    let mut cell = Cell::start(
        "slowbelt",
        |t| {
            assert!(t.contains(&quick_sim), "the quick cell names its simulator's config");
            let t = t.replace(&quick_sim, &slow_sim);
            format!("{t}\n[machine]\nbelt-start-timeout-ms = 2000\n")
        },
        false,
    );
    let held = cell.until("held", Duration::from_secs(300), |_| true);
    let reason = held["reason"].as_str().unwrap().to_owned();
    assert!(reason.contains("did not reach 50.0 Hz within 2000 ms"), "{reason}");
    assert!(cell.state().contains("belt: running up"), "{}", cell.state());
    let records = cell.finish();
    let _ = std::fs::remove_file(&sim);
    assert!(
        !records.iter().any(|r| matches!(r, Record::Sanded { .. })),
        "no face was sanded: {records:?}"
    );
    assert!(incidents(&records, "supervisor").iter().any(|w| w.contains("did not reach")));
}

#[test]
fn a_gripper_that_does_not_confirm_and_a_missing_part_leave_the_object_unstarted() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut cell = Cell::start(
        "gripper",
        |t| format!("{t}\n[machine]\npart-timeout-s = 2.0\ngripper-timeout-ms = 500\n"),
        true,
    );
    cell.until("paused", Duration::from_secs(120), |_| true);
    cell.drill(&["gripper-jam"]);
    cell.cell_ok(&["resume"]);
    let held = cell.until("held", Duration::from_secs(120), |_| true);
    let reason = held["reason"].as_str().unwrap();
    assert!(reason.contains("gripper did not report closed within 500 ms"), "{reason}");
    assert!(cell.state().contains("not started"), "{}", cell.state());

    // Freed, but no part comes to the dock any more.
    cell.drill(&["gripper-free"]);
    cell.drill(&["feeder-off"]);
    // The jammed gripper stayed open; the resume waits for cycle start, which no one presses
    // for the part on the dock now.
    cell.cell_ok(&["resume"]);
    let held = cell.until("held", Duration::from_secs(120), |_| true);
    let reason = held["reason"].as_str().unwrap();
    assert!(reason.contains("not started") && reason.contains("within 2 s"), "{reason}");
    cell.drill(&["feeder-on"]);
    cell.cell_ok(&["resume"]);
    cell.until("part_taken", Duration::from_secs(120), |_| true);
    let started = cell.events.iter().filter(|e| e["event"] == "part_taken").count();
    assert_eq!(started, 1, "the object started once, when its part was taken");
    let records = cell.finish();
    let paused = incidents(&records, "supervisor");
    assert_eq!(paused.len(), 2, "{paused:?}");
}

#[test]
fn a_part_lost_from_the_gripper_is_a_safe_stop_and_the_robot_goes_back_to_the_dock_for_it() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut cell =
        Cell::start("partlost", |t| format!("{t}\n[machine]\npart-timeout-s = 2.0\n"), false);
    cell.until("part_taken", Duration::from_secs(120), |_| true);
    // The gripper's closed sensor goes off while the part touches the belt: the cell finds the
    // part lost before it inspects the face.
    cell.drill(&["gripper-sensor-off", "--when", "in-contact"]);
    let stop = cell.until("safe_stop", Duration::from_secs(300), |e| {
        e["why"].as_str().is_some_and(|w| w.contains("does not hold the part"))
    });
    assert_eq!(stop["state"], "inspecting", "{stop}");
    // Back at the dock the gripper is opened to take the part again; closed on it, it does not
    // report closed while its sensor is off.
    let held = cell.until("held", Duration::from_secs(120), |_| true);
    let reason = held["reason"].as_str().unwrap();
    assert!(reason.contains("the gripper did not report closed"), "{reason}");
    // The sensor mended, the part held is kept, scanned again and sanded.
    cell.drill(&["gripper-sensor-back"]);
    cell.cell_ok(&["resume"]);
    cell.until("inspected", Duration::from_secs(300), |e| e["passed"] == true);
    let records = cell.finish();
    let lost = incidents(&records, "supervisor");
    assert!(
        lost.iter().any(|w| w.contains("does not hold the part before inspecting")),
        "{lost:?}"
    );
    let started = records.iter().filter(|r| matches!(r, Record::ObjectStarted { .. })).count();
    assert_eq!(started, 1, "the object is the same part, started once: {records:?}");
}
