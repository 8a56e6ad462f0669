//! `sandcell modbus read --config CELL.toml DEVICE`: every mapped point of a device read once,
//! alone, and printed with its raw value and what it means to the cell, for commissioning.
//! A point the device refuses is printed with its exception; the others are still read.

use std::fmt::Write as _;

use crate::client::{Client, ExchangeError};
use crate::config::{BeltMap, IoMap};

/// What a read of every point found.
#[derive(Debug)]
pub struct Readout {
    /// One line per point.
    pub text: String,
    /// The entries the device refused.
    pub refused: Vec<String>,
}

/// Reads every point of the I/O module's map.
pub fn io(map: &IoMap) -> Result<Readout, ExchangeError> {
    let mut client = Client::new(map.endpoint());
    let mut text = format!("the I/O module at {} (unit {})\ninputs:\n", map.address, map.unit);
    let mut refused = Vec::new();
    for (input, point) in map.input_points() {
        let address = format!("discrete input {}", point.discrete_input);
        let value = client.read_discrete_inputs(point.discrete_input, 1).map(|b| b[0]);
        let entry = format!("inputs.{}", input.name());
        line_bit(&mut text, &mut refused, &entry, input.name(), &address, point.inverted, value)?;
    }
    text.push_str("outputs:\n");
    for (output, point) in map.output_points() {
        let coil = point.read_back_coil();
        let address = match point.read_back {
            Some(back) => format!("coil {} (read back at {back})", point.coil),
            None => format!("coil {}", point.coil),
        };
        let value = client.read_coils(coil, 1).map(|b| b[0]);
        let entry = format!("outputs.{}", output.name());
        line_bit(&mut text, &mut refused, &entry, output.name(), &address, point.inverted, value)?;
    }
    Ok(Readout { text, refused })
}

fn line_bit(
    text: &mut String,
    refused: &mut Vec<String>,
    entry: &str,
    name: &str,
    address: &str,
    inverted: bool,
    value: Result<bool, ExchangeError>,
) -> Result<(), ExchangeError> {
    let where_ = if inverted { format!("{address}, inverted") } else { address.to_owned() };
    match value {
        Ok(raw) => {
            let on = if raw != inverted { "on" } else { "off" };
            let _ = writeln!(text, "  {name:<20} {where_:<34} raw {}  {on}", u8::from(raw));
        }
        Err(error) if error.answered() => {
            let _ = writeln!(text, "  {name:<20} {where_:<34} refused: {error}");
            refused.push(format!("{entry} ({address}): {error}"));
        }
        Err(error) => return Err(error),
    }
    Ok(())
}

/// Reads every register of the converter's map.
pub fn belt(map: &BeltMap) -> Result<Readout, ExchangeError> {
    let mut client = Client::new(map.endpoint());
    let mut text =
        format!("the belt's converter at {} (unit {})\nregisters:\n", map.address, map.unit);
    let mut refused = Vec::new();
    for (key, register) in map.registers() {
        let address = format!("holding register {register}");
        match client.read_holding(register, 1) {
            Ok(words) => {
                let word = words[0];
                let meaning = meaning(map, key, word);
                let _ =
                    writeln!(text, "  {key:<14} {address:<22} {word:>5} ({word:#06x})  {meaning}");
            }
            Err(error) if error.answered() => {
                let _ = writeln!(text, "  {key:<14} {address:<22} refused: {error}");
                refused.push(format!("{key}.register ({address}): {error}"));
            }
            Err(error) => return Err(error),
        }
    }
    Ok(Readout { text, refused })
}

/// What a converter register's value means, in words.
fn meaning(map: &BeltMap, key: &str, word: u16) -> String {
    let words = &map.control_word;
    match key {
        "control-word" => match word {
            w if w == words.run => "run".into(),
            w if w == words.stop => "stop".into(),
            w if w == words.reset => "reset".into(),
            _ => "none of run, stop, reset".into(),
        },
        "setpoint" => format!("{:.2} Hz", f64::from(word) * map.setpoint.scale_hz),
        "frequency" => format!("{:.2} Hz", f64::from(word) * map.frequency.scale_hz),
        "status-word" => {
            let status = &map.status_word;
            let bit = |n: u8| if word & (1 << n) != 0 { "yes" } else { "no" };
            format!(
                "running {}, at speed {}, tripped {}",
                bit(status.running_bit),
                bit(status.at_speed_bit),
                bit(status.fault_bit)
            )
        }
        "fault-code" if word == 0 => "no fault".into(),
        _ => String::new(),
    }
}
