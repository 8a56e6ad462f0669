//! Whether a cell config's hardware devices can be reached from this PC, device by device,
//! without starting anything (`sandcell config check`): the EtherCAT port is there and up, the
//! Net F/T's web server serves its calibration, the Modbus devices answer every point of their
//! maps, the ROS 2 router accepts a TCP connection, the scan folder is there. A device not reached is named with its address
//! and what to look at; the config itself may still be right.

use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::path::Path;
use std::time::Duration;

use crate::config::{CellConfig, DeviceSettings};

/// How long one attempt to reach a device may take.
const TIMEOUT: Duration = Duration::from_secs(1);

/// One device's line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Reach {
    /// The device (`robot`, `sensor`, `scanner`, `io`, `belt`).
    pub device: String,
    /// Its backend's name.
    pub backend: String,
    /// Reached (or nothing to reach: simulated).
    pub ok: bool,
    /// What was found, or what failed and what to do.
    pub detail: String,
}

impl std::fmt::Display for Reach {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mark = if self.ok { "ok  " } else { "FAIL" };
        write!(f, "{mark} devices.{} ({}): {}", self.device, self.backend, self.detail)
    }
}

/// Tries every device of `config` in turn.
pub fn reach_devices(config: &CellConfig) -> Vec<Reach> {
    config
        .devices
        .all()
        .into_iter()
        .map(|(device, settings)| {
            let backend = settings.backend;
            let (ok, detail) = match config.device_settings(device, settings, backend) {
                Ok(checked) => reach(device, &checked),
                Err(message) => (false, message),
            };
            Reach { device: device.to_owned(), backend: backend.name().to_owned(), ok, detail }
        })
        .collect()
}

fn reach(device: &str, settings: &DeviceSettings) -> (bool, String) {
    match settings {
        DeviceSettings::Sim => (true, "simulated: nothing to reach".to_owned()),
        DeviceSettings::Ethercat(text) => {
            match sandcell_ethercat::driver::EthercatConfig::parse(text, "ethercat") {
                Ok(c) => interface(&c.interface),
                Err(e) => (false, e.to_string()),
            }
        }
        DeviceSettings::Netft(text) => match sandcell_netft::NetFtConfig::parse(text, "netft") {
            Ok(c) => netft(&c),
            Err(e) => (false, e.to_string()),
        },
        DeviceSettings::Files(folder) => files(folder),
        DeviceSettings::Modbus(text) => modbus(device, text),
        DeviceSettings::Ros2(text) => {
            match sandcell_gateway::scanner::Ros2ScannerConfig::parse(text, "ros2") {
                Ok(c) => ros2(&c.connect, &c.topic),
                Err(e) => (false, e),
            }
        }
    }
}

/// The EtherCAT port: there, and its link up.
fn interface(name: &str) -> (bool, String) {
    let dir = Path::new("/sys/class/net").join(name);
    if !dir.is_dir() {
        return (
            false,
            format!(
                "no network interface {name:?} on this PC: check the name against the ports `ip link` lists"
            ),
        );
    }
    let read = |file: &str| {
        std::fs::read_to_string(dir.join(file)).map(|s| s.trim().to_owned()).unwrap_or_default()
    };
    let (state, carrier) = (read("operstate"), read("carrier"));
    if carrier == "1" || state == "up" {
        (
            true,
            format!(
                "interface {name} is up (the drives themselves: `sandcell ethercat scan --interface {name}`)"
            ),
        )
    } else {
        (
            false,
            format!(
                "interface {name} is {state} without a link: check the cable to the first drive, and `ip link set {name} up`"
            ),
        )
    }
}

/// The Net F/T: its web server serves its configuration.
fn netft(config: &sandcell_netft::NetFtConfig) -> (bool, String) {
    use sandcell_netft::calibration;
    match calibration::fetch(config.address, config.http_port, TIMEOUT) {
        Ok(cal) => {
            let text = format!(
                "{} serves {}",
                calibration::document_url(config.address, config.http_port),
                cal.describe()
            );
            match calibration::resolve(config, Ok(cal)) {
                Ok(scale) => match scale.mismatch {
                    Some(mismatch) => {
                        (false, format!("{text}; {mismatch}: correct or remove them"))
                    }
                    None => (true, text),
                },
                Err(e) => (false, e.to_string()),
            }
        }
        Err(e) => (
            false,
            format!("not reached: {e}: check the box's power, its network cable and its address"),
        ),
    }
}

/// A Modbus device: every point of its map read once.
fn modbus(device: &str, text: &str) -> (bool, String) {
    use sandcell_modbus::config::{BeltMap, IoMap};
    let key = format!("devices.{device}.modbus");
    let (address, readout) = if device == "io" {
        match IoMap::parse(text, &key) {
            Ok(map) => (map.address.clone(), sandcell_modbus::read::io(&map)),
            Err(e) => return (false, e.to_string()),
        }
    } else {
        match BeltMap::parse(text, &key) {
            Ok(map) => (map.address.clone(), sandcell_modbus::read::belt(&map)),
            Err(e) => return (false, e.to_string()),
        }
    };
    match readout {
        Ok(r) if r.refused.is_empty() => {
            (true, format!("Modbus TCP at {address} answers every point of its map"))
        }
        Ok(r) => (
            false,
            format!(
                "Modbus TCP at {address} refuses {} of its map's points: {} (the map is not the \
                 device's: `sandcell modbus read`)",
                r.refused.len(),
                r.refused.join("; ")
            ),
        ),
        Err(e) => (
            false,
            format!(
                "Modbus TCP at {address} not reached ({e}): check the device's power, its network \
                 cable, its address and port (502) and its unit id"
            ),
        ),
    }
}

fn files(folder: &Path) -> (bool, String) {
    match sandcell_pointcloud::scanset::Manifest::read(folder) {
        Ok(manifest) => (true, format!("{} views in {}", manifest.view.len(), folder.display())),
        Err(e) => (false, e.to_string()),
    }
}

/// The ROS 2 scanner: the Zenoh router it connects to accepts a connection (the driver's
/// topic itself is checked by a capture: `sandcell cell check`).
fn ros2(connect: &[String], topic: &str) -> (bool, String) {
    let mut lines = Vec::new();
    let mut ok = !connect.is_empty();
    for endpoint in connect {
        let (reached, text) = match endpoint.strip_prefix("tcp/") {
            Some(address) => tcp(
                address,
                "the Zenoh router",
                "that the router runs (rmw_zenohd or `sandcell router`) and its address",
            ),
            None => (true, format!("{endpoint}: not a TCP endpoint, not tried")),
        };
        ok &= reached;
        lines.push(text);
    }
    if connect.is_empty() {
        lines.push("no endpoint to connect to: peers are found by scouting, not tried".to_owned());
        ok = true;
    }
    (ok, format!("{} (topic {topic})", lines.join("; ")))
}

/// A TCP connection to `address` (`host:port`).
fn tcp(address: &str, what: &str, remedy: &str) -> (bool, String) {
    let resolved: Vec<SocketAddr> = match address.to_socket_addrs() {
        Ok(addrs) => addrs.collect(),
        Err(e) => return (false, format!("{what} at {address:?}: not an address ({e})")),
    };
    let mut last = String::from("no address");
    for addr in &resolved {
        match TcpStream::connect_timeout(addr, TIMEOUT) {
            Ok(_) => return (true, format!("{what} at {address} accepts a connection")),
            Err(e) => last = e.to_string(),
        }
    }
    (false, format!("{what} at {address} not reached ({last}): check {remedy}"))
}
