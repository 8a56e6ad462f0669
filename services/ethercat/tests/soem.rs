//! The emulated drives against a MainDevice no one here wrote: SOEM, through the `pysoem`
//! package from PyPI (installed by the test into a temporary folder). In a network namespace
//! of the test's own, on a veth pair: SOEM scans the segment, finds four drives with their
//! identity, reads their SII and their PDO mapping over CoE, maps the process data, brings
//! them to OP, walks a drive's CiA 402 state machine to operation enabled with the controlword
//! and sees its position move under a commanded torque as the test's plant moves it.
//!
//! Needs root (namespaces, raw sockets), as CI has; elsewhere it says so and passes.

use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use sandcell_ethercat::cia402::AxisScale;
use sandcell_ethercat::emulator::sii::Identity;
use sandcell_ethercat::emulator::{DriveSpec, Segment};
use sandcell_ethercat::link::RawLink;

fn root_user() -> bool {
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

/// A network namespace with a veth pair in it (both ends: nothing outside is touched);
/// deleted, with the pair, when dropped.
struct Namespace {
    name: String,
    main_end: String,
    drive_end: String,
}

impl Namespace {
    fn new(tag: &str) -> Self {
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
}

/// Moves the calling thread into the network namespace `name` (a network namespace is per
/// thread).
fn enter(name: &str) {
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

impl Drop for Namespace {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "delete", &self.name]).status();
    }
}

/// A folder of the test's own, removed when dropped.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

const VENDOR: u32 = 0x0000_0AB5;
const PRODUCT: u32 = 0x5343_0402;

fn specs() -> Vec<DriveSpec> {
    (0..4)
        .map(|i| DriveSpec {
            identity: Identity { vendor: VENDOR, product: PRODUCT, revision: 3, serial: 100 + i },
            alias: 0,
            name: "sandcell servo drive".to_owned(),
            scale: AxisScale {
                counts_per_unit: 1e6,
                rated_torque_nm: 1.0,
                effort_per_motor_torque: 10.0,
            },
            max_torque_per_mille: 3000,
        })
        .collect()
}

const SCRIPT: &str = r#"
import json, sys, time
import pysoem

m = pysoem.Master()
m.open(sys.argv[1])
out = {"found": m.config_init()}
out["slaves"] = [
    {"man": s.man, "id": s.id, "rev": s.rev, "name": s.name,
     "identity": int.from_bytes(s.sdo_read(0x1018, 2), "little"),
     "rx": s.sdo_read(0x1C12, 1).hex(), "rx_entries": s.sdo_read(0x1600, 0)[0]}
    for s in m.slaves]
out["dc"] = m.config_dc()
out["iomap"] = m.config_map()
out["safeop"] = m.state_check(pysoem.SAFEOP_STATE, 2_000_000)
m.state = pysoem.OP_STATE
m.send_processdata()
m.receive_processdata(2000)
m.write_state()
deadline = time.time() + 5
while time.time() < deadline:
    m.send_processdata()
    m.receive_processdata(2000)
    if m.state_check(pysoem.OP_STATE, 1000) == pysoem.OP_STATE:
        break
out["op"] = m.read_state()
out["states"] = [s.state for s in m.slaves]

def exchange(controlword, torque):
    for s in m.slaves:
        s.output = controlword.to_bytes(2, "little") + torque.to_bytes(2, "little", signed=True) + bytes([10, 0])
    m.send_processdata()
    wkc = m.receive_processdata(2000)
    s = m.slaves[0].input
    return wkc, int.from_bytes(s[0:2], "little"), int.from_bytes(s[2:6], "little", signed=True)

walk = [exchange(cw, 0) for cw in (0x06, 0x07, 0x0F)]
out["walk"] = [status for _, status, _ in walk]
out["expected_wkc"] = m.expected_wkc
before = exchange(0x0F, 0)[2]
moved = [exchange(0x0F, 200)[2] for _ in range(10)]
out["positions"] = [before] + moved
m.state = pysoem.INIT_STATE
m.write_state()
m.close()
print(json.dumps(out))
"#;

#[test]
fn soem_finds_the_four_drives_maps_them_reaches_op_and_moves_a_joint() {
    if !root_user() {
        println!("not root: no network namespace of the test's own, nothing checked");
        return;
    }
    let dir = TempDir(std::env::temp_dir().join(format!("sandcell-soem-{}", std::process::id())));
    std::fs::create_dir_all(&dir.0).unwrap();
    let site = dir.0.join("python");
    let pip = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--target"])
        .arg(&site)
        .arg("pysoem")
        .output()
        .expect("python3 with pip (the test installs the pysoem package from PyPI)");
    assert!(pip.status.success(), "pip install pysoem: {}", String::from_utf8_lossy(&pip.stderr));

    let ns = Namespace::new("soem");
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let drives = {
        let (stop, ns_name, drive_end) = (stop.clone(), ns.name.clone(), ns.drive_end.clone());
        std::thread::spawn(move || {
            enter(&ns_name);
            let link = RawLink::open(&drive_end).expect("the drives' end of the veth pair");
            ready_tx.send(()).unwrap();
            let mut segment = Segment::new(specs(), true);
            let start = Instant::now();
            let now = move || start.elapsed().as_nanos() as u64;
            let mut buffer = vec![0u8; 2048];
            let (mut frames, mut exchanges, mut dropped) = (0u64, 0u64, 0u64);
            // The plant: each joint moves 1 µm per exchange and per newton of its effort.
            let mut positions = [0.0f64; 4];
            while !stop.load(Ordering::Relaxed) {
                let answered = segment
                    .answer(
                        &link,
                        &mut buffer,
                        Duration::from_millis(10),
                        &now,
                        &mut dropped,
                        &mut |drives| {
                            for (drive, q) in drives.iter_mut().zip(&mut positions) {
                                let effort = drive.effort().unwrap_or(0.0);
                                *q += effort * 1e-6;
                                drive.set_feedback(*q, 0.0, effort);
                            }
                        },
                    )
                    .expect("the drives' link");
                if let Some(processed) = answered {
                    frames += 1;
                    exchanges += u64::from(processed.exchange);
                }
                segment.poll(now());
            }
            (frames, exchanges, dropped)
        })
    };
    ready_rx.recv_timeout(Duration::from_secs(10)).expect("the drives' link opened");

    let python = Command::new("ip")
        .args(["netns", "exec", &ns.name, "python3", "-c", SCRIPT, &ns.main_end])
        .env("PYTHONPATH", &site)
        .output()
        .unwrap();
    stop.store(true, Ordering::Relaxed);
    let (frames, exchanges, dropped) = drives.join().unwrap();
    let stdout = String::from_utf8_lossy(&python.stdout);
    assert!(python.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&python.stderr));
    let out: serde_json::Value = serde_json::from_str(stdout.trim()).expect("SOEM's report");
    assert_eq!(out["found"], 4, "{out}");
    for slave in out["slaves"].as_array().unwrap() {
        assert_eq!(
            (slave["man"].as_u64(), slave["id"].as_u64()),
            (Some(VENDOR.into()), Some(PRODUCT.into())),
            "{slave}"
        );
        assert_eq!(slave["rev"], 3);
        assert_eq!(slave["name"], "sandcell servo drive");
        assert_eq!(slave["identity"].as_u64(), Some(PRODUCT.into()), "0x1018:02 over CoE");
        assert_eq!(slave["rx"], "0016", "0x1C12:01 = 0x1600");
        assert_eq!(slave["rx_entries"], 4);
    }
    assert_eq!(out["dc"], 1, "distributed clocks found: {out}");
    assert_eq!(out["iomap"], 4 * (6 + 14), "the mapping SOEM read over CoE: {out}");
    assert_eq!(out["safeop"], 4, "SAFE-OP");
    assert_eq!(out["op"], 8, "OP: {out}");
    assert!(out["states"].as_array().unwrap().iter().all(|s| s == 8), "{out}");
    let walk: Vec<u64> =
        out["walk"].as_array().unwrap().iter().map(|s| s.as_u64().unwrap() & 0x6F).collect();
    assert_eq!(walk, [0x21, 0x23, 0x27], "ready to switch on, switched on, operation enabled");
    // 200 ‰ of 1 N·m through 10 N per N·m: 2 N, 2 µm (2 counts) per exchange.
    let positions: Vec<i64> =
        out["positions"].as_array().unwrap().iter().map(|p| p.as_i64().unwrap()).collect();
    let steps: Vec<i64> = positions.windows(2).map(|w| w[1] - w[0]).collect();
    assert_eq!(steps, vec![2; 10], "{positions:?}");
    assert!(exchanges >= 14 && frames > exchanges, "{frames} frames, {exchanges} exchanges");
    assert_eq!(dropped, 0);
}
