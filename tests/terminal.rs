//! The batch outlives its terminal: a batch whose stdout is a pipe closed after the first line,
//! and that gets SIGHUP in the middle of a face, finishes every face; the services' logs on a
//! full filesystem cost log lines, never the batch; a full disk under the journal pauses the
//! batch at its next step with the reason, and `sandcell cell resume` goes on once there is
//! space, every face journalled once and the journal whole.
//!
//! The full-disk tests mount small tmpfs filesystems of their own and need root; without it they
//! say so and check nothing.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::cell::{CellDir, cell_command, faces_done, wait_for};
use common::spawn;
use sandcell_ipc::msg::JobState;
use sandcell_ipc::testing::TestDomain;
use sandcell_supervisor::control;

/// One batch at a time: each uses both cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Waits until `faces` faces are done; a batch that ends first fails the test with its end.
fn wait_faces(cell: &CellDir, supervisor: &mut common::Proc, faces: usize) {
    wait_for(&format!("{faces} faces done"), Duration::from_secs(300), || {
        if supervisor.exited() {
            panic!("the batch ended early: {:?}", cell.journal().last());
        }
        faces_done(&cell.journal()).len() >= faces
    });
}

fn root_user() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// A tmpfs of `size` mounted at `at` for the test; unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Self {
        std::fs::create_dir_all(at).unwrap();
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size},mode=0700"), "tmpfs"])
            .arg(at)
            .status()
            .expect("mount(8)");
        assert!(status.success(), "mount -t tmpfs at {}", at.display());
        Self(at.to_owned())
    }

    /// Fills the filesystem to its last byte; the filler file.
    fn fill(&self) -> PathBuf {
        let filler = self.0.join("filler");
        let mut file = std::fs::File::create(&filler).unwrap();
        let block = vec![0u8; 4096];
        while file.write_all(&block).is_ok() {}
        // The last partial block.
        while file.write_all(&block[..1]).is_ok() {}
        filler
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// A child of the test, killed (by its pid) and reaped if the test ends before it does.
struct Reaped(std::process::Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

#[test]
fn a_batch_whose_console_closes_and_that_gets_sighup_mid_face_finishes() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("hup");
    let cell = CellDir::new("hup");
    let mut supervisor = Reaped(
        Command::new(env!("CARGO_BIN_EXE_sandcell"))
            .args(["run", "--config", &cell.config()])
            .envs(domain.env())
            .env("SANDCELL_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    // `sandcell run … | head -1`: the reader goes after one line.
    let mut first = String::new();
    BufReader::new(supervisor.0.stdout.take().unwrap()).read_line(&mut first).unwrap();
    assert!(first.starts_with("cell "), "{first}");

    // A hangup in the middle of a face after the first: every cell state is watched as it is
    // published, since in lockstep a quick face is in contact for a fraction of a second.
    let node = sandcell_ipc::runtime::create_node("test-observer", domain.domain()).unwrap();
    let states = sandcell_ipc::services::CELL_STATE.receiver(&node, 16).unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(300);
    let mut sanding = false;
    while !sanding {
        assert!(std::time::Instant::now() < deadline, "never sanding a face after the first");
        states.wait(Duration::from_millis(100)).unwrap();
        while let Some(sample) = states.receive().unwrap() {
            let s = *sample.payload();
            sanding |= s.state() == Some(JobState::Sanding) && s.face_position >= 1;
        }
    }
    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(supervisor.0.id() as libc::pid_t, libc::SIGHUP) }, 0);
    drop(states);
    drop(node);

    let deadline = std::time::Instant::now() + Duration::from_secs(600);
    let status = loop {
        if let Some(status) = supervisor.0.try_wait().unwrap() {
            break status;
        }
        // A panic here leaves the supervisor to `Reaped`, which kills and reaps it.
        assert!(std::time::Instant::now() < deadline, "the batch did not end within 600 s");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status}");
    cell.assert_watch_box_batch_done();
    let log = std::fs::read_to_string(cell.0.join("state/logs/supervisor.log")).unwrap();
    assert_eq!(log.matches("the console output failed").count(), 1, "noted once");
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

#[test]
fn the_services_logs_on_a_full_filesystem_do_not_stop_the_batch() {
    if !root_user() {
        println!("not root: no tmpfs of the test's own, nothing checked");
        return;
    }
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("fulllog");
    let cell = CellDir::new("fulllog");
    let logs = Tmpfs::mount(&cell.0.join("state/logs"), "256k");
    logs.fill();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &cell.config()]);
    supervisor.wait_success(Duration::from_secs(600));
    cell.assert_watch_box_batch_done();
    drop(logs);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

#[test]
fn a_full_disk_under_the_journal_pauses_the_batch_and_resume_goes_on_once_there_is_space() {
    if !root_user() {
        println!("not root: no tmpfs of the test's own, nothing checked");
        return;
    }
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let domain = TestDomain::new("fulljnl");
    let cell = CellDir::new("fulljnl");
    let config = cell.config();
    let state = Tmpfs::mount(&cell.0.join("state"), "4m");
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    wait_faces(&cell, &mut supervisor, 2);
    let filler = state.fill();

    // Paused at its next step, with the reason.
    let mut reason = String::new();
    wait_for("paused for the journal", Duration::from_secs(120), || {
        control::cell_state(domain.domain(), Duration::from_secs(2)).is_ok_and(|s| {
            reason = s.fault.as_str().to_owned();
            s.state() == Some(JobState::Paused)
        })
    });
    assert!(
        reason.contains("journal.jsonl") && reason.contains("No space left on device"),
        "{reason}"
    );
    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(!ok && text.contains("still paused") && text.contains("No space"), "{text}");

    // Space again: it goes on.
    std::fs::remove_file(filler).unwrap();
    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(ok && text.contains("resumed"), "{text}");
    supervisor.wait_success(Duration::from_secs(600));
    cell.assert_watch_box_batch_done();
    drop(state);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
