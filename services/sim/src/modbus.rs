//! The I/O module and the belt's converter as Modbus TCP servers laid out by a cell config's
//! register maps (`[devices.io.modbus]`, `[devices.belt.modbus]`), each at its map's address,
//! for the cell's Modbus driver: the whole cell on its hardware drivers against the simulator.
//!
//! The coupler: each mapped discrete input shows its signal (inverted where the map says),
//! each output's coil drives the simulated valve and its read-back coil shows it again. The
//! converter: the control word's run, stop and reset and the set-point (in counts of its
//! scale) command the simulated converter; the status word's running, at-speed and tripped
//! bits, the output frequency and the fault code are read from it. Every address the maps do
//! not name is refused with exception 0x02, as are writes to the read-only registers.

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use anyhow::Context as _;
use sandcell_ipc::msg::{BeltOp, BeltRequest, belt_flags};
use sandcell_modbus::config::{BeltMap, IoMap};
use sandcell_modbus::server::{Image, TcpServer, Written};

use crate::world::World;

/// The coupler: its map and its server.
#[derive(Debug)]
struct Coupler {
    map: IoMap,
    server: TcpServer,
}

/// The converter: its map and its server.
#[derive(Debug)]
struct Converter {
    map: BeltMap,
    server: TcpServer,
}

/// The Modbus devices the simulator serves.
#[derive(Debug, Default)]
pub struct ModbusDevices {
    io: Option<Coupler>,
    belt: Option<Converter>,
}

/// A map's table of a cell config, as the text its parser takes; none when the cell config
/// has no such table.
fn table(cell: &toml::Table, device: &str) -> Option<String> {
    let devices = cell.get("devices")?.as_table()?;
    let modbus = devices.get(device)?.as_table()?.get("modbus")?.as_table()?;
    toml::to_string(modbus).ok()
}

fn address(text: &str, key: &str) -> anyhow::Result<SocketAddr> {
    text.parse().map_err(|e| {
        anyhow::anyhow!(
            "{key}.address = {text:?}: {e}: the simulator serves on an IP address and port \
             (\"127.0.0.1:1502\")"
        )
    })
}

impl ModbusDevices {
    /// Serves the maps of the cell config `cell` (each of `[devices.io.modbus]` and
    /// `[devices.belt.modbus]` it has) at their addresses.
    pub fn serve(cell: &Path) -> anyhow::Result<Self> {
        let origin = cell.display();
        let text = std::fs::read_to_string(cell)
            .with_context(|| format!("modbus.cell = {origin}: cannot read the cell config"))?;
        let parsed: toml::Table =
            toml::from_str(&text).with_context(|| format!("modbus.cell = {origin}"))?;
        let mut devices = Self::default();
        if let Some(text) = table(&parsed, "io") {
            let key = format!("{origin}: devices.io.modbus");
            let map = IoMap::parse(&text, &key)?;
            let mut image = Image::default();
            for (_, point) in map.input_points() {
                image.discrete_input(point.discrete_input);
            }
            for (_, point) in map.output_points() {
                image.mirrored_coil(point.coil, point.read_back_coil());
            }
            let bind = address(&map.address, &key)?;
            let server = TcpServer::bind(bind, map.unit, image)
                .with_context(|| format!("serving the I/O module on {bind} ({key})"))?;
            tracing::info!(addr = %server.addr(), "the I/O module on Modbus TCP");
            devices.io = Some(Coupler { map, server });
        }
        if let Some(text) = table(&parsed, "belt") {
            let key = format!("{origin}: devices.belt.modbus");
            let map = BeltMap::parse(&text, &key)?;
            let mut image = Image::default();
            image.holding(map.control_word.register, true);
            image.holding(map.setpoint.register, true);
            image.holding(map.status_word.register, false);
            image.holding(map.frequency.register, false);
            image.holding(map.fault_code.register, false);
            let bind = address(&map.address, &key)?;
            let server = TcpServer::bind(bind, map.unit, image)
                .with_context(|| format!("serving the belt's converter on {bind} ({key})"))?;
            server.exchange(|_, image| {
                image.set_holding(map.control_word.register, map.control_word.stop)
            });
            tracing::info!(addr = %server.addr(), "the belt's converter on Modbus TCP");
            devices.belt = Some(Converter { map, server });
        }
        if devices.io.is_none() && devices.belt.is_none() {
            anyhow::bail!(
                "modbus.cell = {origin}: neither [devices.io.modbus] nor [devices.belt.modbus]: \
                 name a cell config with the maps to serve"
            );
        }
        Ok(devices)
    }

    /// True when the I/O module is served here.
    pub fn serves_io(&self) -> bool {
        self.io.is_some()
    }

    /// True when the converter is served here.
    pub fn serves_belt(&self) -> bool {
        self.belt.is_some()
    }

    /// The I/O module's address, if served.
    pub fn io_addr(&self) -> Option<SocketAddr> {
        self.io.as_ref().map(|c| c.server.addr())
    }

    /// The converter's address, if served.
    pub fn belt_addr(&self) -> Option<SocketAddr> {
        self.belt.as_ref().map(|c| c.server.addr())
    }

    /// The clients' writes since the last call into the world, then the world into the
    /// images, each device in one step.
    pub fn exchange(&self, world: &mut World) {
        if let Some(Coupler { map, server }) = &self.io {
            server.exchange(|writes, image| {
                let points = map.output_points();
                let mut outputs = world.io_state().outputs;
                let mut changed = false;
                for write in writes {
                    let Written::Coil { address, value } = write else { continue };
                    for (output, point) in points.iter().filter(|(_, p)| p.coil == address) {
                        let on = value != point.inverted;
                        outputs = if on { outputs | output.bit() } else { outputs & !output.bit() };
                        changed = true;
                    }
                }
                if changed {
                    world.follow_io_outputs(outputs);
                }
                let state = world.io_state();
                for (input, point) in map.input_points() {
                    let on = state.inputs & input.bit() != 0;
                    image.set_discrete_input(point.discrete_input, on != point.inverted);
                }
                for (output, point) in &points {
                    let on = state.outputs & output.bit() != 0;
                    image.set_coil(point.coil, on != point.inverted);
                }
            });
        }
        if let Some(Converter { map, server }) = &self.belt {
            server.exchange(|writes, image| {
                let words = map.control_word;
                for write in writes {
                    let Written::Holding { address, value } = write else { continue };
                    let op = if address == map.setpoint.register {
                        let max = world.config().converter.max_hz;
                        let hz = (f64::from(value) * map.setpoint.scale_hz).min(max);
                        let request = BeltRequest {
                            op: BeltOp::SetSpeed.code(),
                            setpoint_hz: hz,
                            ..BeltRequest::default()
                        };
                        Some(request)
                    } else if address == words.register {
                        let op = match value {
                            v if v == words.run => Some(BeltOp::Run),
                            v if v == words.stop => Some(BeltOp::Stop),
                            v if v == words.reset => Some(BeltOp::ResetFault),
                            // A word of no meaning in the profile: the converter goes on.
                            _ => None,
                        };
                        op.map(|op| BeltRequest { op: op.code(), ..BeltRequest::default() })
                    } else {
                        None
                    };
                    // A tripped converter does not run: its status word says so.
                    if let Some(request) = op
                        && let Err(why) = world.belt_request(&request)
                    {
                        tracing::debug!(%why, "the converter did not follow its control word");
                    }
                }
                let state = world.belt_state();
                let status = &map.status_word;
                let tripped = state.flags & belt_flags::FAULT != 0;
                // Ready to switch on and ready to run, but after a trip.
                let mut word: u16 = if tripped { 0 } else { 0b11 };
                if state.flags & belt_flags::RUNNING != 0 {
                    word |= 1 << status.running_bit;
                }
                if state.flags & belt_flags::AT_SPEED != 0 {
                    word |= 1 << status.at_speed_bit;
                }
                if tripped {
                    word |= 1 << status.fault_bit;
                }
                let counts = |hz: f64, scale: f64| (hz / scale).round().clamp(0.0, 65535.0) as u16;
                image.set_holding(status.register, word);
                image.set_holding(
                    map.setpoint.register,
                    counts(state.setpoint_hz, map.setpoint.scale_hz),
                );
                image.set_holding(
                    map.frequency.register,
                    counts(state.frequency_hz, map.frequency.scale_hz),
                );
                image.set_holding(map.fault_code.register, state.fault_code.min(65535) as u16);
            });
        }
    }

    /// Cuts the I/O module's (`io`) or the converter's link for `duration`: its connections
    /// reset, new ones refused. False when that device is not served here.
    pub fn cut(&self, io: bool, duration: Duration) -> bool {
        let server = if io {
            self.io.as_ref().map(|c| &c.server)
        } else {
            self.belt.as_ref().map(|c| &c.server)
        };
        server.map(|s| s.reset(duration)).is_some()
    }
}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use sandcell_ipc::msg::{IoInput, IoOutput, IoRequest, SimOp, SimRequest};
    use sandcell_modbus::device::{BeltDevice, IoDevice};

    use super::*;
    use crate::object::Object;

    /// A port of 127.0.0.1 free now.
    fn free_port() -> u16 {
        std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
    }

    /// The HIL cell's maps, each on a free port of 127.0.0.1.
    fn cell_config(tag: &str) -> PathBuf {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let text = std::fs::read_to_string(repo.join("cells/hil.toml"))
            .unwrap()
            .replace("127.0.0.1:1502", &format!("127.0.0.1:{}", free_port()))
            .replace("127.0.0.1:1503", &format!("127.0.0.1:{}", free_port()));
        let file = std::env::temp_dir()
            .join(format!("sandcell-sim-modbus-{tag}-{}.toml", std::process::id()));
        std::fs::write(&file, text).unwrap();
        file
    }

    fn world() -> World {
        let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let object = Object::load(&repo.join("objects/watch_box.toml")).unwrap();
        World::at_power_on(crate::SimConfig::default(), object)
    }

    /// The driver's own device layer against the servers, the world stepped `ms` ticks with
    /// an exchange at each.
    fn run(world: &mut World, devices: &ModbusDevices, ms: u64) {
        for _ in 0..ms {
            devices.exchange(world);
            world.step();
        }
        devices.exchange(world);
    }

    #[test]
    fn the_drivers_device_layer_reads_and_drives_the_simulated_machine_through_the_maps() {
        let file = cell_config("layer");
        let devices = ModbusDevices::serve(&file).unwrap();
        let _ = std::fs::remove_file(&file);
        let cell: toml::Table = toml::from_str(
            &std::fs::read_to_string(
                Path::new(env!("CARGO_MANIFEST_DIR")).join("../../cells/hil.toml"),
            )
            .unwrap(),
        )
        .unwrap();
        let mut io_map = IoMap::parse(&table(&cell, "io").unwrap(), "io").unwrap();
        io_map.address = devices.io_addr().unwrap().to_string();
        let mut belt_map = BeltMap::parse(&table(&cell, "belt").unwrap(), "belt").unwrap();
        belt_map.address = devices.belt_addr().unwrap().to_string();
        let (mut io, mut belt) = (IoDevice::new(io_map), BeltDevice::new(belt_map));
        let mut world = world();
        run(&mut world, &devices, 1);
        assert_eq!(io.check_points().unwrap(), Ok(()), "every mapped point answers");
        assert_eq!(belt.check_points().unwrap(), Ok(()));

        // The I/O module: the inputs as the simulation has them, the e-stop chain through its
        // inverted contact.
        io.poll();
        let sim = world.io_state();
        assert_eq!(io.state.inputs, sim.inputs, "{:#x} against {:#x}", io.state.inputs, sim.inputs);
        assert!(io.state.input(IoInput::EstopClosed) && io.state.input(IoInput::GripperOpen));
        let open_chain = SimRequest {
            op: SimOp::HoldInput.code(),
            input: IoInput::EstopClosed.code(),
            value: 0,
            ..SimRequest::default()
        };
        world.drill(&open_chain).unwrap();
        run(&mut world, &devices, 1);
        io.poll();
        assert!(!io.state.input(IoInput::EstopClosed), "the chain opened");
        // An output written drives the valve; its sensors follow after the travel.
        io.set_outputs(&IoRequest::set(1, &[(IoOutput::BackPlateExtend, true)])).unwrap();
        assert!(io.state.outputs & IoOutput::BackPlateExtend.bit() != 0, "read back");
        run(&mut world, &devices, 160);
        io.poll();
        assert!(io.state.input(IoInput::BackPlateExtended), "{:#x}", io.state.inputs);
        assert_eq!(world.io_state().outputs, IoOutput::BackPlateExtend.bit());

        // The converter: set-point, run, the ramp to speed; a trip refuses a run until reset.
        let request = |op: BeltOp, hz: f64| BeltRequest {
            op: op.code(),
            setpoint_hz: hz,
            ..BeltRequest::default()
        };
        belt.poll();
        assert!(!belt.state.running() && belt.state.fault().is_none(), "{:?}", belt.state);
        belt.request(&request(BeltOp::SetSpeed, 40.0)).unwrap();
        belt.request(&request(BeltOp::Run, 0.0)).unwrap();
        run(&mut world, &devices, 1700);
        belt.poll();
        assert!(belt.state.running() && belt.state.at_speed(), "{:?}", belt.state);
        assert!((belt.state.frequency_hz - 40.0).abs() < 0.011, "{:?}", belt.state);
        let trip = SimRequest { op: SimOp::BeltFault.code(), value: 7, ..SimRequest::default() };
        world.drill(&trip).unwrap();
        run(&mut world, &devices, 1);
        belt.poll();
        assert_eq!(belt.state.fault(), Some(7));
        assert!(!belt.state.running());
        assert!(belt.request(&request(BeltOp::Run, 0.0)).is_err(), "run while tripped");
        belt.request(&request(BeltOp::ResetFault, 0.0)).unwrap();
        run(&mut world, &devices, 1);
        belt.poll();
        assert_eq!(belt.state.fault(), None);
        assert_eq!(belt.control_word, belt.map().control_word.stop);
    }

    #[test]
    fn a_cell_config_without_maps_or_with_a_bad_one_is_named() {
        let file = std::env::temp_dir()
            .join(format!("sandcell-sim-modbus-none-{}.toml", std::process::id()));
        std::fs::write(&file, "domain = \"x\"\n").unwrap();
        let error = ModbusDevices::serve(&file).unwrap_err().to_string();
        assert!(error.contains("neither [devices.io.modbus]"), "{error}");
        std::fs::write(&file, "[devices.io.modbus]\naddress = \"127.0.0.1:0\"\n").unwrap();
        let error = format!("{:#}", ModbusDevices::serve(&file).unwrap_err());
        assert!(error.contains("devices.io.modbus") && error.contains("inputs"), "{error}");
        let _ = std::fs::remove_file(&file);
        let error = format!("{:#}", ModbusDevices::serve(&file).unwrap_err());
        assert!(error.contains("cannot read the cell config"), "{error}");
    }
}
