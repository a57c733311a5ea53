"""Servo control tables as data: one declaration per register, its unit in SI, the operating
modes, and a memory image with access rules. The single place where an address, a size, a unit
or a servo model is declared: the controller's chain client, the emulated servos and the
simulated motor all read it.

Sources: ROBOTIS e-Manual, MX-64(2.0) (model 311) and MX-64 Protocol 1.0 (model 310). Signed
registers hold two's complement values. Not declared (reads of them return Access Error):
indirect addresses, the 2.0 Goal PWM / current-based modes' finer behaviour, 1.0's Punch.
A new servo model is one more :class:`ModelSpec` in :data:`MODELS`.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum

_RPM = 2.0 * math.pi / 60.0

#: a register unit -> its value in SI (rad, rad/s, rad/s^2, A, V, s)
UNITS: dict[str, float] = {
    "pulse": 2.0 * math.pi / 4096,
    "0.229 rpm": 0.229 * _RPM,
    "0.114 rpm": 0.114 * _RPM,
    "214.577 rev/min^2": 214.577 * 2.0 * math.pi / 3600.0,
    "8.583 deg/s^2": math.radians(8.583),
    "3.36 mA": 3.36e-3,
    "4.5 mA": 4.5e-3,
    "0.1 V": 0.1,
    "20 ms": 0.020,
    "2 us": 2e-6,
    "ms": 1e-3,
}


class OperatingMode(IntEnum):
    """Operating Mode register values (Protocol 2.0); 1.0's wheel mode is VELOCITY, joint mode POSITION."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16


@dataclass(frozen=True)
class Register:
    """One control-table entry."""

    name: str
    address: int
    size: int
    access: str  # "R" or "RW"
    eeprom: bool
    default: int
    minimum: int
    maximum: int
    unit: str = ""
    signed: bool = False

    @property
    def writable(self) -> bool:
        return self.access == "RW"

    @property
    def scale(self) -> float:
        """One raw unit of this register in SI (KeyError for a register without a physical unit)."""
        try:
            return UNITS[self.unit]
        except KeyError:
            raise KeyError(f"register {self.name} has no unit in SI ({self.unit!r})") from None

    @property
    def end(self) -> int:
        return self.address + self.size


_STRUCTS = {(size, signed): struct.Struct("<" + (code.lower() if signed else code))
            for size, code in ((1, "B"), (2, "H"), (4, "I"), (8, "Q")) for signed in (False, True)}

#: how one register is read and written in a memory image: (address, size, signed, struct or None)
RegisterLayout = tuple[int, int, bool, struct.Struct | None]


def _layout(reg: Register) -> RegisterLayout:
    return reg.address, reg.size, reg.signed, _STRUCTS.get((reg.size, reg.signed))


def _r(name: str, address: int, size: int, access: str, default: int, minimum: int, maximum: int,
       unit: str = "", eeprom: bool = False, signed: bool = False) -> Register:
    return Register(name, address, size, access, eeprom, default, minimum, maximum, unit, signed)


@dataclass(frozen=True)
class ModelSpec:
    """A servo model: number, firmware, protocol, registers, and model-specific rules."""

    model_number: int
    name: str
    protocol: int
    firmware: int
    registers: tuple[Register, ...]
    #: EEPROM registers refuse writes while Torque Enable is 1 (Protocol 2.0 firmware)
    eeprom_locked_by_torque: bool
    #: the motor at its rated voltage: stall torque [N m], no-load speed [rad/s], stall current [A]
    stall_torque: float = 6.0
    no_load_speed: float = 63.0 * _RPM
    stall_current: float = 4.1
    # lookup indexes, built once by __post_init__ (the spec is frozen data)
    _by_name: dict[str, Register] = field(init=False, repr=False, compare=False)
    _covering: tuple[Register | None, ...] = field(init=False, repr=False, compare=False)
    _size: int = field(init=False, repr=False, compare=False)
    _layout: dict[str, RegisterLayout] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        seen: set[int] = set()
        for reg in self.registers:
            span = set(range(reg.address, reg.end))
            if span & seen:
                raise ValueError(f"{self.name}: register {reg.name} overlaps another")
            seen |= span
        # by name (the first declaration of a name wins, as a scan would find it), by address (the
        # register covering each byte), and how Memory reads and writes each register
        by_name: dict[str, Register] = {}
        for reg in self.registers:
            by_name.setdefault(reg.name, reg)
        size = max(r.end for r in self.registers)
        covering: list[Register | None] = [None] * size
        for reg in self.registers:
            covering[reg.address : reg.end] = [reg] * reg.size
        object.__setattr__(self, "_by_name", by_name)
        object.__setattr__(self, "_covering", tuple(covering))
        object.__setattr__(self, "_size", size)
        object.__setattr__(self, "_layout", {name: _layout(reg) for name, reg in by_name.items()})

    @property
    def size(self) -> int:
        return self._size

    def register(self, name: str) -> Register:
        try:
            return self._by_name[name]
        except (KeyError, TypeError):
            raise KeyError(f"{self.name} has no register {name!r}") from None

    def address(self, name: str) -> int:
        return self.register(name).address

    def layout(self, name: str) -> RegisterLayout:
        """(address, size, signed, struct or None) of a register: how a memory image holds it."""
        try:
            return self._layout[name]
        except (KeyError, TypeError):
            raise KeyError(f"{self.name} has no register {name!r}") from None

    def scale(self, name: str) -> float:
        """One raw unit of register ``name`` in SI."""
        return self.register(name).scale

    def at(self, address: int) -> Register | None:
        """The register whose bytes include ``address`` (None between registers and off the table)."""
        covering = self._covering
        if 0 <= address < len(covering):
            return covering[address]
        return None


E = True  # EEPROM marker for readability
POS_LIMIT = 1048575  # extended position range (+/- 256 turns)

MX64_P2 = ModelSpec(
    model_number=311, name="MX-64(2.0)", protocol=2, firmware=45, eeprom_locked_by_torque=True,
    registers=(
        _r("Model Number", 0, 2, "R", 311, 0, 65535, eeprom=E),
        _r("Model Information", 2, 4, "R", 0, 0, 2**32 - 1, eeprom=E),
        _r("Firmware Version", 6, 1, "R", 45, 0, 255, eeprom=E),
        _r("ID", 7, 1, "RW", 1, 0, 252, eeprom=E),
        _r("Baud Rate", 8, 1, "RW", 1, 0, 7, eeprom=E),
        _r("Return Delay Time", 9, 1, "RW", 250, 0, 254, "2 us", eeprom=E),
        _r("Drive Mode", 10, 1, "RW", 0, 0, 5, eeprom=E),
        _r("Operating Mode", 11, 1, "RW", 3, 0, 16, eeprom=E),
        _r("Secondary ID", 12, 1, "RW", 255, 0, 255, eeprom=E),
        _r("Protocol Type", 13, 1, "RW", 2, 1, 2, eeprom=E),
        _r("Homing Offset", 20, 4, "RW", 0, -POS_LIMIT, POS_LIMIT, "pulse", eeprom=E, signed=True),
        _r("Moving Threshold", 24, 4, "RW", 10, 0, 1023, "0.229 rpm", eeprom=E),
        _r("Temperature Limit", 31, 1, "RW", 80, 0, 100, "C", eeprom=E),
        _r("Max Voltage Limit", 32, 2, "RW", 160, 95, 160, "0.1 V", eeprom=E),
        _r("Min Voltage Limit", 34, 2, "RW", 95, 95, 160, "0.1 V", eeprom=E),
        _r("PWM Limit", 36, 2, "RW", 885, 0, 885, eeprom=E),
        _r("Current Limit", 38, 2, "RW", 1941, 0, 1941, "3.36 mA", eeprom=E),
        _r("Acceleration Limit", 40, 4, "RW", 32767, 0, 32767, eeprom=E),
        _r("Velocity Limit", 44, 4, "RW", 435, 0, 1023, "0.229 rpm", eeprom=E),
        _r("Max Position Limit", 48, 4, "RW", 4095, 0, 4095, "pulse", eeprom=E),
        _r("Min Position Limit", 52, 4, "RW", 0, 0, 4095, "pulse", eeprom=E),
        _r("Shutdown", 63, 1, "RW", 52, 0, 255, eeprom=E),
        _r("Torque Enable", 64, 1, "RW", 0, 0, 1),
        _r("LED", 65, 1, "RW", 0, 0, 1),
        _r("Status Return Level", 68, 1, "RW", 2, 0, 2),
        _r("Registered Instruction", 69, 1, "R", 0, 0, 1),
        _r("Hardware Error Status", 70, 1, "R", 0, 0, 255),
        _r("Velocity I Gain", 76, 2, "RW", 1920, 0, 16383),
        _r("Velocity P Gain", 78, 2, "RW", 100, 0, 16383),
        _r("Position D Gain", 80, 2, "RW", 0, 0, 16383),
        _r("Position I Gain", 82, 2, "RW", 0, 0, 16383),
        _r("Position P Gain", 84, 2, "RW", 850, 0, 16383),
        _r("Feedforward 2nd Gain", 88, 2, "RW", 0, 0, 16383),
        _r("Feedforward 1st Gain", 90, 2, "RW", 0, 0, 16383),
        _r("Bus Watchdog", 98, 1, "RW", 0, 0, 127, "20 ms"),
        _r("Goal PWM", 100, 2, "RW", 885, -885, 885, signed=True),
        _r("Goal Current", 102, 2, "RW", 1941, -1941, 1941, "3.36 mA", signed=True),
        _r("Goal Velocity", 104, 4, "RW", 0, -1023, 1023, "0.229 rpm", signed=True),
        _r("Profile Acceleration", 108, 4, "RW", 0, 0, 32767, "214.577 rev/min^2"),
        _r("Profile Velocity", 112, 4, "RW", 0, 0, 32767, "0.229 rpm"),
        _r("Goal Position", 116, 4, "RW", 0, -POS_LIMIT, POS_LIMIT, "pulse", signed=True),
        _r("Realtime Tick", 120, 2, "R", 0, 0, 32767, "ms"),
        _r("Moving", 122, 1, "R", 0, 0, 1),
        _r("Moving Status", 123, 1, "R", 0, 0, 255),
        _r("Present PWM", 124, 2, "R", 0, -885, 885, signed=True),
        _r("Present Current", 126, 2, "R", 0, -32768, 32767, "3.36 mA", signed=True),
        _r("Present Velocity", 128, 4, "R", 0, -2**31, 2**31 - 1, "0.229 rpm", signed=True),
        _r("Present Position", 132, 4, "R", 0, -2**31, 2**31 - 1, "pulse", signed=True),
        _r("Velocity Trajectory", 136, 4, "R", 0, -2**31, 2**31 - 1, "0.229 rpm", signed=True),
        _r("Position Trajectory", 140, 4, "R", 0, -2**31, 2**31 - 1, "pulse", signed=True),
        _r("Present Input Voltage", 144, 2, "R", 120, 0, 255, "0.1 V"),
        _r("Present Temperature", 146, 1, "R", 30, 0, 255, "C"),
    ),
)

MX64_P1 = ModelSpec(
    model_number=310, name="MX-64(1.0)", protocol=1, firmware=39, eeprom_locked_by_torque=False,
    registers=(
        _r("Model Number", 0, 2, "R", 310, 0, 65535, eeprom=E),
        _r("Firmware Version", 2, 1, "R", 39, 0, 255, eeprom=E),
        _r("ID", 3, 1, "RW", 1, 0, 253, eeprom=E),
        _r("Baud Rate", 4, 1, "RW", 34, 0, 254, eeprom=E),
        _r("Return Delay Time", 5, 1, "RW", 250, 0, 254, "2 us", eeprom=E),
        _r("CW Angle Limit", 6, 2, "RW", 0, 0, 4095, "pulse", eeprom=E),
        _r("CCW Angle Limit", 8, 2, "RW", 4095, 0, 4095, "pulse", eeprom=E),
        _r("Temperature Limit", 11, 1, "RW", 80, 0, 99, "C", eeprom=E),
        _r("Min Voltage Limit", 12, 1, "RW", 60, 50, 160, "0.1 V", eeprom=E),
        _r("Max Voltage Limit", 13, 1, "RW", 160, 50, 160, "0.1 V", eeprom=E),
        _r("Max Torque", 14, 2, "RW", 1023, 0, 1023, eeprom=E),
        _r("Status Return Level", 16, 1, "RW", 2, 0, 2, eeprom=E),
        _r("Alarm LED", 17, 1, "RW", 36, 0, 127, eeprom=E),
        _r("Shutdown", 18, 1, "RW", 36, 0, 127, eeprom=E),
        _r("Multi Turn Offset", 20, 2, "RW", 0, -24576, 24576, "pulse", eeprom=E, signed=True),
        _r("Resolution Divider", 22, 1, "RW", 1, 1, 4, eeprom=E),
        _r("Torque Enable", 24, 1, "RW", 0, 0, 1),
        _r("LED", 25, 1, "RW", 0, 0, 1),
        _r("D Gain", 26, 1, "RW", 0, 0, 254),
        _r("I Gain", 27, 1, "RW", 0, 0, 254),
        _r("P Gain", 28, 1, "RW", 32, 0, 254),
        _r("Goal Position", 30, 2, "RW", 0, 0, 4095, "pulse"),
        _r("Moving Speed", 32, 2, "RW", 0, 0, 2047, "0.114 rpm"),
        _r("Torque Limit", 34, 2, "RW", 1023, 0, 1023),
        _r("Present Position", 36, 2, "R", 0, 0, 4095, "pulse"),
        _r("Present Speed", 38, 2, "R", 0, 0, 2047, "0.114 rpm"),
        _r("Present Load", 40, 2, "R", 0, 0, 2047),
        _r("Present Voltage", 42, 1, "R", 120, 0, 255, "0.1 V"),
        _r("Present Temperature", 43, 1, "R", 30, 0, 255, "C"),
        _r("Registered", 44, 1, "R", 0, 0, 1),
        _r("Moving", 46, 1, "R", 0, 0, 1),
        _r("Lock", 47, 1, "RW", 0, 0, 1),
        _r("Punch", 48, 2, "RW", 0, 0, 1023),
        _r("Current", 68, 2, "R", 2048, 0, 4095, "4.5 mA"),
        _r("Torque Control Mode Enable", 70, 1, "RW", 0, 0, 1),
        _r("Goal Torque", 71, 2, "RW", 0, 0, 2047),
        _r("Goal Acceleration", 73, 1, "RW", 0, 0, 254, "8.583 deg/s^2"),
    ),
)

#: every servo model a wiring may name, by model number
MODELS = {spec.model_number: spec for spec in (MX64_P2, MX64_P1)}

#: Protocol 2.0 Baud Rate register -> bits per second
BAUD_P2 = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}


def baud_p1(value: int) -> int:
    """Protocol 1.0 Baud Rate register -> bits per second (2 M / (value + 1); 250-252 special)."""
    special = {250: 2_250_000, 251: 2_500_000, 252: 3_000_000}
    return special.get(value, round(2_000_000 / (value + 1)))


def baud_of(spec: ModelSpec, value: int) -> int:
    return BAUD_P2.get(value, 0) if spec.protocol == 2 else baud_p1(value)


def register_value_for_baud(spec: ModelSpec, baud: int) -> int:
    """Baud Rate register value that selects ``baud`` (within 3 %), or raise."""
    candidates = range(8) if spec.protocol == 2 else range(255)
    for value in candidates:
        actual = baud_of(spec, value)
        if actual and abs(actual - baud) <= 0.03 * baud:
            return value
    raise ValueError(f"{spec.name} cannot run at {baud} bps")


class Memory:
    """A servo's control-table image: typed register access on top of raw bytes."""

    def __init__(self, spec: ModelSpec) -> None:
        self.spec = spec
        self.data = bytearray(spec.size)
        self._layouts = spec._layout
        self.reset(keep=())

    def reset(self, keep: tuple[str, ...] = ()) -> None:
        kept = {name: self.get(name) for name in keep}
        for reg in self.spec.registers:
            self.set(reg.name, kept.get(reg.name, reg.default))

    def reset_ram(self) -> None:
        for reg in self.spec.registers:
            if not reg.eeprom:
                self.set(reg.name, reg.default)

    def _where(self, name: str) -> RegisterLayout:
        try:
            return self._layouts[name]
        except (KeyError, TypeError):
            raise KeyError(f"{self.spec.name} has no register {name!r}") from None

    def get(self, name: str) -> int:
        address, size, signed, packer = self._where(name)
        if packer is not None:
            return int(packer.unpack_from(self.data, address)[0])
        return int.from_bytes(self.data[address : address + size], "little", signed=signed)

    def set(self, name: str, value: int) -> None:
        address, size, signed, _ = self._where(name)
        # int.to_bytes, not struct: a value out of the register's range raises OverflowError
        self.data[address : address + size] = int(value).to_bytes(size, "little", signed=signed)
