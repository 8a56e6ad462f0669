//! What a register map means: each device's polls, their decoding into the cell's states, the
//! writes a request becomes and their confirmation by reading back, the start-up check of every
//! mapped point, and the link's health (latency, missed polls, lost).

use std::time::{Duration, Instant};

use sandcell_ipc::msg::{
    BeltOp, BeltRequest, BeltState, IoLink, IoOutput, IoRequest, IoState, belt_flags,
};

use crate::client::{Client, ExchangeError};
use crate::config::{BeltMap, IoMap};

/// Contiguous runs of `addresses` (any order, repeats allowed): (first, count), each read in one
/// request.
pub fn runs(addresses: impl IntoIterator<Item = u16>) -> Vec<(u16, u16)> {
    let mut sorted: Vec<u16> = addresses.into_iter().collect();
    sorted.sort_unstable();
    sorted.dedup();
    let mut runs: Vec<(u16, u16)> = Vec::new();
    for address in sorted {
        match runs.last_mut() {
            Some((first, count)) if u32::from(*first) + u32::from(*count) == u32::from(address) => {
                *count += 1
            }
            _ => runs.push((address, 1)),
        }
    }
    runs
}

/// The values of `runs` read in order, looked up by address.
#[derive(Debug, Default)]
struct Image<T> {
    values: Vec<(u16, T)>,
}

impl<T: Copy> Image<T> {
    fn get(&self, address: u16) -> T {
        self.values.iter().find(|(a, _)| *a == address).map(|(_, v)| *v).expect("address polled")
    }
}

/// Why a request was not carried out.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RequestError {
    /// The request itself is wrong or does not fit the device's state (both gripper valves,
    /// a set-point above the maximum, run while tripped); nothing was written.
    Invalid(String),
    /// The device did not answer (lost, a timeout, the connection): nothing is known to have
    /// changed; ask again once it answers.
    Unavailable(String),
    /// The device answered but did not do it (an exception, a read-back that differs).
    Failed(String),
}

impl RequestError {
    /// The error of an exchange that was part of a request, with what it was for.
    fn exchange(what: String, error: &ExchangeError) -> Self {
        let text = format!("{what}: {error}");
        if error.answered() { Self::Failed(text) } else { Self::Unavailable(text) }
    }

    /// The message.
    pub fn message(&self) -> &str {
        match self {
            Self::Invalid(m) | Self::Unavailable(m) | Self::Failed(m) => m,
        }
    }
}

/// A change of a device's link, to log and report.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkChange {
    /// The device answered its first poll.
    Up,
    /// Missed polls in a row reached the limit: the device is lost; why.
    Lost(String),
    /// It answers again after being lost, for this long.
    Back(Duration),
}

/// A device's link as its polls find it.
#[derive(Debug)]
pub struct Health {
    lost_after: u32,
    missed: u32,
    up: bool,
    lost_since: Option<Instant>,
    /// The last poll's failure, in words.
    pub last_error: Option<String>,
    /// Every exchange's round trip since they were last taken, ns.
    exchanges_ns: Vec<u64>,
    /// All polls, and those missed.
    pub polls: u64,
    /// Polls missed.
    pub missed_total: u64,
    /// Polls missed since they were last taken.
    missed_untaken: u64,
    /// How long after its request the latest late reply came.
    pub late_reply: Option<Duration>,
}

impl Health {
    fn new(lost_after: u32) -> Self {
        Self {
            lost_after,
            missed: 0,
            up: false,
            lost_since: None,
            last_error: None,
            exchanges_ns: Vec::new(),
            polls: 0,
            missed_total: 0,
            missed_untaken: 0,
            late_reply: None,
        }
    }

    /// The round trips of the exchanges since the last call, ns.
    pub fn take_exchanges(&mut self) -> Vec<u64> {
        std::mem::take(&mut self.exchanges_ns)
    }

    /// Polls missed since the last call.
    pub fn take_missed(&mut self) -> u64 {
        std::mem::take(&mut self.missed_untaken)
    }

    /// Notes why a device not reached yet is not.
    pub fn note_unreached(&mut self, error: String) {
        self.last_error = Some(error);
    }

    /// True once the device has missed its limit of polls in a row (or never answered one).
    pub fn lost(&self) -> bool {
        self.lost_since.is_some() || !self.up
    }

    /// True once the device answered a poll.
    pub fn up(&self) -> bool {
        self.up
    }

    fn answered(&mut self) -> Option<LinkChange> {
        self.polls += 1;
        self.missed = 0;
        self.last_error = None;
        if !self.up {
            self.up = true;
            return Some(LinkChange::Up);
        }
        self.lost_since.take().map(|since| LinkChange::Back(since.elapsed()))
    }

    fn missed(&mut self, error: String) -> Option<LinkChange> {
        self.polls += 1;
        self.missed += 1;
        self.missed_total += 1;
        self.missed_untaken += 1;
        self.last_error = Some(error.clone());
        if self.up && self.lost_since.is_none() && self.missed >= self.lost_after {
            self.lost_since = Some(Instant::now());
            return Some(LinkChange::Lost(error));
        }
        None
    }

    /// Why the device is lost or not up yet, in words, naming it; `None` while it answers.
    pub fn fault(&self, device: &str, address: &str) -> Option<String> {
        let error = self.last_error.as_deref().unwrap_or("no reply");
        let slow = self.late_reply.map_or(String::new(), |after| {
            format!(
                " (it answers, but late: a reply came {} ms after its request)",
                after.as_millis()
            )
        });
        if !self.up {
            Some(format!("{device} at {address} not reached yet: {error}{slow}"))
        } else if self.lost_since.is_some() {
            Some(format!(
                "{device} at {address} lost after {} missed polls: {error}{slow}",
                self.lost_after
            ))
        } else {
            None
        }
    }
}

/// Runs `exchange` on `client`, timing it into `health`.
fn timed<T>(
    client: &mut Client,
    health: &mut Health,
    exchange: impl FnOnce(&mut Client) -> Result<T, ExchangeError>,
) -> Result<T, ExchangeError> {
    let start = Instant::now();
    let result = exchange(client);
    // A reply, an exception among them, is a round trip; a timeout or a failed connection is not.
    if result.as_ref().is_ok() || result.as_ref().is_err_and(ExchangeError::answered) {
        health.exchanges_ns.push(start.elapsed().as_nanos() as u64);
    }
    if let Some(late) = client.late_reply() {
        health.late_reply = Some(late.after);
    }
    result
}

/// A point the device refused at start, in words naming the map's entry.
fn refused(entry: &str, error: &ExchangeError) -> String {
    format!("{entry}: the device refuses it ({error}): correct the map's entry")
}

// ---------------------------------------------------------------------------------------------
// The I/O module

/// The I/O module behind its map.
#[derive(Debug)]
pub struct IoDevice {
    map: IoMap,
    client: Client,
    input_runs: Vec<(u16, u16)>,
    output_runs: Vec<(u16, u16)>,
    /// The newest state read (inputs and outputs as the cell names them).
    pub state: IoState,
    /// The link.
    pub health: Health,
}

impl IoDevice {
    /// The module of `map`; nothing is exchanged yet.
    pub fn new(map: IoMap) -> Self {
        let input_runs = runs(map.input_points().iter().map(|(_, p)| p.discrete_input));
        let output_runs = runs(map.output_points().iter().map(|(_, p)| p.read_back_coil()));
        let client = Client::new(map.endpoint());
        let health = Health::new(map.lost_after_polls);
        let state = IoState { link: IoLink::NoReply.code(), ..IoState::default() };
        Self { map, client, input_runs, output_runs, state, health }
    }

    /// The map.
    pub fn map(&self) -> &IoMap {
        &self.map
    }

    /// The module's address.
    pub fn address(&self) -> &str {
        self.client.address()
    }

    /// Reads every mapped point once, each alone: `Ok(Err(entry))` names the first the module
    /// refuses; `Err` when the module cannot be reached.
    pub fn check_points(&mut self) -> Result<Result<(), String>, ExchangeError> {
        for (input, point) in self.map.input_points() {
            let address = point.discrete_input;
            match timed(&mut self.client, &mut self.health, |c| c.read_discrete_inputs(address, 1))
            {
                Ok(_) => {}
                Err(error) if error.answered() => {
                    let entry = format!("inputs.{} (discrete input {address})", input.name());
                    return Ok(Err(refused(&entry, &error)));
                }
                Err(error) => return Err(error),
            }
        }
        for (output, point) in self.map.output_points() {
            let coil = point.read_back_coil();
            match timed(&mut self.client, &mut self.health, |c| c.read_coils(coil, 1)) {
                Ok(_) => {}
                Err(error) if error.answered() => {
                    let entry = format!("outputs.{} (coil {coil})", output.name());
                    return Ok(Err(refused(&entry, &error)));
                }
                Err(error) => return Err(error),
            }
        }
        Ok(Ok(()))
    }

    /// One poll: the inputs and the outputs read back; the state and the link updated.
    pub fn poll(&mut self) -> Option<LinkChange> {
        match self.read() {
            Ok((inputs, outputs)) => {
                self.state.inputs = inputs;
                self.state.outputs = outputs;
                self.state.link = IoLink::Ok.code();
                self.health.answered()
            }
            Err(error) => {
                let change = self.health.missed(error.to_string());
                if self.health.lost() {
                    self.state.link = IoLink::NoReply.code();
                }
                change
            }
        }
    }

    /// The inputs and outputs now, as the cell's bit sets.
    fn read(&mut self) -> Result<(u32, u32), ExchangeError> {
        let mut image = Image::default();
        for &(first, count) in &self.input_runs {
            let bits = timed(&mut self.client, &mut self.health, |c| {
                c.read_discrete_inputs(first, count)
            })?;
            image.values.extend((first..).zip(bits));
        }
        let inputs = self
            .map
            .input_points()
            .iter()
            .filter(|(_, p)| image.get(p.discrete_input) != p.inverted)
            .fold(0, |bits, (input, _)| bits | input.bit());
        let outputs = self.read_outputs()?;
        Ok((inputs, outputs))
    }

    fn read_outputs(&mut self) -> Result<u32, ExchangeError> {
        let mut image = Image::default();
        for &(first, count) in &self.output_runs {
            let bits = timed(&mut self.client, &mut self.health, |c| c.read_coils(first, count))?;
            image.values.extend((first..).zip(bits));
        }
        Ok(self
            .map
            .output_points()
            .iter()
            .filter(|(_, p)| image.get(p.read_back_coil()) != p.inverted)
            .fold(0, |bits, (output, _)| bits | output.bit()))
    }

    /// Sets the outputs a request asks for: outputs switched off first, then those switched on
    /// (a double-solenoid valve never sees both coils), then read back. The refusal in words.
    pub fn set_outputs(&mut self, request: &IoRequest) -> Result<(), RequestError> {
        let current = self.state.outputs;
        let next = request.apply_to(current).map_err(RequestError::Invalid)?;
        if self.health.lost() {
            let fault = self.health.fault("the I/O module", self.address()).unwrap_or_default();
            return Err(RequestError::Unavailable(fault));
        }
        let points = self.map.output_points();
        let changed = |on: bool| {
            points
                .iter()
                .filter(move |(o, _)| request.mask & o.bit() != 0 && (next & o.bit() != 0) == on)
                .map(|(o, p)| (*o, *p))
        };
        for (output, point) in changed(false).chain(changed(true)).collect::<Vec<_>>() {
            let on = next & output.bit() != 0;
            timed(&mut self.client, &mut self.health, |c| {
                c.write_coils(point.coil, &[on != point.inverted])
            })
            .map_err(|e| {
                let what = format!("{} (coil {}) not written", output.name(), point.coil);
                RequestError::exchange(what, &e)
            })?;
        }
        let read = self.read_outputs().map_err(|e| {
            RequestError::exchange("the outputs written could not be read back".into(), &e)
        })?;
        self.state.outputs = read;
        let wrong = (read ^ next) & request.mask;
        if wrong != 0 {
            let names: Vec<String> = IoOutput::ALL
                .iter()
                .filter(|o| wrong & o.bit() != 0)
                .map(|o| {
                    let (wanted, reads) =
                        if next & o.bit() != 0 { ("on", "off") } else { ("off", "on") };
                    format!("{} (written {wanted}, reads back {reads})", o.name())
                })
                .collect();
            return Err(RequestError::Failed(format!(
                "the I/O module did not take the outputs {}: check the terminal and its supply",
                names.join(", ")
            )));
        }
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------------
// The belt's converter

/// The belt's converter behind its map.
#[derive(Debug)]
pub struct BeltDevice {
    map: BeltMap,
    client: Client,
    runs: Vec<(u16, u16)>,
    /// The newest state read.
    pub state: BeltState,
    /// The control word as last read.
    pub control_word: u16,
    /// The link.
    pub health: Health,
}

impl BeltDevice {
    /// The converter of `map`; nothing is exchanged yet.
    pub fn new(map: BeltMap) -> Self {
        let runs = runs(map.registers().map(|(_, r)| r));
        let client = Client::new(map.endpoint());
        let health = Health::new(map.lost_after_polls);
        let state = BeltState { flags: belt_flags::NO_REPLY, ..BeltState::default() };
        Self { map, client, runs, state, control_word: 0, health }
    }

    /// The map.
    pub fn map(&self) -> &BeltMap {
        &self.map
    }

    /// The converter's address.
    pub fn address(&self) -> &str {
        self.client.address()
    }

    /// Reads every mapped register once, each alone: `Ok(Err(entry))` names the first the
    /// converter refuses; `Err` when it cannot be reached.
    pub fn check_points(&mut self) -> Result<Result<(), String>, ExchangeError> {
        for (key, register) in self.map.registers() {
            match timed(&mut self.client, &mut self.health, |c| c.read_holding(register, 1)) {
                Ok(_) => {}
                Err(error) if error.answered() => {
                    let entry = format!("{key}.register (holding register {register})");
                    return Ok(Err(refused(&entry, &error)));
                }
                Err(error) => return Err(error),
            }
        }
        Ok(Ok(()))
    }

    /// One poll of every register; the state and the link updated.
    pub fn poll(&mut self) -> Option<LinkChange> {
        match self.read() {
            Ok(state) => {
                self.state = state;
                self.health.answered()
            }
            Err(error) => {
                let change = self.health.missed(error.to_string());
                if self.health.lost() {
                    self.state.flags |= belt_flags::NO_REPLY;
                }
                change
            }
        }
    }

    fn read(&mut self) -> Result<BeltState, ExchangeError> {
        let mut image = Image::default();
        for &(first, count) in &self.runs {
            let words =
                timed(&mut self.client, &mut self.health, |c| c.read_holding(first, count))?;
            image.values.extend((first..).zip(words));
        }
        let map = &self.map;
        self.control_word = image.get(map.control_word.register);
        let status = image.get(map.status_word.register);
        let bit = |n: u8| status & (1 << n) != 0;
        let mut flags = 0;
        if bit(map.status_word.running_bit) {
            flags |= belt_flags::RUNNING;
        }
        if bit(map.status_word.at_speed_bit) {
            flags |= belt_flags::AT_SPEED;
        }
        if bit(map.status_word.fault_bit) {
            flags |= belt_flags::FAULT;
        }
        Ok(BeltState {
            setpoint_hz: f64::from(image.get(map.setpoint.register)) * map.setpoint.scale_hz,
            frequency_hz: f64::from(image.get(map.frequency.register)) * map.frequency.scale_hz,
            fault_code: u32::from(image.get(map.fault_code.register)),
            flags,
            ..BeltState::default()
        })
    }

    /// Runs, stops, sets or resets as asked, and confirms the written register by reading it
    /// back. The refusal in words.
    pub fn request(&mut self, request: &BeltRequest) -> Result<(), RequestError> {
        let op = request.checked(self.map.max_hz).map_err(RequestError::Invalid)?;
        if self.health.lost() {
            let fault =
                self.health.fault("the belt's converter", self.address()).unwrap_or_default();
            return Err(RequestError::Unavailable(fault));
        }
        if op == BeltOp::Run
            && let Some(code) = self.state.fault()
        {
            return Err(RequestError::Invalid(format!(
                "the belt's converter has tripped (fault {code}): reset the fault first"
            )));
        }
        let words = self.map.control_word;
        let (register, value, key) = match op {
            BeltOp::Run => (words.register, words.run, "control-word"),
            BeltOp::Stop => (words.register, words.stop, "control-word"),
            BeltOp::ResetFault => {
                self.write(words.register, words.reset, "control-word")?;
                (words.register, words.stop, "control-word")
            }
            BeltOp::SetSpeed => {
                let counts = (request.setpoint_hz / self.map.setpoint.scale_hz).round() as u16;
                (self.map.setpoint.register, counts, "setpoint")
            }
        };
        self.write(register, value, key)?;
        let read = timed(&mut self.client, &mut self.health, |c| c.read_holding(register, 1))
            .map_err(|e| {
                RequestError::exchange(
                    format!("{key} (holding register {register}) not read back"),
                    &e,
                )
            })?;
        if read.first() != Some(&value) {
            return Err(RequestError::Failed(format!(
                "the belt's converter did not take {key} = {value:#06x} (holding register \
                 {register} reads back {:?}): check its Modbus control source",
                read.first()
            )));
        }
        // The state published next shows the request.
        match op {
            BeltOp::SetSpeed => {
                self.state.setpoint_hz = f64::from(value) * self.map.setpoint.scale_hz
            }
            _ => self.control_word = value,
        }
        Ok(())
    }

    fn write(&mut self, register: u16, value: u16, key: &str) -> Result<(), RequestError> {
        timed(&mut self.client, &mut self.health, |c| c.write_holding(register, value)).map_err(
            |e| {
                RequestError::exchange(
                    format!("{key} (holding register {register}) not written"),
                    &e,
                )
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adjacent_addresses_are_read_in_one_request() {
        assert_eq!(runs([3, 0, 1, 2, 9, 10, 2]), vec![(0, 4), (9, 2)]);
        assert_eq!(runs([u16::MAX, 0]), vec![(0, 1), (u16::MAX, 1)]);
        assert!(runs([]).is_empty());
        let config = crate::config::tests::example();
        let io = IoDevice::new(config.io.unwrap());
        assert_eq!(io.input_runs.len(), 1, "the example coupler's inputs are one run");
        let belt = BeltDevice::new(config.belt.unwrap());
        assert!(belt.runs.len() <= 3, "{:?}", belt.runs);
    }

    #[test]
    fn a_device_is_lost_after_its_missed_polls_and_back_at_the_next_answer() {
        let mut health = Health::new(3);
        assert!(health.lost(), "not up before its first answer");
        assert_eq!(health.answered(), Some(LinkChange::Up));
        assert_eq!(health.missed("timeout".into()), None);
        assert_eq!(health.missed("timeout".into()), None);
        assert_eq!(health.missed("timeout".into()), Some(LinkChange::Lost("timeout".into())));
        assert!(health.lost());
        assert!(health.fault("the I/O module", "h:502").unwrap().contains("3 missed polls"));
        assert_eq!(health.missed("timeout".into()), None, "lost once");
        assert!(matches!(health.answered(), Some(LinkChange::Back(_))));
        assert!(!health.lost() && health.fault("x", "y").is_none());
    }
}
