"""The cell's I/O module and belt converter as Modbus TCP servers (pymodbus), for tests,
benchmarks and drills without the machine.

    python3 tests/modbus/cell_devices.py --config cells/modbus.toml

reads the cell config's two register maps ([devices.io.modbus], [devices.belt.modbus]) and
serves each at its address with a small model behind it:

- the I/O module (a bus coupler): coils are the valves, discrete inputs the sensors. The
  gripper's and the back plate's end-position sensors follow their valves after the travel
  time (150 ms); a part is always at the dock; the operator presses cycle start for 200 ms
  every second while the gripper is open; the air, the emergency-stop chain and the door are
  fine. Inputs mapped `inverted` read 0 while their signal is on. Coils mapped with a
  `read-back` address show the output there too.
- the converter: the control word runs, stops and resets, the set-point is written in counts
  of its `scale-hz`; the output frequency ramps at 25 Hz/s (0 to 50 Hz in 2 s) towards the
  set-point while running and down to 0 otherwise; the status word's running, at-speed and
  tripped bits and the fault code as the map places them.

Every address the maps do not name is refused with exception 2 (illegal data address).

With `--state FILE` the machine behind the devices (the cylinders' positions and the gripper
valve's spool) is kept in FILE and found there again at the next start: servers killed and
started again are a coupler and a converter that lost power, not a machine taken apart. The
coupler's outputs start off and the converter stopped, as after a power cycle.

Commands on stdin, one per line, each answered `ok <CLOCK_MONOTONIC ns>` on stdout once it
took effect:

    hold SIGNAL 0|1      hold an input signal (its level, before any inversion)
    release SIGNAL       let the model drive it again
    slow MS              answer every request MS ms late (0: at once)
    refuse KIND ADDRESS  answer requests touching that address with exception 2 (KIND: di, co, hr)
    accept KIND ADDRESS  answer them again
    fault CODE           trip the converter with CODE (a reset clears it)

It prints `ready` once both servers listen.
"""

import argparse
import asyncio
import json
import os
import sys
import time
import tomllib

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

TRAVEL_S = 0.150
RAMP_HZ_PER_S = 25.0
AT_SPEED_BAND_HZ = 0.5
PRESS_PERIOD_S = 1.0
PRESS_S = 0.2


def get_bit(regs, address):
    return (regs[address // 16] >> (address % 16)) & 1 == 1


def set_bit(regs, address, on):
    mask = 1 << (address % 16)
    if on:
        regs[address // 16] |= mask
    else:
        regs[address // 16] &= ~mask & 0xFFFF


class Model:
    def __init__(self, io_map, belt_map, state_file=None):
        self.state_file = state_file
        self.io = io_map
        self.belt = belt_map
        self.t = time.monotonic()
        self.t0 = self.t
        self.outputs = {name: False for name in io_map["outputs"]}
        self.gripper = 0.0  # 0 open, 1 closed
        self.closing = False
        self.plate = 0.0
        self.holds = {}
        self.delay_s = 0.0
        self.refused = {"di": set(), "co": set(), "hr": set()}
        self.control = belt_map["control-word"]["stop"]
        self.setpoint = 0
        self.frequency_hz = 0.0
        self.fault = 0
        self.saved = None
        if state_file and os.path.exists(state_file):
            with open(state_file) as f:
                machine = json.load(f)
            self.gripper, self.closing, self.plate = machine["gripper"], machine["closing"], machine["plate"]

    def save(self):
        """The machine's state into the state file, when it changed."""
        machine = {"gripper": self.gripper, "closing": self.closing, "plate": self.plate}
        if self.state_file and machine != self.saved:
            part = self.state_file + ".part"
            with open(part, "w") as f:
                json.dump(machine, f)
            os.replace(part, self.state_file)
            self.saved = machine

    # -- the model in time --------------------------------------------------------------------
    def advance(self):
        now = time.monotonic()
        dt = now - self.t
        self.t = now
        air = self.level("air_ok")
        if air:
            step = dt / TRAVEL_S
            self.gripper = min(1.0, self.gripper + step) if self.closing else max(0.0, self.gripper - step)
            extend = self.outputs.get("back_plate_extend", False)
            self.plate = min(1.0, self.plate + step) if extend else max(0.0, self.plate - step)
        words = self.belt["control-word"]
        running = self.control == words["run"] and self.fault == 0
        target = self.setpoint * self.belt["setpoint"]["scale-hz"] if running else 0.0
        step = RAMP_HZ_PER_S * dt
        if abs(target - self.frequency_hz) <= step:
            self.frequency_hz = target
        else:
            self.frequency_hz += step if target > self.frequency_hz else -step

    def raw_level(self, signal):
        if signal == "gripper_closed":
            return self.gripper >= 1.0
        if signal == "gripper_open":
            return self.gripper <= 0.0
        if signal == "back_plate_extended":
            return self.plate >= 1.0
        if signal in ("part_present", "air_ok", "estop_closed", "door_closed"):
            return True
        if signal == "cycle_start":
            return self.gripper <= 0.0 and (self.t - self.t0) % PRESS_PERIOD_S < PRESS_S
        return False

    def level(self, signal):
        if signal in self.holds:
            return self.holds[signal]
        return self.raw_level(signal)

    def status_word(self):
        words = self.belt["control-word"]
        bits = self.belt["status-word"]
        running = self.control == words["run"] and self.fault == 0
        word = 0 if self.fault else 0b11  # ready to switch on, ready to run
        if running:
            word |= 1 << bits["running-bit"]
            target = self.setpoint * self.belt["setpoint"]["scale-hz"]
            if abs(self.frequency_hz - target) <= AT_SPEED_BAND_HZ:
                word |= 1 << bits["at-speed-bit"]
        if self.fault:
            word |= 1 << bits["fault-bit"]
        return word

    # -- the I/O module -----------------------------------------------------------------------
    def io_addresses(self):
        di = {p["discrete-input"] for p in self.io["inputs"].values()}
        co = set()
        for p in self.io["outputs"].values():
            co.add(p["coil"])
            co.add(p.get("read-back", p["coil"]))
        return di, co

    async def io_action(self, fc, start, address, count, regs, values):
        await self.late()
        di, co = self.io_addresses()
        # pymodbus gives a bit request's count in registers of 16 bits: the request's own
        # bits lie within these.
        span = range(address, address + 16 * count)
        kind, valid = ("di", di) if fc == 2 else ("co", co)
        if address not in valid or any(a in self.refused[kind] for a in span):
            return ExcCodes.ILLEGAL_ADDRESS
        self.advance()
        if fc == 2:
            for name, point in self.io["inputs"].items():
                set_bit(regs, point["discrete-input"], self.level(name) != point.get("inverted", False))
        elif fc in (5, 15) and values is not None:
            written = {address + i: bool(v) for i, v in enumerate(values)}
            for name, point in self.io["outputs"].items():
                if point["coil"] in written:
                    on = written[point["coil"]] != point.get("inverted", False)
                    self.outputs[name] = on
                    if on and name == "gripper_close":
                        self.closing = True
                    if on and name == "gripper_open":
                        self.closing = False
        if fc == 1:
            for name, point in self.io["outputs"].items():
                raw = self.outputs[name] != point.get("inverted", False)
                set_bit(regs, point.get("read-back", point["coil"]), raw)
        self.save()
        return None

    # -- the converter --------------------------------------------------------------------------
    def belt_registers(self):
        return {
            self.belt[key]["register"]: key
            for key in ("control-word", "setpoint", "status-word", "frequency", "fault-code")
        }

    async def belt_action(self, fc, start, address, count, regs, values):
        await self.late()
        registers = self.belt_registers()
        span = range(address, address + count)
        if any(a not in registers or a in self.refused["hr"] for a in span):
            return ExcCodes.ILLEGAL_ADDRESS
        self.advance()
        # A write's action comes with its values; pymodbus reads the registers back for the
        # reply with none.
        if fc in (6, 16) and values is not None:
            words = self.belt["control-word"]
            for i, value in enumerate(values):
                key = registers[address + i]
                if key == "control-word":
                    if value == words["reset"]:
                        self.fault = 0
                    self.control = value
                elif key == "setpoint":
                    self.setpoint = value
                else:
                    return ExcCodes.ILLEGAL_ADDRESS
        if fc == 3 or values is None:
            scale = self.belt["frequency"]["scale-hz"]
            current = {
                "control-word": self.control,
                "setpoint": self.setpoint,
                "status-word": self.status_word(),
                "frequency": round(self.frequency_hz / scale),
                "fault-code": self.fault,
            }
            for register, key in registers.items():
                regs[register - start] = current[key] & 0xFFFF
        return None

    async def late(self):
        if self.delay_s > 0:
            await asyncio.sleep(self.delay_s)

    # -- commands -------------------------------------------------------------------------------
    def command(self, line):
        words = line.split()
        if not words:
            return
        what, args = words[0], words[1:]
        self.advance()
        if what == "hold":
            self.holds[args[0]] = args[1] == "1"
        elif what == "release":
            self.holds.pop(args[0], None)
        elif what == "slow":
            self.delay_s = int(args[0]) / 1000.0
        elif what == "refuse":
            self.refused[args[0]].add(int(args[1]))
        elif what == "accept":
            self.refused[args[0]].discard(int(args[1]))
        elif what == "fault":
            self.fault = int(args[0])
        else:
            raise ValueError(f"unknown command {what!r}")


def endpoint(table):
    host, port = table["address"].rsplit(":", 1)
    return host, int(port), table.get("unit", 1)


async def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", required=True, help="the cell config with the two maps")
    parser.add_argument("--state", help="keep the machine's state in this file across starts")
    args = parser.parse_args()
    with open(args.config, "rb") as f:
        cell = tomllib.load(f)
    io_map = cell["devices"]["io"]["modbus"]
    belt_map = cell["devices"]["belt"]["modbus"]
    model = Model(io_map, belt_map, args.state)

    di, co = model.io_addresses()
    io_host, io_port, io_unit = endpoint(io_map)
    io_device = SimDevice(
        id=io_unit,
        simdata=(
            [SimData(0, count=max(co) + 1, values=False, datatype=DataType.BITS)],
            [SimData(0, count=max(di) + 1, values=False, datatype=DataType.BITS)],
            [SimData(0, count=1, values=0, datatype=DataType.REGISTERS)],
            [SimData(0, count=1, values=0, datatype=DataType.REGISTERS)],
        ),
        action=model.io_action,
    )
    belt_host, belt_port, belt_unit = endpoint(belt_map)
    top = max(model.belt_registers())
    belt_device = SimDevice(
        id=belt_unit,
        simdata=(
            [SimData(0, count=1, values=False, datatype=DataType.BITS)],
            [SimData(0, count=1, values=False, datatype=DataType.BITS)],
            [SimData(0, count=top + 1, values=0, datatype=DataType.REGISTERS)],
            [SimData(0, count=1, values=0, datatype=DataType.REGISTERS)],
        ),
        action=model.belt_action,
    )
    servers = [
        ModbusTcpServer([io_device], address=(io_host, io_port)),
        ModbusTcpServer([belt_device], address=(belt_host, belt_port)),
    ]
    tasks = [asyncio.create_task(s.serve_forever()) for s in servers]
    # Listening once the transports are up.
    for _ in range(200):
        if all(s.transport is not None for s in servers):
            break
        await asyncio.sleep(0.01)
    print("ready", flush=True)

    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    while True:
        line = await reader.readline()
        if not line:
            break
        model.command(line.decode())
        print(f"ok {time.monotonic_ns()}", flush=True)
    for s in servers:
        await s.shutdown()
    for t in tasks:
        t.cancel()


if __name__ == "__main__":
    asyncio.run(main())
