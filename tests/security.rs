//! The cell's shared memory and iceoryx2 files are its user's alone: a running quick cell's
//! files are private to their owner, another local user (uid 65534, `nobody`) can open none of
//! them for reading or writing nor create a file in the cell's iceoryx2 root, and a cell refuses
//! to start on a file of its domain that another user planted.
//!
//! The second-user checks need root (to act as another user); without it they are reported as
//! not run, and the permission checks alone run.

mod common;

use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::cell::{CellDir, faces_done, wait_for};
use common::spawn;
use sandcell_ipc::testing::TestDomain;

/// The other local user.
const OTHER: u32 = 65534;

fn root_user() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// Runs `sh -c SCRIPT` as the other user; its stdout.
fn as_other(script: &str, args: &[&Path]) -> String {
    let out = Command::new("/bin/sh")
        .arg("-c")
        .arg(script)
        .arg("sh")
        .args(args)
        .uid(OTHER)
        .gid(OTHER)
        .current_dir("/")
        .output()
        .expect("sh as the other user");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// For every path: `read PATH` when the other user could open it for reading, `write PATH`
/// when for writing (appending nothing: the file is left as it is), `create DIR` when it could
/// create a file in a directory.
const PROBE: &str = r#"
for f in "$@"; do
  if [ -d "$f" ]; then
    ls "$f" >/dev/null 2>&1 && echo "read $f"
    (: > "$f/.probe") 2>/dev/null && { echo "create $f"; rm -f "$f/.probe"; }
  else
    (exec 3< "$f") 2>/dev/null && echo "read $f"
    (exec 3>> "$f") 2>/dev/null && echo "write $f"
  fi
done
"#;

/// Every file of the domain and the directories of its iceoryx2 root.
fn domain_paths(domain: &TestDomain) -> Vec<PathBuf> {
    let root = domain.domain().root_dir();
    let mut paths = domain.domain().resources();
    let mut dirs = vec![root.clone()];
    while let Some(dir) = dirs.pop() {
        paths.push(dir.clone());
        for entry in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            if entry.file_type().is_ok_and(|t| t.is_dir()) {
                dirs.push(entry.path());
            }
        }
    }
    paths.sort();
    paths.dedup();
    paths
}

#[test]
fn another_local_user_can_open_none_of_a_running_cells_files() {
    let domain = TestDomain::new("sec");
    let cell = CellDir::new("sec");
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config]);
    // A face sanded: every service, cloud and trajectory service exists.
    wait_for("one face done", Duration::from_secs(300), || !faces_done(&cell.journal()).is_empty());

    let paths = domain_paths(&domain);
    let shm = paths.iter().filter(|p| p.starts_with("/dev/shm")).count();
    assert!(shm > 50, "the running cell's shared memory: {paths:?}");
    // SAFETY: geteuid has no preconditions.
    let user = unsafe { libc::geteuid() };
    let mut open = Vec::new();
    for path in &paths {
        let Ok(meta) = std::fs::symlink_metadata(path) else { continue };
        assert_eq!(meta.uid(), user, "{} is not the cell user's", path.display());
        let mode = meta.permissions().mode() & 0o777;
        let allowed = if meta.is_dir() { 0o750 } else { 0o700 };
        if mode & !allowed != 0 {
            open.push(format!("{:o} {}", mode, path.display()));
        }
    }
    assert!(open.is_empty(), "files open to other users: {open:#?}");
    println!(
        "{} files of the running cell ({shm} in /dev/shm): none open to group or others",
        paths.len()
    );

    if root_user() {
        let refs: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
        let granted = as_other(PROBE, &refs);
        assert!(granted.is_empty(), "uid {OTHER} could: {granted}");
        // The probe itself works: it opens a file the other user may open.
        let control =
            std::env::temp_dir().join(format!("sandcell-sec-control-{}", std::process::id()));
        std::fs::write(&control, b"x").unwrap();
        std::fs::set_permissions(&control, std::fs::Permissions::from_mode(0o666)).unwrap();
        let seen = as_other(PROBE, &[&control]);
        std::fs::remove_file(&control).unwrap();
        assert!(seen.contains("read") && seen.contains("write"), "the probe: {seen:?}");
        println!(
            "uid {OTHER} opened none of {} paths (and did open its control file)",
            paths.len()
        );
    } else {
        println!("not root: the checks as another user (uid {OTHER}) were not run");
    }

    // SAFETY: plain syscall on the process this test started.
    assert_eq!(unsafe { libc::kill(supervisor.pid() as libc::pid_t, libc::SIGTERM) }, 0);
    supervisor.wait_exit(Duration::from_secs(60));
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}

/// Removes a planted file even when the test fails.
struct Planted(PathBuf);

impl Drop for Planted {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

#[test]
fn a_cell_refuses_a_file_of_its_domain_that_another_user_planted() {
    if !root_user() {
        println!("not root: a file of another user cannot be planted here; not run");
        return;
    }
    let domain = TestDomain::new("plant");
    let planted = Planted(PathBuf::from(format!("/dev/shm/{}planted", domain.domain().prefix())));
    std::fs::write(&planted.0, b"").unwrap();
    std::os::unix::fs::chown(&planted.0, Some(OTHER), Some(OTHER)).unwrap();
    std::fs::set_permissions(&planted.0, std::fs::Permissions::from_mode(0o666)).unwrap();

    let mut command = Command::new(env!("CARGO_BIN_EXE_sandcell"));
    command.args(["service", "sim"]);
    for (key, value) in domain.env() {
        command.env(key, value);
    }
    let out = command.output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "started on a planted file: {stderr}");
    assert!(
        stderr.contains(&planted.0.display().to_string())
            && stderr.contains(&format!("belongs to uid {OTHER}"))
            && stderr.contains("ipc-root"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
    drop(planted);
    assert!(domain.domain().leftovers().is_empty(), "left: {:?}", domain.domain().leftovers());
}
