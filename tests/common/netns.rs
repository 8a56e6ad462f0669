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
/// `drive_end` for the drives; its own loopback up (127.0.0.1 inside it is the namespace's
/// alone). Deleted, with the pair, when dropped.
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
        for end in [&ns.main_end, &ns.drive_end, "lo"] {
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
    pip_install_all(dir, &[package])
}

/// Installs `packages` from PyPI into `dir/python` (for `PYTHONPATH`); the folder.
pub fn pip_install_all(dir: &Path, packages: &[&str]) -> PathBuf {
    let site = dir.join("python");
    let pip = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--target"])
        .arg(&site)
        .args(packages)
        .output()
        .unwrap_or_else(|e| {
            panic!("python3 with pip (the test installs {packages:?} from PyPI): {e}")
        });
    assert!(
        pip.status.success(),
        "pip install {packages:?}: {}",
        String::from_utf8_lossy(&pip.stderr)
    );
    site
}

/// `packages` from PyPI, installed once per build into the tests' own temporary folder
/// `CARGO_TARGET_TMPDIR/<folder>`; `module` is a folder the install makes (its presence says
/// the install is whole). Tests of one binary that ask at once wait for one install; another
/// test binary installing the same folder meanwhile stages its own copy and the first whole
/// one stays.
pub fn site_packages(packages: &[&str], folder: &str, module: &str) -> PathBuf {
    static INSTALLING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _one_at_a_time = INSTALLING.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let site = Path::new(env!("CARGO_TARGET_TMPDIR")).join(folder);
    if !site.join(module).is_dir() {
        let staging = site.with_extension(format!("part-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&staging);
        let installed = pip_install_all(&staging, packages);
        if !site.join(module).is_dir() {
            let _ = std::fs::remove_dir_all(&site);
            std::fs::rename(&installed, &site).unwrap_or_else(|e| {
                panic!("moving {} to {}: {e}", installed.display(), site.display())
            });
        }
        let _ = std::fs::remove_dir_all(&staging);
    }
    site
}

/// A host of the test's own: a network namespace with its loopback up and nothing else until
/// [`Host::wire`] joins it to another. Deleted, with its links, when dropped.
pub struct Host {
    pub name: String,
}

impl Host {
    pub fn new(tag: &str) -> Self {
        let name = format!("sc-{tag}-{}", std::process::id());
        ip(&["netns", "add", &name]);
        ip(&["-n", &name, "link", "set", "lo", "up"]);
        Self { name }
    }

    /// A veth pair from this host to `other`, on the subnet 10.231.`subnet`.0/24: this end
    /// .1, the other .2. The two addresses.
    pub fn wire(&self, other: &Host, subnet: u8) -> (String, String) {
        let (here, there) = (
            format!("pl{subnet}a{}", std::process::id() % 100_000),
            format!("pl{subnet}b{}", std::process::id() % 100_000),
        );
        ip(&[
            "-n",
            &self.name,
            "link",
            "add",
            &here,
            "type",
            "veth",
            "peer",
            "name",
            &there,
            "netns",
            &other.name,
        ]);
        let (a, b) = (format!("10.231.{subnet}.1"), format!("10.231.{subnet}.2"));
        ip(&["-n", &self.name, "addr", "add", &format!("{a}/24"), "dev", &here]);
        ip(&["-n", &other.name, "addr", "add", &format!("{b}/24"), "dev", &there]);
        ip(&["-n", &self.name, "link", "set", &here, "up"]);
        ip(&["-n", &other.name, "link", "set", &there, "up"]);
        (a, b)
    }

    /// A command run on this host (`ip netns exec`, which execs it: its pid is the
    /// command's).
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", &self.name]).arg(program);
        command
    }
}

impl Drop for Host {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "delete", &self.name]).status();
    }
}
