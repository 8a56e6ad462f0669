//! `sandcell probe drill`: tells the simulator to do what a real cell's surroundings do to it
//! (an emergency stop, the guard door, the air, the feeder, a converter fault, a jammed gripper,
//! a failed sensor, a drive fault, the panel's buttons, a cut link to a hardware driver), now or
//! at a moment the robot's motion picks: for tests, for commissioning the job's reactions, for training operators.

use std::time::Duration;

use clap::{Args, ValueEnum};
use sandcell_ipc::msg::{IoInput, SimLink, SimOp, SimRequest, SimTrigger};
use sandcell_ipc::services::SIM_COMMAND;
use serde_json::json;

use crate::common::{emit, start};

/// What happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Drill {
    /// An emergency-stop button pressed: the chain opens (the drives lose their torque).
    EstopOpen,
    /// Every emergency-stop button released: the chain closes.
    EstopClose,
    /// The guard door opened.
    DoorOpen,
    /// The guard door closed.
    DoorClose,
    /// The air supply lost.
    AirLost,
    /// The air supply back.
    AirBack,
    /// The panel's reset button pressed (300 ms).
    PressReset,
    /// The panel's cycle start button pressed (300 ms).
    PressStart,
    /// The belt's converter trips (fault code `--code`).
    BeltFault,
    /// No more parts come to the dock.
    FeederOff,
    /// Parts come to the dock again.
    FeederOn,
    /// The gripper's cylinder jams where it is.
    GripperJam,
    /// The gripper's cylinder moves again.
    GripperFree,
    /// The gripper's closed sensor reads off (its cable cut, or the part slipped out of the
    /// fingers).
    GripperSensorOff,
    /// The gripper's closed sensor reads the cylinder again.
    GripperSensorBack,
    /// A servo drive faults (axis `--axis`, error code `--code`, 0x2310 over-current by
    /// default): the simulator's EtherCAT drives only.
    DriveFault,
    /// A link to a hardware driver cut for `--for-ms` (`--link`): the simulator's Net F/T box
    /// falls silent, or its Modbus I/O module's or converter's connections are reset.
    CutLink,
}

/// A link of the simulator to a hardware driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Link {
    /// The Net F/T box's UDP stream.
    Netft,
    /// The Modbus I/O module's connections.
    Io,
    /// The Modbus converter's connections.
    Belt,
}

/// When.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum When {
    /// From now.
    Now,
    /// From the next moment the object touches the belt.
    InContact,
    /// From the next moment the robot moves out of contact.
    Moving,
    /// From the next moment the robot rests out of contact, its drives enabled.
    AtRest,
}

/// Arguments of `sandcell probe drill`.
#[derive(Debug, Args)]
pub struct DrillArgs {
    /// What happens.
    #[arg(value_enum)]
    pub drill: Drill,
    /// When it starts counting.
    #[arg(long, value_enum, default_value = "now")]
    pub when: When,
    /// Cell time after `--when`, ms.
    #[arg(long, default_value_t = 0)]
    pub after_ms: u32,
    /// The fault code: the converter's for `belt-fault` (7 if not given), the drive's error
    /// code for `drive-fault` (0x2310 if not given; decimal or 0x-prefixed hexadecimal).
    #[arg(long, value_parser = parse_code)]
    pub code: Option<u32>,
    /// The axis of `drive-fault`: 0 x, 1 y, 2 θ1, 3 θ2.
    #[arg(long, default_value_t = 0)]
    pub axis: u32,
    /// The link of `cut-link`.
    #[arg(long, value_enum, default_value = "netft")]
    pub link: Link,
    /// How long `cut-link` cuts it, ms.
    #[arg(long, default_value_t = 1000)]
    pub for_ms: u32,
}

fn parse_code(text: &str) -> Result<u32, String> {
    let parsed = match text.strip_prefix("0x").or_else(|| text.strip_prefix("0X")) {
        Some(hex) => u32::from_str_radix(hex, 16),
        None => text.parse(),
    };
    parsed.map_err(|e| format!("{text:?}: {e} (give a number, decimal or 0x…)"))
}

impl DrillArgs {
    /// The simulator request of the drill.
    pub fn request(&self, request_id: u64) -> SimRequest {
        let (op, input, value) = match self.drill {
            Drill::EstopOpen => (SimOp::HoldInput, Some(IoInput::EstopClosed), 0),
            Drill::EstopClose => (SimOp::ReleaseInput, Some(IoInput::EstopClosed), 0),
            Drill::DoorOpen => (SimOp::HoldInput, Some(IoInput::DoorClosed), 0),
            Drill::DoorClose => (SimOp::ReleaseInput, Some(IoInput::DoorClosed), 0),
            Drill::AirLost => (SimOp::HoldInput, Some(IoInput::AirOk), 0),
            Drill::AirBack => (SimOp::ReleaseInput, Some(IoInput::AirOk), 0),
            Drill::PressReset => (SimOp::PressButton, Some(IoInput::Reset), 300),
            Drill::PressStart => (SimOp::PressButton, Some(IoInput::CycleStart), 300),
            Drill::BeltFault => (SimOp::BeltFault, None, self.code.unwrap_or(7)),
            Drill::FeederOff => (SimOp::Feeder, None, 0),
            Drill::FeederOn => (SimOp::Feeder, None, 1),
            Drill::GripperJam => (SimOp::JamGripper, None, 1),
            Drill::GripperFree => (SimOp::JamGripper, None, 0),
            Drill::GripperSensorOff => (SimOp::HoldInput, Some(IoInput::GripperClosed), 0),
            Drill::GripperSensorBack => (SimOp::ReleaseInput, Some(IoInput::GripperClosed), 0),
            Drill::DriveFault => (SimOp::DriveFault, None, self.code.unwrap_or(0x2310)),
            Drill::CutLink => (SimOp::CutLink, None, self.for_ms),
        };
        let trigger = match self.when {
            When::Now => SimTrigger::Now,
            When::InContact => SimTrigger::InContact,
            When::Moving => SimTrigger::Moving,
            When::AtRest => SimTrigger::AtRest,
        };
        SimRequest {
            request_id,
            op: op.code(),
            // The input a drill concerns (the axis of a drive fault); 0 for one that
            // concerns none.
            input: match self.drill {
                Drill::DriveFault => self.axis,
                Drill::CutLink => match self.link {
                    Link::Netft => SimLink::Netft.code(),
                    Link::Io => SimLink::ModbusIo.code(),
                    Link::Belt => SimLink::ModbusBelt.code(),
                },
                _ => input.map_or(0, IoInput::code),
            },
            value,
            trigger: trigger.code(),
            delay_ms: self.after_ms,
            reserved: 0,
        }
    }
}

/// Arms the drill in the simulator of the environment's domain; prints one JSON line.
pub fn drill(args: DrillArgs) -> anyhow::Result<()> {
    let rt = start("probe-drill")?;
    let client = SIM_COMMAND.client(&rt.node)?;
    let request = args.request(u64::from(std::process::id()));
    let reply = client.call(request, Duration::from_secs(10)).map_err(|e| {
        anyhow::anyhow!("no simulator answered ({e}): is `sandcell service sim` running here?")
    })?;
    if !reply.status.is_ok() {
        anyhow::bail!("the simulator refused the drill: {}", reply.status.message.as_str());
    }
    let name = args.drill.to_possible_value().map(|v| v.get_name().to_owned());
    let when = args.when.to_possible_value().map(|v| v.get_name().to_owned());
    emit(&json!({ "drill": name, "when": when, "after_ms": args.after_ms, "armed": true }))
}
