//! `sandcell run` as a user starts it: a whole (quick) batch through every real service, the
//! operator's commands on the way, the supervisor killed with SIGKILL (no service outlives it)
//! and started again (it resumes from the journal; every face passes exactly once); a second
//! supervisor of a running cell refused while an unrelated cell runs beside it; bad configs
//! refused by `sandcell config check` with the key named.

mod common;

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::cell::{CellDir, alive, cell_command, faces_done, wait_for};
use common::spawn;
use sandcell_ipc::msg::{Health, JobState};
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::control;
use sandcell_supervisor::journal::Record;

#[test]
fn a_batch_survives_operator_commands_and_a_killed_supervisor_and_every_face_passes_once() {
    let domain = TestDomain::new("batch");
    let cell = CellDir::new("batch");
    let config = cell.config();
    let supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);

    // Two faces done, then the operator pauses, tries a swap, and resumes.
    wait_for("two faces done", Duration::from_secs(300), || faces_done(&cell.journal()).len() >= 2);
    let (ok, text) = cell_command(&domain, &config, &["pause"]);
    assert!(ok, "{text}");
    wait_for("paused", Duration::from_secs(120), || {
        control::cell_state(domain.domain(), Duration::from_secs(2))
            .is_ok_and(|s| s.state() == Some(JobState::Paused))
    });
    let (ok, text) = cell_command(&domain, &config, &["swap", "sensor", "netft"]);
    assert!(!ok, "{text}");
    assert!(
        text.contains("real time") || text.contains("contact"),
        "a refusal with its reason: {text}"
    );
    let (ok, text) = cell_command(&domain, &config, &["swap", "gripper", "sim"]);
    assert!(!ok && text.contains("unknown device \"gripper\""), "{text}");
    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(ok && text.contains("resumed"), "{text}");

    // Three more faces, then SIGKILL: no service may outlive the supervisor by more than 1 s.
    wait_for("five faces done", Duration::from_secs(300), || {
        faces_done(&cell.journal()).len() >= 5
    });
    let state = control::cell_state(domain.domain(), Duration::from_secs(5)).unwrap();
    let pids: BTreeMap<String, u32> =
        state.services().iter().map(|s| (s.name.as_str().to_owned(), s.pid)).collect();
    assert_eq!(pids.len(), 6, "the quick cell's five and the recorder: {pids:?}");
    assert!(pids.values().all(|p| *p != 0 && alive(*p)), "{pids:?}");
    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(supervisor.pid() as libc::pid_t, libc::SIGKILL) }, 0);
    let killed = Instant::now();
    wait_for("no service left", Duration::from_secs(1), || pids.values().all(|p| !alive(*p)));
    println!(
        "every service gone {} ms after the supervisor's SIGKILL",
        killed.elapsed().as_millis()
    );
    let first_pid = supervisor.pid();
    drop(supervisor);

    // Started again: the killed supervisor's locks went with it; it resumes the batch from the
    // journal and finishes it.
    let mut again = spawn(&domain, "supervisor", &["run", "--config", &config]);
    again.wait_success(Duration::from_secs(600));
    let records = cell.journal();
    assert_eq!(writers(&records), [first_pid, again.pid()], "one writer at a time");
    assert!(records.iter().any(|r| matches!(r, Record::Resumed { object: 0, .. })));
    // Every face once (by where it is on the part: the re-scan after the resume may number
    // the faces otherwise).
    cell.assert_watch_box_batch_done();
    // Across the resume every face's attempts count 1, 2, … once each.
    let mut known = Vec::new();
    let mut attempts: BTreeMap<usize, Vec<u32>> = BTreeMap::new();
    for r in &records {
        if let Record::Inspected { attempt, geometry, .. } = r {
            let g = geometry.as_ref().expect("this build journals where a face is");
            attempts.entry(common::cell::part_face(g, &mut known)).or_default().push(*attempt);
        }
    }
    for (face, list) in &attempts {
        let expected: Vec<u32> = (1..=list.len() as u32).collect();
        assert_eq!(list, &expected, "face {face}");
    }
    assert!(matches!(records.last(), Some(Record::BatchEnded { how, .. }) if how == "done"));
    let sanded: Vec<f64> = records
        .iter()
        .filter_map(|r| match r {
            Record::Sanded { force_mean_n, .. } => Some(*force_mean_n),
            _ => None,
        })
        .collect();
    assert!(sanded.iter().all(|f| (f + 25.0).abs() < 1.0), "{sanded:?}");
}

/// The pid of every process that opened the journal, in order.
fn writers(records: &[Record]) -> Vec<u32> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Opened { writer, .. } => Some(writer.pid),
            _ => None,
        })
        .collect()
}

#[test]
fn a_second_supervisor_of_a_running_cell_is_refused_and_an_unrelated_cell_runs_beside_it() {
    let domain = TestDomain::new("first");
    let cell = CellDir::new("first");
    let config = cell.config();
    let mut first = spawn(&domain, "supervisor", &["run", "--config", &config]);
    // Another cell, with a domain and a state folder of its own, at the same time.
    let beside_domain = TestDomain::new("beside");
    let beside = CellDir::new("beside");
    let mut beside_run = spawn(&beside_domain, "beside", &["run", "--config", &beside.config()]);
    wait_for("a face done", Duration::from_secs(300), || !faces_done(&cell.journal()).is_empty());
    let refusal_timeout = Duration::from_secs(60);

    // The same config again.
    let (ok, text) = common::cell::run_to_end(&domain, &config, refusal_timeout);
    let pid = first.pid();
    assert!(!ok, "{text}");
    assert!(
        text.contains(&format!("cell {:?} is run by pid {pid} since ", domain.name()))
            && text.contains("`sandcell cell state --config ")
            && text.trim_end().ends_with("stop it first"),
        "{text}"
    );
    // Another domain, the same state folder (so the same journal).
    let other_domain = TestDomain::new("samedir");
    let (ok, text) = common::cell::run_to_end(&other_domain, &config, refusal_timeout);
    assert!(!ok && text.contains("shares its state folder"), "{text}");
    assert!(text.contains(&format!("pid {pid} since ")), "{text}");
    // The same domain, another state folder.
    let elsewhere = CellDir::new("elsewhere");
    let (ok, text) = common::cell::run_to_end(&domain, &elsewhere.config(), refusal_timeout);
    assert!(!ok && text.contains("shares its domain"), "{text}");
    assert!(
        !elsewhere.0.join("state/logs").exists()
            && !elsewhere.0.join("state/journal.jsonl").exists(),
        "refused before its log or journal was opened"
    );

    // Neither cell noticed.
    first.wait_success(Duration::from_secs(600));
    beside_run.wait_success(Duration::from_secs(600));
    cell.assert_watch_box_batch_done();
    assert_eq!(writers(&cell.journal()), [pid], "one writer");
    beside.assert_watch_box_batch_done();
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

#[test]
fn an_unfinished_batch_is_not_resumed_in_a_changed_cell_and_is_once_the_change_is_undone() {
    let domain = TestDomain::new("changed");
    let cell = CellDir::new("changed");
    let config = cell.config();
    // The object from a file of the test's own, to edit it later.
    let repo_object = Path::new(env!("CARGO_MANIFEST_DIR")).join("objects/watch_box.toml");
    let object = cell.0.join("watch_box.toml");
    let object_text = std::fs::read_to_string(&repo_object).unwrap();
    std::fs::write(&object, &object_text).unwrap();
    let file = cell.0.join("cell.toml");
    let original = std::fs::read_to_string(&file)
        .unwrap()
        .replace(&repo_object.display().to_string(), &object.display().to_string());
    std::fs::write(&file, &original).unwrap();

    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    wait_for("three faces done", Duration::from_secs(300), || {
        faces_done(&cell.journal()).len() >= 3
    });
    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(supervisor.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    assert!(!supervisor.wait_exit(Duration::from_secs(120)).success(), "stopped unfinished");
    let stopped = faces_done(&cell.journal());

    // Another object in the config: refused, naming the key, before anything starts.
    let hex_box = repo_object.with_file_name("hex_box.toml");
    std::fs::write(
        &file,
        original.replace(&object.display().to_string(), &hex_box.display().to_string()),
    )
    .unwrap();
    let (ok, text) = common::cell::run_to_end(&domain, &config, Duration::from_secs(60));
    assert!(!ok, "{text}");
    assert!(
        text.contains("the cell changed since its unfinished batch began")
            && text.contains(&format!(
                "batch.object-file was \"{}\", is \"{}\"",
                object.display(),
                hex_box.display()
            ))
            && text.contains("`sandcell run --new-batch` starts over"),
        "{text}"
    );
    // The object's file edited in place: refused too.
    std::fs::write(&file, &original).unwrap();
    std::fs::write(&object, format!("{object_text}\n# edited\n")).unwrap();
    let (ok, text) = common::cell::run_to_end(&domain, &config, Duration::from_secs(60));
    assert!(!ok, "{text}");
    assert!(
        text.contains(&format!(
            "{} (batch.object-file) changed since the batch began",
            object.display()
        )),
        "{text}"
    );
    let records = cell.journal();
    assert_eq!(faces_done(&records), stopped, "nothing done in the changed cell");
    assert!(!records.iter().any(|r| matches!(r, Record::Resumed { .. })), "not resumed");

    // The change undone: the batch resumes and finishes, every face once.
    std::fs::write(&object, &object_text).unwrap();
    let mut again = spawn(&domain, "supervisor", &["run", "--config", &config]);
    again.wait_success(Duration::from_secs(600));
    cell.assert_watch_box_batch_done();
    assert!(cell.journal().iter().any(|r| matches!(r, Record::Resumed { .. })));
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// A line of the cell-state text without the heartbeat's age, which changes between two looks.
/// A line of the cell state without what changes from one look to the next: a service's
/// heartbeat age, the panel's buttons (the feeder presses cycle start every second while a
/// part waits at the dock).
fn steady(line: &str) -> String {
    if line.starts_with("io: ") {
        return line.replace(" cycle_start", "").replace(" reset", "");
    }
    match (line.find(" heartbeat "), line.find("  restarts ")) {
        (Some(a), Some(b)) if a < b => format!("{}{}", &line[..a], &line[b..]),
        _ => line.to_owned(),
    }
}

#[test]
fn sandcell_cell_state_and_cellscope_state_print_one_cell_state_text() {
    let domain = TestDomain::new("cellstate");
    let cell = CellDir::new("cellstate");
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config, "--paused"]);
    wait_for("paused with every service healthy", Duration::from_secs(120), || {
        control::cell_state(domain.domain(), Duration::from_secs(2)).is_ok_and(|s| {
            s.state() == Some(JobState::Paused)
                && !s.services().is_empty()
                && s.services().iter().all(|h| h.health() == Some(Health::Healthy))
        })
    });
    let (ok, sandcell) = cell_command(&domain, &config, &["state"]);
    assert!(ok, "{sandcell}");
    let cellscope = Command::new(env!("CARGO_BIN_EXE_cellscope"))
        .args(["state", "--once"])
        .envs(domain.env())
        .output()
        .unwrap();
    assert!(cellscope.status.success(), "{}", String::from_utf8_lossy(&cellscope.stderr));
    let cellscope = String::from_utf8_lossy(&cellscope.stdout).into_owned();
    let state = control::cell_state(domain.domain(), Duration::from_secs(2)).unwrap();
    println!("{sandcell}");

    // The same text from both tools, the one of `CellState::describe`.
    let lines = |text: &str| text.trim_end().lines().map(steady).collect::<Vec<_>>();
    assert_eq!(lines(&sandcell), lines(&cellscope));
    assert_eq!(lines(&sandcell), lines(&state.describe()));
    let text = lines(&sandcell);
    assert!(text[0].starts_with("paused: object 1/1, face - ("), "{sandcell}");
    // The I/O module and the belt at power-on: the gripper open at the dock (the feeder's part
    // on it, or soon), the safety circuit closed, no output set, the belt stopped.
    assert!(text[1].starts_with("io: in: gripper_open "), "{sandcell}");
    assert!(text[1].ends_with("air_ok estop_closed door_closed; out: -"), "{sandcell}");
    assert_eq!(text[2], "belt: stopped, 0.0 Hz", "{sandcell}");
    assert_eq!(text.len(), 3 + state.services().len(), "{sandcell}");
    for (line, service) in text[3..].iter().zip(state.services()) {
        let words: Vec<&str> = line.split_whitespace().collect();
        assert_eq!(words[..4], [service.name.as_str(), "healthy", "pid", &service.pid.to_string()]);
        assert!(line.ends_with(&format!("restarts {}", service.restarts)), "{line}");
    }
    assert!(sandcell.contains(" ms  restarts "), "heartbeat ages: {sandcell}");

    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(supervisor.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    supervisor.wait_exit(Duration::from_secs(60));
}

#[test]
fn config_check_names_the_bad_key_the_wrong_type_and_the_missing_file() {
    let cell = CellDir::new("check");
    let good = std::fs::read_to_string(cell.0.join("cell.toml")).unwrap();
    let check = |text: &str| {
        let path = cell.0.join("bad.toml");
        std::fs::write(&path, text).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_sandcell"))
            .args(["config", "check"])
            .arg(&path)
            .output()
            .unwrap();
        (
            out.status.success(),
            format!(
                "{}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ),
        )
    };
    let (ok, text) = check(&good);
    assert!(ok && text.contains("ok (5 services, 1 objects, lockstep clock)"), "{text}");
    let cases = [
        (
            good.replace("objects = 1", "objects = 1\nspeed = 2"),
            vec!["bad.toml", "unknown field `speed`", "object-file"],
        ),
        (
            good.replace("objects = 1", "objects = \"one\""),
            vec!["bad.toml", "invalid type", "objects"],
        ),
        (
            good.replace("watch_box.toml", "no_such_box.toml"),
            vec!["batch.object-file", "no_such_box.toml"],
        ),
        (
            good.replace("clock = \"lockstep\"", "clock = \"fast\""),
            vec!["unknown variant `fast`", "lockstep", "realtime"],
        ),
    ];
    for (text, expected) in cases {
        let (ok, out) = check(&text);
        assert!(!ok, "accepted: {text}");
        for part in expected {
            assert!(out.contains(part), "{out:?} lacks {part:?}");
        }
    }
}

#[test]
fn the_controller_killed_while_sanding_is_restarted_and_the_face_is_resumed_not_skipped() {
    let domain = TestDomain::new("ctlkill");
    let cell = CellDir::new("ctlkill");
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    let node = sandcell_ipc::runtime::create_node("test-observer", domain.domain()).unwrap();
    let states = sandcell_ipc::services::CELL_STATE.receiver(&node, 16).unwrap();
    // The second face in contact: kill its controller there.
    let mut victim = None;
    let deadline = Instant::now() + Duration::from_secs(300);
    while victim.is_none() {
        assert!(Instant::now() < deadline, "never sanding the second face");
        states.wait(Duration::from_millis(100)).unwrap();
        while let Some(sample) = states.receive().unwrap() {
            let s = *sample.payload();
            if s.state() == Some(JobState::Sanding) && s.face_position == 1 {
                let controller = s.services().iter().find(|l| l.name.as_str() == "controller");
                victim = controller.map(|c| (c.pid, s.face_id));
            }
        }
    }
    let (pid, face) = victim.unwrap();
    // SAFETY: plain syscall on a service of the cell this test started.
    assert_eq!(unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) }, 0);
    supervisor.wait_success(Duration::from_secs(600));
    drop(states);
    drop(node);
    let records = cell.journal();
    let incident = records.iter().find_map(|r| match r {
        Record::Incident { state, service, what } if service == "controller" => {
            Some((state.clone(), what.clone()))
        }
        _ => None,
    });
    let (state, what) = incident.expect("the controller's death is in the journal");
    assert!(matches!(state.as_str(), "sanding" | "retract"), "{state}: {what}");
    assert!(what.contains("SafeStopThen(Transition)"), "{what}");
    let face = face as u32;
    let judged: Vec<u32> = records
        .iter()
        .filter_map(|r| match r {
            Record::Inspected { face: f, attempt, .. } if *f == face => Some(*attempt),
            _ => None,
        })
        .collect();
    assert_eq!(judged, [1], "face {face} judged once, on its first attempt");
    let done = faces_done(&records);
    assert_eq!(done.len(), 13, "{done:?}");
    assert!(done.iter().all(|(_, passed)| *passed), "{done:?}");
}

fn inspections(records: &[Record]) -> Vec<(u32, u32, bool, String, String)> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Inspected {
                face,
                attempt,
                passed,
                displacement_mm,
                overexposed_fraction,
                ..
            } => Some((
                *face,
                *attempt,
                *passed,
                format!("{displacement_mm:.6}"),
                format!("{overexposed_fraction:.6}"),
            )),
            _ => None,
        })
        .collect()
}

#[test]
fn a_batch_on_scans_replayed_from_files_by_config_or_by_a_runtime_swap_judges_every_face_as_the_recorded_run_did()
 {
    // The recorded run: the simulator scans, `scans record` keeps every cloud.
    let domain = TestDomain::new("recscan");
    let recorded = CellDir::new("recscan");
    let scans = recorded.0.join("scans");
    let out = scans.display().to_string();
    let mut recorder = spawn(&domain, "record", &["scans", "record", "--out", &out]);
    recorder.wait_ready();
    let mut first = spawn(&domain, "supervisor", &["run", "--config", &recorded.config()]);
    first.wait_success(Duration::from_secs(600));
    common::stop(&mut recorder);
    let reference = inspections(&recorded.journal());
    assert_eq!(reference.len(), 13, "{reference:?}");
    drop(domain);

    // The replayed run: the scanner is the folder; the simulator serves robot and sensor.
    let domain = TestDomain::new("replay");
    let replayed = CellDir::new("replay");
    let text = std::fs::read_to_string(replayed.0.join("cell.toml")).unwrap().replace(
        "[devices.scanner]\nbackend = \"sim\"",
        &format!(
            "[devices.scanner]\nbackend = \"files\"\nfiles = {{ folder = {out:?} }}\n\n\
             [services.scanner]\nbuiltin = \"scanner-files\""
        ),
    );
    // Another seed: the simulator's own scans would differ in every noisy point.
    let text =
        text.replacen("builtin = \"sim\"", "builtin = \"sim\"\nargs = [\"--seed\", \"99\"]", 1);
    assert!(text.contains("scanner-files") && text.contains("\"99\""));
    std::fs::write(replayed.0.join("cell.toml"), text).unwrap();
    let mut second = spawn(&domain, "supervisor", &["run", "--config", &replayed.config()]);
    second.wait_success(Duration::from_secs(600));
    assert!(replayed.0.join("state/logs/scanner.log").is_file(), "the scanner-files service ran");
    // The same clouds give the same model, plan and verdicts, to the digit (the simulator's
    // scans of another seed would not).
    assert_eq!(inspections(&replayed.journal()), reference);
    drop(domain);

    // A run-time swap: the cell starts paused on the simulator's scanner (another seed); the
    // operator swaps the scanner to the folder, back, and to the folder again, and resumes.
    let domain = TestDomain::new("swap");
    let swapped = CellDir::new("swap");
    let text = std::fs::read_to_string(swapped.0.join("cell.toml"))
        .unwrap()
        .replace(
            "[devices.scanner]\nbackend = \"sim\"",
            &format!(
                "[devices.scanner]\nbackend = \"sim\"\nfiles = {{ folder = {out:?} }}\n\n\
                 [services.scanner]\nbuiltin = \"scanner-files\""
            ),
        )
        .replacen("builtin = \"sim\"", "builtin = \"sim\"\nargs = [\"--seed\", \"99\"]", 1);
    std::fs::write(swapped.0.join("cell.toml"), text).unwrap();
    let config = swapped.config();
    let mut third = spawn(&domain, "supervisor", &["run", "--config", &config, "--paused"]);
    wait_for("paused", Duration::from_secs(120), || {
        control::cell_state(domain.domain(), Duration::from_secs(2))
            .is_ok_and(|s| s.state() == Some(JobState::Paused))
    });
    for (backend, expected) in
        [("files", "now served by files"), ("sim", "now served by sim"), ("files", "files")]
    {
        let (ok, text) = cell_command(&domain, &config, &["swap", "scanner", backend]);
        assert!(ok && text.contains(expected), "swap to {backend}: {text}");
    }
    let (ok, text) = cell_command(&domain, &config, &["swap", "sensor", "netft"]);
    assert!(!ok && text.contains("real time"), "{text}");
    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(ok, "{text}");
    third.wait_success(Duration::from_secs(600));
    let records = swapped.journal();
    let swaps = records
        .iter()
        .filter(|r| matches!(r, Record::Incident { what, .. } if what.contains("run-time swap")))
        .count();
    assert_eq!(swaps, 3);
    assert_eq!(inspections(&records), reference, "every capture after the swap came from files");
}

#[test]
fn the_sensor_is_swapped_to_a_net_ft_and_back_while_the_cell_is_paused() {
    use sandcell_ipc::services::{SENSOR_STATUS, WRENCH};
    let fake =
        sandcell_netft::fake::FakeNetFt::start("127.0.0.1:0".parse().unwrap(), 1000).unwrap();
    let domain = TestDomain::new("swapft");
    let cell = CellDir::new("swapft");
    let text = std::fs::read_to_string(cell.0.join("cell.toml"))
        .unwrap()
        .replace("clock = \"lockstep\"", "clock = \"realtime\"")
        .replace(
            "[devices.sensor]\nbackend = \"sim\"",
            &format!(
                "[devices.sensor]\nbackend = \"sim\"\nnetft = {{ address = \"{}\", bind = \
                 \"127.0.0.1:0\", http-port = {} }}\n\n[services.sensor]\nbuiltin = \"netft\"",
                fake.addr(),
                fake.http_addr().port()
            ),
        );
    assert!(text.contains("realtime") && text.contains("netft"));
    std::fs::write(cell.0.join("cell.toml"), text).unwrap();
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config, "--paused"]);
    wait_for("paused", Duration::from_secs(120), || {
        control::cell_state(domain.domain(), Duration::from_secs(2))
            .is_ok_and(|s| s.state() == Some(JobState::Paused))
    });
    let node = sandcell_ipc::runtime::create_node("test", domain.domain()).unwrap();
    let wrenches = WRENCH.receiver(&node, 64).unwrap();
    let statuses = SENSOR_STATUS.receiver(&node, 4).unwrap();
    // The first wrench published after `after_ns` (the receiver holds the last 64).
    let wrench_after = |after_ns: u64| {
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            while let Some(sample) = wrenches.receive().unwrap() {
                if sample.payload().stamp.publish_mono_ns > after_ns {
                    return *sample.payload();
                }
            }
            assert!(Instant::now() < deadline, "no wrench");
            wrenches.wait(Duration::from_millis(20)).unwrap();
        }
    };
    // The simulator's sensor: biased, never a status word, its tick as the sequence.
    assert_eq!(wrench_after(0).sensor_status, 0);

    let (ok, text) = cell_command(&domain, &config, &["swap", "sensor", "netft"]);
    assert!(ok && text.contains("now served by netft"), "{text}");
    assert!(fake.stats().streaming, "the driver asked the device to stream");
    // The simulator stopped serving the sensor before the driver started, and the swap was
    // answered once the driver was ready: every wrench since is the driver's.
    let w = wrench_after(sandcell_ipc::runtime::mono_now_ns());
    let counts = sandcell_netft::fake::FakeNetFt::counts(w.sensor_sequence as u32);
    assert!(
        (w.force[2] - f64::from(counts[2]) / 1e6).abs() < 1e-9,
        "the wrench is the fake device's: {w:?}"
    );
    // The driver's status counts the records it has received (those from before its
    // calibration was read count none).
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        if let Some(sample) = statuses.receive().unwrap()
            && sample.payload().received > 0
        {
            break;
        }
        assert!(Instant::now() < deadline, "no sensor status counting records");
        statuses.wait(Duration::from_millis(50)).unwrap();
    }
    let state = control::cell_state(domain.domain(), Duration::from_secs(2)).unwrap();
    assert!(state.services().iter().any(|s| s.name.as_str() == "sensor" && s.pid != 0));

    let (ok, text) = cell_command(&domain, &config, &["swap", "sensor", "sim"]);
    assert!(ok && text.contains("now served by sim"), "{text}");
    assert!(!fake.stats().streaming, "the driver stopped the stream");
    let w = wrench_after(sandcell_ipc::runtime::mono_now_ns());
    assert_ne!(
        w.force[2],
        f64::from(sandcell_netft::fake::FakeNetFt::counts(w.sensor_sequence as u32)[2]) / 1e6,
        "the simulator's wrench again"
    );
    let (ok, text) = cell_command(&domain, &config, &["abort"]);
    assert!(ok, "{text}");
    drop((wrenches, statuses, node));
    let status = supervisor.wait_exit(Duration::from_secs(60));
    assert!(!status.success(), "an aborted batch is not a success");
    let records = cell.journal();
    assert!(matches!(records.last(), Some(Record::BatchEnded { how, .. }) if how == "aborted"));
}
