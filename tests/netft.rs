//! The Net F/T driver as a process against the fake Net F/T on loopback: scaling and the tool
//! transform on 10,000 samples, bias, losses and junk counted exactly, status faults and
//! silence reported at once, streaming re-established, the stream stopped on shutdown; a sensor
//! one driver drives refused to a second driver and to a cell; the calibration read from the
//! box's web server (its units converted, a config that differs named, the driver waiting while
//! the page is not served); `sandcell fake netft` against Python's NetFT package (PyPI).

mod common;

use std::time::{Duration, Instant};

use common::{Proc, spawn, stop};
use sandcell_ipc::msg::{
    DeviceOp, DeviceReply, DeviceRequest, Heartbeat, ReplyCode, SensorStatus, ServiceState,
    WrenchSample, sensor_flags,
};
use sandcell_ipc::port::{CellNode, Receiver};
use sandcell_ipc::runtime::create_node;
use sandcell_ipc::services::{HEARTBEAT, SENSOR_COMMAND, SENSOR_STATUS, WRENCH};
use sandcell_ipc::testing::TestDomain;
use sandcell_netft::fake::FakeNetFt;

const COUNTS_PER_FORCE: f64 = 1_000_000.0;
const COUNTS_PER_TORQUE: f64 = 2_000_000.0;

/// The driver's config: the sensor turned 90° about z, 80 mm below the object's origin.
fn driver_config(dir: &std::path::Path, sensor: std::net::SocketAddr) -> std::path::PathBuf {
    let path = dir.join("netft.toml");
    std::fs::write(
        &path,
        format!(
            "address = \"{sensor}\"\nbind = \"127.0.0.1:0\"\ncounts-per-force = \
             {COUNTS_PER_FORCE}\ncounts-per-torque = {COUNTS_PER_TORQUE}\n[tool]\n\
             rotation-rpy-deg = [0.0, 0.0, 90.0]\nsensor-origin-m = [0.0, 0.0, -0.08]\n"
        ),
    )
    .unwrap();
    path
}

/// The wrench in the tool frame of the fake's counts, computed by hand: T's x is −S's y, T's y
/// is S's x, and the torque gains r × F with r = (0, 0, −0.08).
fn expected(ft_sequence: u32) -> ([f64; 3], [f64; 3]) {
    let c = FakeNetFt::counts(ft_sequence).map(f64::from);
    let f = [-c[1] / COUNTS_PER_FORCE, c[0] / COUNTS_PER_FORCE, c[2] / COUNTS_PER_FORCE];
    let t = [-c[4] / COUNTS_PER_TORQUE, c[3] / COUNTS_PER_TORQUE, c[5] / COUNTS_PER_TORQUE];
    (f, [t[0] + 0.08 * f[1], t[1] - 0.08 * f[0], t[2]])
}

/// The test's ports, opened before the driver starts, so that they see its first heartbeats
/// and records (a receiver that opens later gets only a publisher's newest sample).
struct Ports {
    node: CellNode,
    beats: Receiver<Heartbeat>,
    wrenches: Receiver<WrenchSample>,
    statuses: Receiver<SensorStatus>,
}

impl Ports {
    fn open(domain: &TestDomain) -> Ports {
        let node = create_node("test", domain.domain()).unwrap();
        let beats = HEARTBEAT.receiver(&node, 64).unwrap();
        let wrenches = WRENCH.receiver(&node, 1024).unwrap();
        let statuses = SENSOR_STATUS.receiver(&node, 16).unwrap();
        Ports { node, beats, wrenches, statuses }
    }
}

struct Rig {
    domain: TestDomain,
    fake: FakeNetFt,
    ports: Ports,
    driver: Proc,
    dir: std::path::PathBuf,
}

impl Rig {
    fn start(tag: &str) -> Rig {
        let domain = TestDomain::new(tag);
        let fake = FakeNetFt::start("127.0.0.1:0".parse().unwrap(), 1000).unwrap();
        let dir = std::env::temp_dir().join(format!("sandcell-{}", domain.name()));
        std::fs::create_dir_all(&dir).unwrap();
        let config = driver_config(&dir, fake.addr());
        let ports = Ports::open(&domain);
        let driver =
            spawn(&domain, "netft", &["service", "netft", "--config", config.to_str().unwrap()]);
        Rig { domain, fake, ports, driver, dir }
    }

    fn finish(mut self) {
        drop(self.ports);
        stop(&mut self.driver);
        let stats = self.fake.stats();
        assert!(stats.stops >= 1 && !stats.streaming, "the driver stops the stream: {stats:?}");
        let _ = std::fs::remove_dir_all(&self.dir);
        assert!(
            self.domain.domain().leftovers().is_empty(),
            "{:?}",
            self.domain.domain().leftovers()
        );
    }
}

/// Heartbeats of one process.
fn next_heartbeat(beats: &Receiver<Heartbeat>, pid: u32, timeout: Duration) -> Option<Heartbeat> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        while let Some(sample) = beats.receive().unwrap() {
            if sample.payload().pid == pid {
                return Some(*sample.payload());
            }
        }
        beats.wait(Duration::from_millis(5)).unwrap();
    }
    None
}

fn wait_heartbeat(
    beats: &Receiver<Heartbeat>,
    pid: u32,
    timeout: Duration,
    what: &str,
    mut done: impl FnMut(&Heartbeat) -> bool,
) -> Heartbeat {
    let deadline = Instant::now() + timeout;
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match next_heartbeat(beats, pid, left) {
            Some(beat) if done(&beat) => return beat,
            Some(_) => {}
            None => panic!("no heartbeat {what} within {timeout:?}"),
        }
    }
}

/// Waits for the driver's first heartbeat past `starting`, which must say `ready`: the driver
/// is ready at the sensor's first record, not only once some fault has come and gone.
fn wait_ready(beats: &Receiver<Heartbeat>, pid: u32) -> Heartbeat {
    let beat = wait_heartbeat(beats, pid, Duration::from_secs(20), "past starting", |b| {
        b.state() != Some(ServiceState::Starting)
    });
    assert_eq!(beat.state(), Some(ServiceState::Ready), "{:?}", beat.fault.as_str());
    assert!(beat.fault.as_str().is_empty(), "{}", beat.fault.as_str());
    beat
}

fn next_wrench(wrenches: &Receiver<WrenchSample>, timeout: Duration) -> WrenchSample {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(sample) = wrenches.receive().unwrap() {
            return *sample.payload();
        }
        assert!(Instant::now() < deadline, "no wrench within {timeout:?}");
        wrenches.wait(Duration::from_millis(5)).unwrap();
    }
}

fn latest_status(statuses: &Receiver<SensorStatus>, timeout: Duration) -> SensorStatus {
    let deadline = Instant::now() + timeout;
    let mut newest = None;
    while Instant::now() < deadline {
        while let Some(sample) = statuses.receive().unwrap() {
            newest = Some(*sample.payload());
        }
        if let Some(status) = newest {
            return status;
        }
        statuses.wait(Duration::from_millis(20)).unwrap();
    }
    panic!("no sensor status within {timeout:?}")
}

fn status_until(
    statuses: &Receiver<SensorStatus>,
    timeout: Duration,
    what: &str,
    done: impl Fn(&SensorStatus) -> bool,
) -> SensorStatus {
    let deadline = Instant::now() + timeout;
    loop {
        let status = latest_status(statuses, Duration::from_secs(1));
        if done(&status) {
            return status;
        }
        assert!(
            Instant::now() < deadline,
            "no sensor status {what} within {timeout:?}: {status:?}"
        );
    }
}

#[test]
fn ten_thousand_samples_are_published_scaled_into_the_tool_frame_and_biased_on_request() {
    let rig = Rig::start("ftscale");
    let Ports { node, beats, wrenches, statuses } = &rig.ports;
    let pid = rig.driver.pid();
    wait_ready(beats, pid);

    let mut previous: Option<WrenchSample> = None;
    for _ in 0..10_000 {
        let w = next_wrench(wrenches, Duration::from_secs(2));
        let (force, torque) = expected(w.sensor_sequence as u32);
        for k in 0..3 {
            assert!((w.force[k] - force[k]).abs() < 1e-9, "{w:?} vs {force:?}");
            assert!((w.torque[k] - torque[k]).abs() < 1e-9, "{w:?} vs {torque:?}");
        }
        assert_eq!(w.sensor_flags, sensor_flags::UNBIASED, "{w:?}");
        assert_eq!(w.sensor_status, 0);
        if let Some(p) = previous {
            assert_eq!(w.stamp.seq, p.stamp.seq + 1, "published without a gap");
            assert_eq!(w.sensor_sequence, p.sensor_sequence + 1, "every record published");
            assert!(w.stamp.cell_time_ns > p.stamp.cell_time_ns);
        }
        previous = Some(w);
    }
    // The status is published every 100 ms: wait for the one that counts them all.
    let status =
        status_until(statuses, Duration::from_secs(2), "counting 10,000", |s| s.received >= 10_000);
    assert_eq!((status.lost, status.rejected, status.out_of_order), (0, 0, 0), "{status:?}");

    // Bias: the reply comes once the records are averaged; from then on every sample is the
    // raw wrench less one constant bias.
    let client = SENSOR_COMMAND.client(node).unwrap();
    let bias =
        DeviceRequest { request_id: 7, op: DeviceOp::Bias.code(), ..DeviceRequest::default() };
    let reply: DeviceReply = client.call(bias, Duration::from_secs(3)).unwrap();
    assert_eq!(reply.status.code(), Some(ReplyCode::Ok), "{:?}", reply.status.message.as_str());
    while wrenches.receive().unwrap().is_some() {}
    let mut offset: Option<[f64; 6]> = None;
    for _ in 0..100 {
        let w = next_wrench(wrenches, Duration::from_secs(2));
        assert_eq!(w.sensor_flags, 0, "biased: {w:?}");
        let (force, torque) = expected(w.sensor_sequence as u32);
        let d: [f64; 6] = core::array::from_fn(|k| {
            if k < 3 { force[k] - w.force[k] } else { torque[k - 3] - w.torque[k - 3] }
        });
        match offset {
            None => offset = Some(d),
            Some(o) => assert!(o.iter().zip(d).all(|(a, b)| (a - b).abs() < 1e-9), "{o:?} {d:?}"),
        }
    }
    assert!(offset.unwrap().iter().any(|v| v.abs() > 1e-3), "the bias is not zero");

    // An operation a force sensor does not have is refused by name.
    let brake =
        DeviceRequest { request_id: 8, op: DeviceOp::Brake.code(), ..DeviceRequest::default() };
    let reply: DeviceReply = client.call(brake, Duration::from_secs(3)).unwrap();
    assert_eq!(reply.status.code(), Some(ReplyCode::InvalidRequest));
    assert!(reply.status.message.as_str().contains("brake"), "{}", reply.status.message.as_str());
    drop(client);
    rig.finish();
}

#[test]
fn losses_junk_status_faults_and_silence_are_counted_and_reported_and_streaming_resumes() {
    let rig = Rig::start("ftfault");
    let Ports { beats, wrenches, statuses, .. } = &rig.ports;
    let pid = rig.driver.pid();
    wait_ready(beats, pid);

    // Dropped records, short and garbage datagrams: counted exactly, the driver goes on.
    rig.fake.drop_next(37);
    rig.fake.send_short(5);
    rig.fake.send_garbage(7);
    let status = status_until(statuses, Duration::from_secs(5), "with the losses", |s| {
        s.lost >= 37 && s.rejected >= 12
    });
    assert_eq!(status.lost, rig.fake.stats().dropped, "{status:?}");
    assert_eq!((status.lost, status.rejected, status.out_of_order), (37, 12, 0), "{status:?}");
    while wrenches.receive().unwrap().is_some() {}
    next_wrench(wrenches, Duration::from_secs(1));

    // A status fault: flagged on the very record, and the heartbeat says so at once.
    while beats.receive().unwrap().is_some() {}
    rig.fake.set_status(0x8000_0000);
    let faulty = loop {
        let w = next_wrench(wrenches, Duration::from_secs(2));
        if w.sensor_status != 0 {
            break w;
        }
    };
    assert_ne!(faulty.sensor_flags & sensor_flags::FAULT, 0);
    // (A stall of the machine can degrade the driver by a silence of its own meanwhile.)
    let beat = wait_heartbeat(beats, pid, Duration::from_secs(2), "with the status fault", |b| {
        b.state() == Some(ServiceState::Degraded) && b.fault.as_str().contains("0x80000000")
    });
    let report_ms = (beat.stamp.publish_mono_ns as f64 - faulty.stamp.cell_time_ns as f64) * 1e-6;
    println!("status fault reported {report_ms:.3} ms after its record arrived");
    // At once: in the loop round that took the record, before the driver takes the next one (a
    // periodic heartbeat could come 100 records later). The order is the check, not the time: a
    // stall of the machine can delay the round itself by milliseconds.
    let next = next_wrench(wrenches, Duration::from_secs(2));
    assert!(next.sensor_sequence > faulty.sensor_sequence, "{next:?} after {faulty:?}");
    assert!(
        beat.stamp.publish_mono_ns < next.stamp.cell_time_ns,
        "the status fault was reported after the driver took the next record"
    );
    rig.fake.set_status(0);
    wait_heartbeat(beats, pid, Duration::from_secs(2), "ready again", |b| {
        b.state() == Some(ServiceState::Ready)
    });

    // Silence (the box reboots): reported 3 ms after the last record, streaming asked for again
    // and re-established.
    let silences_before = latest_status(statuses, Duration::from_secs(2)).silences;
    let rebooted_ns = sandcell_ipc::runtime::mono_now_ns();
    rig.fake.reboot(Duration::from_millis(400));
    // The loop times (`cell_time_ns`) of the driver's other heartbeats since the reboot.
    let mut others = Vec::new();
    let beat = wait_heartbeat(beats, pid, Duration::from_secs(2), "silent", |b| {
        let silent = b.stamp.publish_mono_ns > rebooted_ns
            && b.state() == Some(ServiceState::Degraded)
            && b.fault.as_str().contains("no record");
        if !silent && b.stamp.publish_mono_ns > rebooted_ns {
            others.push(b.stamp.cell_time_ns);
        }
        silent
    });
    // The newest record before the report (the receiver holds the last 1024).
    let mut last: Option<WrenchSample> = None;
    while let Some(sample) = wrenches.receive().unwrap() {
        let w = *sample.payload();
        if w.stamp.cell_time_ns < beat.stamp.publish_mono_ns {
            last = Some(w);
        }
    }
    let last = last.expect("records before the silence");
    let silent_ms = (beat.stamp.publish_mono_ns as f64 - last.stamp.cell_time_ns as f64) * 1e-6;
    println!("silence reported {silent_ms:.3} ms after the last record");
    assert!(silent_ms >= 3.0, "the limit is 3 ms: {silent_ms}");
    // Noticed in the first loop round past the limit: no heartbeat of a round at or past it
    // says anything else. (How late that round runs depends on the machine's load; the rule
    // itself is unit-tested in link.rs.)
    let limit_ns = last.stamp.cell_time_ns + 3_000_000;
    assert!(
        others.iter().all(|&round_ns| round_ns < limit_ns),
        "a heartbeat of a loop round past the silence limit did not report it: {:?} ms past",
        others.iter().map(|&t| (t as f64 - limit_ns as f64) * 1e-6).collect::<Vec<_>>()
    );
    let back = wait_heartbeat(beats, pid, Duration::from_secs(5), "streaming again", |b| {
        b.state() == Some(ServiceState::Ready)
    });
    assert!(back.fault.as_str().is_empty());
    let after = next_wrench(wrenches, Duration::from_secs(1));
    assert!(after.sensor_sequence > last.sensor_sequence);
    // (A stall of this shared machine can add a silence of its own.)
    let status = status_until(statuses, Duration::from_secs(2), "streaming again", |s| {
        s.silences > silences_before && s.silent == 0
    });
    assert!(status.start_requests >= 2 && rig.fake.stats().starts >= 2, "{status:?}");
    assert_eq!(status.lost, 37, "a new stream is no loss: {status:?}");
    // cellscope decodes the driver's status.
    let echo = std::process::Command::new(env!("CARGO_BIN_EXE_cellscope"))
        .args(["echo", "sandcell/sensor/status", "--json", "--count", "1", "--duration-s", "5"])
        .envs(rig.domain.env())
        .output()
        .unwrap();
    let line: serde_json::Value = serde_json::from_slice(&echo.stdout).expect("one JSON line");
    assert_eq!(line["lost"], 37, "{line}");
    assert_eq!(line["rejected"], 12, "{line}");
    rig.finish();
}

#[test]
fn without_a_sensor_the_driver_waits_and_a_bias_fails_with_the_reason() {
    let domain = TestDomain::new("ftnone");
    // A port nobody serves.
    let unused = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let node = create_node("test", domain.domain()).unwrap();
    let beats = HEARTBEAT.receiver(&node, 64).unwrap();
    let mut driver =
        spawn(&domain, "netft", &["service", "netft", "--address", &unused.to_string()]);
    let beat = wait_heartbeat(&beats, driver.pid(), Duration::from_secs(20), "any", |_| true);
    assert_eq!(beat.state(), Some(ServiceState::Starting), "not ready without a record");
    let client = SENSOR_COMMAND.client(&node).unwrap();
    let bias =
        DeviceRequest { request_id: 1, op: DeviceOp::Bias.code(), ..DeviceRequest::default() };
    let reply: DeviceReply = client.call(bias, Duration::from_secs(5)).unwrap();
    assert_eq!(reply.status.code(), Some(ReplyCode::Failed));
    assert!(
        reply.status.message.as_str().contains("0 of the 32 records"),
        "{}",
        reply.status.message.as_str()
    );
    drop((beats, client, node));
    stop(&mut driver);
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

#[test]
fn a_sensor_another_driver_drives_is_refused_to_a_second_driver_and_to_a_cell() {
    let rig = Rig::start("ftowned");
    wait_ready(&rig.ports.beats, rig.driver.pid());
    let owner = format!("already driven by pid {} (", rig.driver.pid());

    // A second driver of the same sensor, in a domain of its own.
    let other = TestDomain::new("ftsecond");
    let config = rig.dir.join("netft.toml");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_sandcell"))
        .args(["service", "netft", "--config", config.to_str().unwrap()])
        .envs(other.env())
        .output()
        .unwrap();
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains(&owner) && stderr.contains(&rig.fake.addr().to_string()), "{stderr}");

    // A cell whose sensor it is: refused before any of its services starts.
    let cell_domain = TestDomain::new("ftcell");
    let cell = common::cell::CellDir::with("ftowned", |text| {
        text.replace("clock = \"lockstep\"", "clock = \"realtime\"").replace(
            "[devices.sensor]\nbackend = \"sim\"",
            &format!(
                "[devices.sensor]\nbackend = \"netft\"\nnetft = {{ address = \"{}\" }}\n\n\
                 [services.sensor]\nbuiltin = \"netft\"",
                rig.fake.addr()
            ),
        )
    });
    let (ok, text) =
        common::cell::run_to_end(&cell_domain, &cell.config(), Duration::from_secs(60));
    assert!(!ok && text.contains("devices.sensor: ") && text.contains(&owner), "{text}");
    assert!(!cell.0.join("state/logs").exists(), "refused before anything started");

    // The first driver never noticed.
    let sample = next_wrench(&rig.ports.wrenches, Duration::from_secs(5));
    assert!(sample.stamp.seq > 0);
    rig.finish();
}

#[test]
fn a_bad_driver_config_is_refused_with_the_key() {
    let domain = TestDomain::new("ftbad");
    let dir = std::env::temp_dir().join(format!("sandcell-{}", domain.name()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("netft.toml");
    std::fs::write(&path, "counts-per-force = -1\n").unwrap();
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_sandcell"))
        .args(["service", "netft", "--config", path.to_str().unwrap()])
        .envs(domain.env())
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    assert!(!output.status.success());
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("counts-per-force") && stderr.contains("netft.toml"), "{stderr}");
}

/// The driver's config without counts: the calibration comes from the box's web server.
fn self_describing_config(
    dir: &std::path::Path,
    fake: &FakeNetFt,
    extra: &str,
) -> std::path::PathBuf {
    let path = dir.join("netft.toml");
    let text = format!(
        "address = \"{}\"\nbind = \"127.0.0.1:0\"\nhttp-port = {}\n{extra}",
        fake.addr(),
        fake.http_addr().port()
    );
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn the_driver_scales_by_the_calibration_the_box_serves_and_names_a_config_that_differs() {
    use sandcell_netft::calibration::{Calibration, ForceUnit, TorqueUnit};
    // A box configured for lbf and lbf-in: 1,000,000 counts per lbf is 224,809 per N.
    let calibration = Calibration {
        counts_per_force: 1_000_000.0,
        counts_per_torque: 500_000.0,
        force_unit: ForceUnit::Lbf,
        torque_unit: TorqueUnit::LbfIn,
        serial: "FT-TEST-7".into(),
        ..Calibration::default()
    };
    let any = "127.0.0.1:0".parse().unwrap();
    let fake = FakeNetFt::start_with(any, any, 1000, calibration.clone()).unwrap();
    fake.set_calibration(None);
    let domain = TestDomain::new("ftcal");
    let dir = std::env::temp_dir().join(format!("sandcell-{}", domain.name()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = self_describing_config(&dir, &fake, "");
    let ports = Ports::open(&domain);
    let mut driver =
        spawn(&domain, "netft", &["service", "netft", "--config", config.to_str().unwrap()]);

    // The web server off: the driver waits for the calibration, saying where it looked, and
    // asks for no records.
    let page = format!("http://{}/netftapi2.xml", fake.http_addr());
    let waiting =
        wait_heartbeat(&ports.beats, driver.pid(), Duration::from_secs(20), "waiting", |b| {
            b.state() == Some(ServiceState::Degraded)
        });
    let why = waiting.fault.as_str();
    assert!(why.contains("waiting for the sensor's calibration") && why.contains(&page), "{why}");
    assert!(why.contains("counts-per-force and counts-per-torque"), "{why}");
    assert_eq!(fake.stats().starts, 0, "no stream asked for without a calibration");

    // Served again: read within its retry, then every sample scaled by the box's units.
    fake.set_calibration(Some(calibration));
    wait_heartbeat(&ports.beats, driver.pid(), Duration::from_secs(20), "ready", |b| {
        b.state() == Some(ServiceState::Ready)
    });
    assert!(fake.pages_served() >= 1);
    let (per_n, per_nm) = (1e6 / 4.448_221_615_260_5, 5e5 / (4.448_221_615_260_5 * 0.0254));
    for _ in 0..1000 {
        let w = next_wrench(&ports.wrenches, Duration::from_secs(2));
        let c = FakeNetFt::counts(w.sensor_sequence as u32).map(f64::from);
        for k in 0..3 {
            assert!((w.force[k] - c[k] / per_n).abs() < 1e-9, "{w:?}");
            assert!((w.torque[k] - c[k + 3] / per_nm).abs() < 1e-9, "{w:?}");
        }
    }
    drop(ports);
    stop(&mut driver);

    // A config that gives other counts: its own are used, and the difference is logged with
    // the box's calibration.
    let config = self_describing_config(
        &dir,
        &fake,
        "counts-per-force = 1000000\ncounts-per-torque = 1000000\n",
    );
    let log = dir.join("driver.log");
    let ports = Ports::open(&domain);
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_sandcell"))
        .args(["service", "netft", "--config", config.to_str().unwrap()])
        .envs(domain.env())
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    wait_ready(&ports.beats, child.id());
    let w = next_wrench(&ports.wrenches, Duration::from_secs(2));
    let c = FakeNetFt::counts(w.sensor_sequence as u32).map(f64::from);
    assert!((w.force[2] - c[2] / 1e6).abs() < 1e-9, "the config's counts: {w:?}");
    drop(ports);
    // SAFETY: plain syscall on a child this test started.
    assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) }, 0);
    assert!(child.wait().unwrap().success());
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.contains("calibration mismatch")
            && text.contains("counts-per-force = 1000000 counts/N where the box says 224808.9")
            && text.contains("FT-TEST-7"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// A loopback address of the test's own (the NetFT package talks to port 49152 only).
fn own_loopback_ip() -> std::net::Ipv4Addr {
    let pid = std::process::id();
    std::net::Ipv4Addr::new(127, 77, (pid % 250 + 1) as u8, (pid / 250 % 250 + 1) as u8)
}

#[test]
fn pythons_netft_package_streams_from_the_fake_program_the_counts_it_documents() {
    let site = common::netns::site_packages(&["NetFT==2.0.1"], "netft-2.0.1", "NetFT");
    let domain = TestDomain::new("ftpy");
    let ip = own_loopback_ip();
    let bind = format!("{ip}:49152");
    let mut fake = common::spawn_with(
        &domain,
        "fake-netft",
        &["fake", "netft", "--bind", &bind, "--http-port", "0"],
        std::process::Stdio::piped(),
    );
    let listening = fake.json(Duration::from_secs(20));
    assert_eq!(listening["rdt"], bind.as_str(), "{listening}");
    let http: std::net::SocketAddr = listening["http"].as_str().unwrap().parse().unwrap();

    let records = 3000;
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/netft/python_client.py");
    let out = std::process::Command::new("python3")
        .arg(script)
        .args([ip.to_string(), records.to_string(), http.port().to_string()])
        .env("PYTHONPATH", &site)
        .output()
        .expect("python3 (the test runs Python's NetFT package)");
    assert!(out.status.success(), "NetFT client: {}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();

    // Every record NetFT read: the counts the fake documents for its sequence number, in
    // order, none twice.
    let streamed: Vec<&serde_json::Value> =
        lines.iter().filter(|l| l.get("ft_sequence").is_some()).collect();
    assert_eq!(streamed.len(), records + 1, "the stream and one single measurement");
    let mut previous = 0;
    for line in &streamed {
        let seq = line["ft_sequence"].as_u64().unwrap() as u32;
        let counts: Vec<i64> =
            line["counts"].as_array().unwrap().iter().map(|v| v.as_i64().unwrap()).collect();
        let documented: Vec<i64> = FakeNetFt::counts(seq).iter().map(|&c| i64::from(c)).collect();
        assert_eq!(counts, documented, "record {seq}: {line}");
        if line.get("single").is_none() {
            assert!(seq > previous, "in order: {seq} after {previous}");
            previous = seq;
        }
    }
    // The configuration page, read with Python's own HTTP client and XML parser.
    let page = lines.iter().find(|l| l.get("page").is_some()).expect("the page");
    assert_eq!(page["root"], "netft");
    let p = &page["page"];
    assert_eq!(
        (p["cfgcpf"].as_str(), p["cfgcpt"].as_str()),
        (Some("1000000"), Some("1000000")),
        "{p}"
    );
    assert_eq!((p["cfgfu"].as_str(), p["cfgtu"].as_str()), (Some("2"), Some("3")), "{p}");
    assert_eq!((p["scfgfu"].as_str(), p["scfgtu"].as_str()), (Some("N"), Some("Nm")), "{p}");

    // The fake counted the client's requests: a stream, its stop, one single record.
    fake.send_line("stats");
    let stats = fake.json(Duration::from_secs(5));
    assert!(stats["starts"].as_u64() >= Some(2) && stats["stops"].as_u64() >= Some(1), "{stats}");
    assert_eq!(stats["bad_requests"], 0, "{stats}");
    assert!(stats["pages"].as_u64() >= Some(1), "{stats}");
    fake.send_line("nonsense 3");
    let refused = fake.json(Duration::from_secs(5));
    assert!(
        refused["error"].as_str().unwrap().contains("unknown command \"nonsense\""),
        "{refused}"
    );
    fake.send_line("quit");
    let stopped = fake.json(Duration::from_secs(5));
    assert_eq!(stopped["stopped"], true, "{stopped}");
    fake.wait_success(Duration::from_secs(10));
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}

/// A port of each kind nobody holds now on loopback: (UDP, TCP).
fn free_ports() -> (u16, u16) {
    let udp = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let tcp = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    (udp, tcp)
}

#[test]
fn the_quick_cell_senses_its_contact_through_the_net_ft_driver_from_the_simulators_box() {
    use common::cell::{CellDir, cell_command, faces_done, wait_for};
    use sandcell_ipc::msg::{Health, JobState};
    use sandcell_supervisor::journal::Record;
    // The simulator serves its sensor as a Net F/T box, the cell's Net F/T driver reads it:
    // the contact force is controlled through the hardware protocol.
    let (udp, tcp) = free_ports();
    let domain = TestDomain::new("ftsim");
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let quick_sim = repo.join("cells/quick/sim.toml");
    let cell = CellDir::with("ftsim", |text| {
        let sim = std::env::temp_dir()
            .join(format!("sandcell-cell-ftsim-{}", std::process::id()))
            .join("sim.toml");
        let netft = format!("\n[netft]\nbind = \"127.0.0.1:{udp}\"\nhttp-port = {tcp}\n");
        std::fs::write(&sim, std::fs::read_to_string(&quick_sim).unwrap() + &netft).unwrap();
        let sensor = format!(
            "[devices.sensor]\nbackend = \"netft\"\nnetft = {{ address = \"127.0.0.1:{udp}\", \
             bind = \"127.0.0.1:0\", http-port = {tcp} }}\n\n[services.sensor]\nbuiltin = \"netft\""
        );
        text.replace("clock = \"lockstep\"", "clock = \"realtime\"")
            .replace("[devices.sensor]\nbackend = \"sim\"", &sensor)
            .replace(&format!("{:?}", quick_sim.display().to_string()), &format!("{sim:?}"))
    });
    let config = cell.config();
    let mut supervisor = spawn(&domain, "supervisor", &["run", "--config", &config, "--paused"]);
    let state =
        || sandcell_supervisor::control::cell_state(domain.domain(), Duration::from_secs(2));
    wait_for("paused with every service healthy", Duration::from_secs(120), || {
        state().is_ok_and(|s| {
            s.state() == Some(JobState::Paused)
                && s.services().iter().all(|h| h.health == Health::Healthy.code())
        })
    });
    let (ok, text) = cell_command(&domain, &config, &["check"]);
    println!("{text}");
    assert!(ok, "{text}");
    assert!(text.contains("sensor: biased; 500 wrenches"), "{text}");

    let (ok, text) = cell_command(&domain, &config, &["resume"]);
    assert!(ok, "{text}");
    wait_for("a face done", Duration::from_secs(600), || !faces_done(&cell.journal()).is_empty());
    let (ok, text) = cell_command(&domain, &config, &["abort"]);
    assert!(ok, "{text}");
    assert!(!supervisor.wait_exit(Duration::from_secs(120)).success(), "aborted");
    let records = cell.journal();
    assert!(faces_done(&records)[0].1, "the first face passed: {records:?}");
    let sanded = records
        .iter()
        .find_map(|r| match r {
            Record::Sanded { force_mean_n, force_rms_error_n, .. } => {
                Some((*force_mean_n, *force_rms_error_n))
            }
            _ => None,
        })
        .expect("a face was sanded");
    println!("through the Net F/T: {sanded:?} (mean N, RMS error N)");
    assert!((sanded.0 + 25.0).abs() < 1.0, "the contact force held at 25 N: {sanded:?}");
    assert!(domain.domain().leftovers().is_empty(), "{:?}", domain.domain().leftovers());
}
