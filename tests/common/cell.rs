//! A cell of the test's own: the quick cell config copied to a temporary folder, its journal,
//! and the operator's `sandcell cell` commands.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use sandcell_ipc::msg::CellState;
use sandcell_ipc::port::Receiver;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::journal::{FaceGeometry, FaceTolerance, Record};

/// A temporary folder with a copy of the quick cell config pointing at the repository's files.
pub struct CellDir(pub PathBuf);

impl CellDir {
    /// The quick cell as it is.
    pub fn new(tag: &str) -> Self {
        Self::with(tag, |text| text)
    }

    /// The quick cell with its config text changed by `edit`.
    pub fn with(tag: &str, edit: impl FnOnce(String) -> String) -> Self {
        Self::from_config(tag, "cells/quick.toml", edit)
    }

    /// The cell config `file` of the repository (a copy of the quick cell's layout) with its
    /// text changed by `edit`.
    pub fn from_config(tag: &str, file: &str, edit: impl FnOnce(String) -> String) -> Self {
        let dir = std::env::temp_dir().join(format!("sandcell-cell-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let repo = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(repo.join(file))
            .unwrap()
            .replace("\"../target/cell-quick\"", &format!("{:?}", dir.join("state")))
            .replace("\"../target/cell-modbus\"", &format!("{:?}", dir.join("state")))
            .replace("\"../target/cell-hil\"", &format!("{:?}", dir.join("state")))
            .replace("\"../objects/", &format!("\"{}/objects/", repo.display()))
            .replace("\"quick/", &format!("\"{}/cells/quick/", repo.display()));
        std::fs::write(dir.join("cell.toml"), edit(text)).unwrap();
        Self(dir)
    }

    /// The config file's path.
    pub fn config(&self) -> String {
        self.0.join("cell.toml").display().to_string()
    }

    /// Every record of the journal so far.
    pub fn journal(&self) -> Vec<Record> {
        let text = std::fs::read_to_string(self.0.join("state/journal.jsonl")).unwrap_or_default();
        text.lines().filter_map(|l| serde_json::from_str(l).ok()).collect()
    }

    /// Checks a watch-box batch run to its end: every line of the journal whole, one batch,
    /// each of the 13 faces done once and passed, ended "done".
    pub fn assert_watch_box_batch_done(&self) {
        let text = std::fs::read_to_string(self.0.join("state/journal.jsonl")).unwrap();
        for (i, line) in text.lines().enumerate() {
            assert!(
                serde_json::from_str::<Record>(line).is_ok(),
                "journal line {}: {line:?}",
                i + 1
            );
        }
        let records = self.journal();
        let batches = records.iter().filter(|r| matches!(r, Record::BatchStarted { .. })).count();
        assert_eq!(batches, 1, "one batch: {records:?}");
        let done = faces_done(&records);
        let faces = part_faces_done(&records);
        let mut distinct = faces.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!((distinct.len(), faces.len()), (13, 13), "every face once: {done:?}");
        assert!(done.iter().all(|(_, passed)| *passed), "{done:?}");
        assert!(matches!(records.last(), Some(Record::BatchEnded { how, .. }) if how == "done"));
    }
}

impl Drop for CellDir {
    /// Removes the folder, but after a failed assertion: then its logs and journal stay for
    /// the failure's diagnosis, and the folder is named.
    fn drop(&mut self) {
        if std::thread::panicking() {
            println!("the failed cell's folder is kept: {}", self.0.display());
            return;
        }
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Whether a process runs (a zombie does not).
pub fn alive(pid: u32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => !stat.rsplit(')').next().is_some_and(|rest| rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}

/// The face of the part a journalled face is, by its geometry: its index in `known`, which
/// it joins if it is none of them. A re-scan may number the faces otherwise; where a face is
/// on the part does not change.
pub fn part_face(geometry: &FaceGeometry, known: &mut Vec<FaceGeometry>) -> usize {
    let tol = FaceTolerance::for_registration(0.0);
    if let Some(i) = known.iter().position(|k| k.distance(geometry, &tol).is_some()) {
        return i;
    }
    known.push(*geometry);
    known.len() - 1
}

/// The face of the part (see [`part_face`]) of every `face_done` record, in order.
pub fn part_faces_done(records: &[Record]) -> Vec<usize> {
    let mut known = Vec::new();
    records
        .iter()
        .filter_map(|r| match r {
            Record::FaceDone { geometry, .. } => Some(part_face(
                geometry.as_ref().expect("this build journals where a face is"),
                &mut known,
            )),
            _ => None,
        })
        .collect()
}

/// (face, passed) of every `face_done` record.
pub fn faces_done(records: &[Record]) -> Vec<(u32, bool)> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::FaceDone { face, passed, .. } => Some((*face, *passed)),
            _ => None,
        })
        .collect()
}

/// (service, what) of every `incident` record.
pub fn incidents(records: &[Record]) -> Vec<(String, String)> {
    records
        .iter()
        .filter_map(|r| match r {
            Record::Incident { service, what, .. } => Some((service.clone(), what.clone())),
            _ => None,
        })
        .collect()
}

/// `sandcell cell ARGS… --config CONFIG` in the test's domain: (success, output).
pub fn cell_command(domain: &TestDomain, config: &str, args: &[&str]) -> (bool, String) {
    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.arg("cell").args(args).args(["--config", config]);
    for (key, value) in domain.env() {
        command.env(key, value);
    }
    let out = command.stderr(Stdio::piped()).output().unwrap();
    let text =
        format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

/// `sandcell run --config CONFIG` in `domain`, run to its end: (success, what it printed on
/// stdout and stderr). Killed, and the test failed, if it still runs after `timeout`.
pub fn run_to_end(domain: &TestDomain, config: &str, timeout: Duration) -> (bool, String) {
    run_command_to_end(Command::new(env!("CARGO_BIN_EXE_sandcell")), domain, config, timeout)
}

/// Like [`run_to_end`], `sandcell` started by `command` (inside a network namespace, say).
pub fn run_command_to_end(
    mut command: Command,
    domain: &TestDomain,
    config: &str,
    timeout: Duration,
) -> (bool, String) {
    let out = std::env::temp_dir().join(format!(
        "sandcell-run-{}-{}.out",
        domain.name(),
        std::process::id()
    ));
    let file = std::fs::File::create(&out).unwrap();
    command.args(["run", "--config", config]).stdin(Stdio::null());
    command.stdout(file.try_clone().unwrap()).stderr(file).envs(domain.env());
    let mut child = command.spawn().unwrap();
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break Some(status);
        }
        if Instant::now() >= deadline {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let text = std::fs::read_to_string(&out).unwrap_or_default();
    let _ = std::fs::remove_file(&out);
    let status =
        status.unwrap_or_else(|| panic!("`sandcell run` still ran after {timeout:?}:\n{text}"));
    (status.success(), text)
}

/// Polls `done` every 50 ms; panics naming `what` after `timeout`.
pub fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + timeout;
    while !done() {
        assert!(Instant::now() < deadline, "{what}: not within {timeout:?}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The newest cell state, waiting up to `timeout` for one.
pub fn newest(
    states: &Receiver<CellState>,
    last: &mut Option<CellState>,
    timeout: Duration,
) -> Option<CellState> {
    let _ = states.wait(timeout);
    while let Ok(Some(sample)) = states.receive() {
        *last = Some(*sample.payload());
    }
    *last
}

/// Keeps every service pid of `state` and the supervisor's restart count of each service.
pub fn note(state: &CellState, seen: &mut BTreeSet<u32>, restarts: &mut BTreeMap<String, u32>) {
    for s in state.services() {
        if s.pid != 0 {
            seen.insert(s.pid);
        }
        restarts.insert(s.name.as_str().to_owned(), s.restarts);
    }
}

/// The pid of `service` in `state` (0: none runs).
pub fn pid_of(state: &CellState, service: &str) -> u32 {
    state.services().iter().find(|s| s.name.as_str() == service).map_or(0, |s| s.pid)
}

/// Sends `signal` to `pid`, a process of the cell the test started.
pub fn signal(pid: u32, signal: libc::c_int) {
    // SAFETY: plain syscall on a process of the cell this test started.
    assert_eq!(unsafe { libc::kill(pid as libc::pid_t, signal) }, 0, "signal {signal} to {pid}");
}

/// Waits (at most 120 s) until a new process of `service` runs in place of `pid`, noting every
/// state seen meanwhile (see [`note`]); then checks that `pid` is gone.
pub fn wait_restarted(
    states: &Receiver<CellState>,
    last: &mut Option<CellState>,
    seen: &mut BTreeSet<u32>,
    restarts: &mut BTreeMap<String, u32>,
    service: &str,
    pid: u32,
) {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        assert!(Instant::now() < deadline, "{service} not restarted");
        if let Some(s) = newest(states, last, Duration::from_millis(50)) {
            note(&s, seen, restarts);
            let new = pid_of(&s, service);
            if new != 0 && new != pid && alive(new) {
                break;
            }
        }
    }
    assert!(!alive(pid), "{service} (pid {pid}) outlived its fault");
}

/// Checks that no process of `pids` is left (within 2 s: the last ones may still exit).
pub fn assert_none_left(pids: &BTreeSet<u32>) {
    let deadline = Instant::now() + Duration::from_secs(2);
    while pids.iter().any(|p| alive(*p)) {
        assert!(
            Instant::now() < deadline,
            "orphans: {:?}",
            pids.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}
