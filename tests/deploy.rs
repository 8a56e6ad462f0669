//! The cell as a system service and its commissioning: `deploy/sandcell.service` passes
//! systemd's own `systemd-analyze verify` and asks for what a real-time cell needs and no more;
//! `deploy/sandcell.sysusers` makes the user with systemd-sysusers; the hardware example config
//! is valid, names the unit's folders, and `sandcell config check` says per device which it
//! reached: none in a network namespace of the test's own, every one against stand-ins on
//! loopback (the fake Net F/T, pymodbus serving the maps, a Zenoh router, the loopback port as
//! the EtherCAT interface).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn unit_text() -> String {
    std::fs::read_to_string(Path::new(ROOT).join("deploy/sandcell.service")).unwrap()
}

/// The values of `key` in the unit, in order.
fn values(unit: &str, key: &str) -> Vec<String> {
    unit.lines()
        .filter_map(|l| l.strip_prefix(key)?.strip_prefix('=').map(|v| v.trim().to_owned()))
        .collect()
}

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("sandcell-deploy-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn tool(name: &str) -> Command {
    let found = Command::new("sh").args(["-c", &format!("command -v {name}")]).output().unwrap();
    assert!(
        found.status.success(),
        "{name} (Debian's systemd package) is needed: apt-get install systemd"
    );
    Command::new(name)
}

#[test]
fn the_service_unit_passes_systemd_analyze_verify_and_asks_for_what_the_cell_needs() {
    let unit = unit_text();
    // systemd's own check, on the unit as shipped but for the binary's path (verify wants an
    // executable there): any complaint fails, also those it only warns about.
    let dir = TempDir::new("verify");
    let sandcell = env!("CARGO_BIN_EXE_sandcell");
    assert_eq!(
        values(&unit, "ExecStart"),
        ["/usr/local/bin/sandcell run --config /etc/sandcell/cell.toml"]
    );
    let copy = dir.0.join("sandcell.service");
    std::fs::write(&copy, unit.replace("/usr/local/bin/sandcell", sandcell)).unwrap();
    let out = tool("systemd-analyze").args(["verify", "--man=no"]).arg(&copy).output().unwrap();
    let said =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && said.trim().is_empty(), "systemd-analyze verify: {said}");
    // The check sees a bad key: the test would notice a unit systemd ignores lines of.
    std::fs::write(
        &copy,
        unit.replace("/usr/local/bin/sandcell", sandcell)
            .replace("KillMode=mixed", "KillMode=gently"),
    )
    .unwrap();
    let out = tool("systemd-analyze").args(["verify", "--man=no"]).arg(&copy).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("gently"), "verify reads the unit");

    // What a real-time cell needs, and no more.
    for (key, expected) in [
        ("User", "sandcell"),
        ("Group", "sandcell"),
        ("LimitRTPRIO", "99"),
        ("LimitMEMLOCK", "infinity"),
        ("AmbientCapabilities", "CAP_NET_RAW"),
        ("CapabilityBoundingSet", "CAP_NET_RAW"),
        ("NoNewPrivileges", "yes"),
        ("RuntimeDirectory", "sandcell"),
        ("StateDirectory", "sandcell"),
        ("Restart", "on-failure"),
        ("KillSignal", "SIGTERM"),
        ("KillMode", "mixed"),
        ("StandardOutput", "journal"),
        ("StandardError", "journal"),
    ] {
        assert_eq!(values(&unit, key), [expected], "{key}");
    }
    let stop: u64 = values(&unit, "TimeoutStopSec")[0].parse().unwrap();
    assert!(stop >= 30, "time to brake, retract and write the journal: {stop} s");
    // The check before the start is the config's alone: devices may power up after the PC.
    assert_eq!(
        values(&unit, "ExecStartPre"),
        ["/usr/local/bin/sandcell config check --offline /etc/sandcell/cell.toml"]
    );

    // The hardware example names the unit's folders, and the check the unit runs passes on it.
    let example = Path::new(ROOT).join("cells/hardware.example.toml");
    let config = sandcell_supervisor::CellConfig::load(&example).unwrap();
    assert_eq!(config.ipc_root.as_deref(), Some(Path::new("/run/sandcell/iceoryx2/")));
    assert!(config.state_dir().starts_with("/var/lib/sandcell"), "{:?}", config.state_dir());
    let out = Command::new(sandcell)
        .args(["config", "check", "--offline"])
        .arg(&example)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn systemd_sysusers_makes_the_cells_user_from_the_shipped_file() {
    let dir = TempDir::new("sysusers");
    std::fs::create_dir_all(dir.0.join("etc")).unwrap();
    let out = tool("systemd-sysusers")
        .arg(format!("--root={}", dir.0.display()))
        .arg(Path::new(ROOT).join("deploy/sandcell.sysusers"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let passwd = std::fs::read_to_string(dir.0.join("etc/passwd")).unwrap();
    let line =
        passwd.lines().find(|l| l.starts_with("sandcell:")).unwrap_or_else(|| panic!("{passwd}"));
    let fields: Vec<&str> = line.split(':').collect();
    assert_eq!((fields[5], fields[6]), ("/var/lib/sandcell", "/usr/sbin/nologin"), "{line}");
    let uid: u32 = fields[2].parse().unwrap();
    assert!(uid < 1000, "a system user: {line}");
    let group = std::fs::read_to_string(dir.0.join("etc/group")).unwrap();
    assert!(group.lines().any(|l| l.starts_with("sandcell:")), "{group}");
}

/// `sandcell config check FILE` run by `command`: (success, stdout, stderr).
fn config_check(mut command: Command, file: &Path) -> (bool, String, String) {
    let out = command.args(["config", "check"]).arg(file).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn config_check_names_each_device_it_cannot_reach() {
    if !common::netns::root_user() {
        panic!("this test makes a network namespace: run the tests as root");
    }
    // A namespace of the test's own has no route anywhere: nothing of the example is reached,
    // and nothing leaves this machine.
    let ns = common::netns::Namespace::new("reach");
    let example = Path::new(ROOT).join("cells/hardware.example.toml");
    let (ok, stdout, stderr) = config_check(ns.command(env!("CARGO_BIN_EXE_sandcell")), &example);
    assert!(!ok, "{stdout}");
    assert!(stdout.starts_with(&format!("{}: ok (8 services", example.display())), "{stdout}");
    for (device, what) in [
        ("robot (ethercat)", "no network interface \"enp3s0\""),
        ("sensor (netft)", "http://192.168.1.1:80/netftapi2.xml"),
        ("scanner (ros2)", "the Zenoh router at 127.0.0.1:7447 not reached"),
        ("io (modbus)", "Modbus TCP at 192.168.1.10:502 not reached"),
        ("belt (modbus)", "Modbus TCP at 192.168.1.11:502 not reached"),
    ] {
        let line = stdout
            .lines()
            .find(|l| l.contains(&format!("devices.{device}")))
            .unwrap_or_else(|| panic!("{device}: {stdout}"));
        assert!(
            line.starts_with("FAIL") && line.contains(what) && line.contains("check"),
            "{line}"
        );
    }
    assert!(stderr.contains("the config is valid, but 5 of 5 devices not reached"), "{stderr}");
}

#[test]
fn config_check_reaches_every_device_of_the_example_on_stand_ins() {
    use sandcell_netft::fake::FakeNetFt;
    let dir = TempDir::new("standins");
    // The Net F/T: the fake, its web page on another port.
    let any = "127.0.0.1:0".parse().unwrap();
    let fake = FakeNetFt::start(any, 1000).unwrap();
    // The I/O module and the converter: pymodbus serving the example's maps.
    let (io, belt) = common::modbus::free_ports();
    // The ROS 2 side: a Zenoh router.
    let router_port =
        std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let example =
        std::fs::read_to_string(Path::new(ROOT).join("cells/hardware.example.toml")).unwrap();
    let text = example
        .replace("interface = \"enp3s0\"", "interface = \"lo\"")
        .replace(
            "address = \"192.168.1.1:49152\"",
            &format!("address = \"{}\"\nhttp-port = {}", fake.addr(), fake.http_addr().port()),
        )
        .replace("192.168.1.10:502", &format!("127.0.0.1:{io}"))
        .replace("192.168.1.11:502", &format!("127.0.0.1:{belt}"))
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{router_port}"));
    let config = dir.0.join("cell.toml");
    std::fs::write(&config, text).unwrap();
    let _devices = common::modbus::Devices::start(config.to_str().unwrap());
    let mut router = Command::new(env!("CARGO_BIN_EXE_sandcell"))
        .args(["router", "--listen", &format!("tcp/127.0.0.1:{router_port}")])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // The router listens once a connection is taken.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", router_port)).is_err() {
        assert!(std::time::Instant::now() < deadline, "the router did not listen");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }

    let (ok, stdout, stderr) = config_check(Command::new(env!("CARGO_BIN_EXE_sandcell")), &config);
    // SAFETY: plain syscall on the router this test started.
    unsafe { libc::kill(router.id() as libc::pid_t, libc::SIGTERM) };
    let _ = router.wait();
    assert!(ok, "{stdout}{stderr}");
    let lines: Vec<&str> = stdout.lines().filter(|l| l.contains("devices.")).collect();
    assert_eq!(lines.len(), 5, "{stdout}");
    assert!(lines.iter().all(|l| l.starts_with("ok ")), "{stdout}");
    assert!(
        stdout.contains("serves 1000000 counts/N, 1000000 counts/Nm (FT-FAKE-0001)"),
        "{stdout}"
    );
    assert!(stdout.contains("answers every point of its map"), "{stdout}");
    assert!(fake.pages_served() >= 1);

    // A config whose counts differ from the box's is named, with both.
    let wrong = std::fs::read_to_string(&config).unwrap().replace(
        &format!("http-port = {}", fake.http_addr().port()),
        &format!("http-port = {}\ncounts-per-force = 2000000", fake.http_addr().port()),
    );
    std::fs::write(&config, wrong).unwrap();
    let (_, stdout, _) = config_check(Command::new(env!("CARGO_BIN_EXE_sandcell")), &config);
    let line = stdout.lines().find(|l| l.contains("devices.sensor")).unwrap();
    assert!(
        line.starts_with("FAIL")
            && line.contains("counts-per-force = 2000000 counts/N where the box says 1000000"),
        "{line}"
    );
}

#[test]
fn cell_check_passes_every_device_of_a_paused_simulated_cell_and_names_what_fails() {
    use common::cell::{CellDir, cell_command, wait_for};
    use sandcell_ipc::msg::JobState;
    use sandcell_ipc::testing::TestDomain;
    use std::time::Duration;
    let domain = TestDomain::new("cellcheck");
    let cell = CellDir::new("cellcheck");
    let config = cell.config();
    let mut supervisor =
        common::spawn(&domain, "supervisor", &["run", "--config", &config, "--paused"]);
    let state =
        || sandcell_supervisor::control::cell_state(domain.domain(), Duration::from_secs(2));
    wait_for("paused with every service healthy", Duration::from_secs(120), || {
        state().is_ok_and(|s| {
            s.state() == Some(JobState::Paused)
                && s.services()
                    .iter()
                    .all(|h| h.health == sandcell_ipc::msg::Health::Healthy.code())
        })
    });

    // Every line passes on the simulated cell, each with its figures.
    let (ok, text) = cell_command(&domain, &config, &["check"]);
    assert!(ok, "{text}");
    for (device, figures) in [
        ("services", " healthy"),
        ("robot", "at 1000 Hz of cell time"),
        ("sensor", "biased; 500 wrenches: noise"),
        ("scanner", "one capture: "),
        ("gripper", "each end position confirmed"),
        ("belt", "stopped, set-point back to"),
        ("safety", "the emergency-stop chain closed"),
    ] {
        let line = text
            .lines()
            .find(|l| l.contains(&format!(" {device}: ")))
            .unwrap_or_else(|| panic!("{device}: {text}"));
        assert!(line.starts_with("ok ") && line.contains(figures), "{line}");
    }
    assert!(text.contains("every check passed (7 of 7)"), "{text}");
    // What the checks moved is back: the gripper open, the belt stopped.
    let s = state().unwrap();
    assert!(s.io_inputs & sandcell_ipc::msg::IoInput::GripperOpen.bit() != 0, "{}", s.describe());
    assert_eq!(s.belt_flags & sandcell_ipc::msg::belt_flags::RUNNING, 0, "{}", s.describe());

    // The guard door opened at rest: the job stays paused, and the safety line says what to do.
    let drill = |what: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_sandcell"))
            .args(["probe", "drill", what])
            .envs(domain.env())
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    };
    drill("door-open");
    wait_for("the door seen open", Duration::from_secs(20), || {
        state().is_ok_and(|s| s.io_inputs & sandcell_ipc::msg::IoInput::DoorClosed.bit() == 0)
    });
    let (ok, text) = cell_command(&domain, &config, &["check"]);
    assert!(!ok, "{text}");
    let line = text.lines().find(|l| l.contains(" safety: ")).unwrap_or_else(|| panic!("{text}"));
    assert!(
        line.starts_with("FAIL") && line.contains("the guard door is open: close it"),
        "{line}"
    );
    assert!(text.contains("1 of 7 checks failed: safety"), "{text}");
    drill("door-close");

    // The job goes on after the checks; a check of a job that is not paused is refused.
    wait_for("the door seen closed", Duration::from_secs(20), || {
        state().is_ok_and(|s| s.io_inputs & sandcell_ipc::msg::IoInput::DoorClosed.bit() != 0)
    });
    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(ok, "{text}");
    wait_for("a face done after the checks", Duration::from_secs(300), || {
        !common::cell::faces_done(&cell.journal()).is_empty()
    });
    let (ok, text) = cell_command(&domain, &config, &["check"]);
    assert!(!ok && text.contains("the job must be paused first"), "{text}");
    let (ok, text) = cell_command(&domain, &config, &["abort"]);
    assert!(ok, "{text}");
    assert!(!supervisor.wait_exit(Duration::from_secs(120)).success(), "aborted");
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}
