//! Network namespaces of a test's own, with a veth pair inside (nothing outside the namespace
//! is touched), and Python packages from PyPI for the independent peers run in them.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Whether the test runs as root (namespaces and raw sockets need it).
pub fn root_user() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("iproute2's ip");
    assert!(
        out.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A network namespace with a veth pair in it, both ends up: `main_end` for the MainDevice,
/// `drive_end` for the drives. Deleted, with the pair, when dropped.
pub struct Namespace {
    pub name: String,
    pub main_end: String,
    pub drive_end: String,
}

impl Namespace {
    pub fn new(tag: &str) -> Self {
        let pid = std::process::id();
        let name = format!("sc-{tag}-{pid}");
        let (main_end, drive_end) = (format!("ecm{pid}"), format!("ecd{pid}"));
        ip(&["netns", "add", &name]);
        let ns = Self { name, main_end, drive_end };
        ip(&[
            "-n",
            &ns.name,
            "link",
            "add",
            &ns.main_end,
            "type",
            "veth",
            "peer",
            "name",
            &ns.drive_end,
        ]);
        for end in [&ns.main_end, &ns.drive_end] {
            ip(&["-n", &ns.name, "link", "set", end, "up"]);
        }
        ns
    }

    /// A command run inside the namespace (`ip netns exec`, which execs it: its pid is the
    /// command's).
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", &self.name]).arg(program);
        command
    }

    /// Sets a veth end down or up (a cut cable).
    pub fn link(&self, end: &str, up: bool) {
        ip(&["-n", &self.name, "link", "set", end, if up { "up" } else { "down" }]);
    }
}

impl Drop for Namespace {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "delete", &self.name]).status();
    }
}

/// Moves the calling thread into the network namespace `name` (a network namespace is per
/// thread).
pub fn enter(name: &str) {
    let path = std::ffi::CString::new(format!("/run/netns/{name}")).unwrap();
    // SAFETY: a NUL-terminated path; the descriptor is closed below.
    let fd = unsafe { libc::open(path.as_ptr(), libc::O_RDONLY | libc::O_CLOEXEC) };
    assert!(fd >= 0, "open {path:?}: {}", std::io::Error::last_os_error());
    // SAFETY: fd is a network namespace's descriptor.
    let entered = unsafe { libc::setns(fd, libc::CLONE_NEWNET) };
    let error = std::io::Error::last_os_error();
    // SAFETY: fd was opened above.
    unsafe { libc::close(fd) };
    assert_eq!(entered, 0, "setns: {error}");
}

/// Installs `package` from PyPI into `dir/python` (for `PYTHONPATH`); the folder.
pub fn pip_install(dir: &Path, package: &str) -> PathBuf {
    let site = dir.join("python");
    let pip = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--target"])
        .arg(&site)
        .arg(package)
        .output()
        .unwrap_or_else(|e| {
            panic!("python3 with pip (the test installs {package} from PyPI): {e}")
        });
    assert!(
        pip.status.success(),
        "pip install {package}: {}",
        String::from_utf8_lossy(&pip.stderr)
    );
    site
}
