"""Servo control tables as data: one declaration per register, its unit in SI, the operating
modes, and a memory image with access rules. The single place where an address, a size, a unit
or a servo model is declared: the controller's chain client, the emulated servos and the
simulated motor all read it.

Every model is one TOML file in ``snake_hil/wire/dynamixel/models/`` (package data): its number,
name, protocol and firmware, the motor at its rated voltage, and its control table -- one entry
per register (address, size, access, initial value, range, unit, EEPROM area, signed), plus the
banks of Indirect Address / Indirect Data pairs, generated. Each file cites the ROBOTIS e-Manual
page its facts come from. Adding a model is adding a file: to the package, or to a lab's own
folder, named by a wiring file's ``models`` key or by the environment variable
``SNAKE_HIL_MODELS`` (:func:`add_model_folder`). Signed registers hold two's complement values.
"""

from __future__ import annotations

import logging
import math
import os
import struct
from dataclasses import dataclass, field
from enum import IntEnum
from pathlib import Path
from typing import Any

from snake_hil.wire.dynamixel import ModelFileError

log = logging.getLogger(__name__)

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
    "2.69 mA": 2.69e-3,
    "1 mA": 1e-3,
    "0.111 rpm": 0.111 * _RPM,
    #: AX-12A positions: 300 degrees over 1024 values (the e-Manual rounds it to 0.29 deg)
    "0.29 deg": math.radians(300.0 / 1024.0),
    #: fractions (of the maximum torque, of full PWM duty)
    "0.1 %": 1e-3,
    "0.113 %": 1.13e-3,
    #: XL330 PWM Slope: volts per second
    "1.977 mV/ms": 1.977,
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
class IndirectBank:
    """Indirect Address ``first`` .. ``first + count - 1`` at ``address`` (2 bytes each) and their
    Indirect Data bytes at ``data`` (1 byte each)."""

    first: int
    count: int
    address: int
    data: int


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
    #: the supply the motor figures are given at [V]
    rated_voltage: float = 12.0
    #: the Indirect Address / Indirect Data banks (Protocol 2.0 firmware)
    indirect: tuple[IndirectBank, ...] = ()
    #: where its facts come from (the e-Manual page)
    source: str = ""
    #: the Operating Mode values the firmware accepts (Protocol 2.0; others are a Data Range Error)
    operating_modes: tuple[int, ...] = ()
    # lookup indexes, built once by __post_init__ (the spec is frozen data)
    _by_name: dict[str, Register] = field(init=False, repr=False, compare=False)
    _covering: tuple[Register | None, ...] = field(init=False, repr=False, compare=False)
    _size: int = field(init=False, repr=False, compare=False)
    _layout: dict[str, RegisterLayout] = field(init=False, repr=False, compare=False)
    _indirect_data: dict[int, int] = field(init=False, repr=False, compare=False)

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
        # every Indirect Data byte's address -> its Indirect Address register's address
        mapping = {bank.data + k: bank.address + 2 * k for bank in self.indirect for k in range(bank.count)}
        object.__setattr__(self, "_indirect_data", mapping)

    @property
    def size(self) -> int:
        return self._size

    def has(self, name: str) -> bool:
        return name in self._by_name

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

    @property
    def indirect_data(self) -> dict[int, int]:
        """Indirect Data byte address -> the address of the Indirect Address register that points it."""
        return self._indirect_data

    def indirect_span(self, address: int, length: int) -> bool:
        """Whether the bytes [address, address + length) include an Indirect Data byte."""
        return any(bank.data < address + length and address < bank.data + bank.count for bank in self.indirect)

    def at(self, address: int) -> Register | None:
        """The register whose bytes include ``address`` (None between registers and off the table)."""
        covering = self._covering
        if 0 <= address < len(covering):
            return covering[address]
        return None


#: every servo model a wiring may name, by model number: one data file per model (see load_models)
MODELS: dict[int, ModelSpec] = {}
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


# --- models as data files ---------------------------------------------------------------------

#: units a register may name that have no SI scale (shown, never converted)
LABEL_UNITS = frozenset({"C"})
#: where the model files are: one TOML file per model, package data
MODELS_PACKAGE = "snake_hil.wire.dynamixel.models"


def _indirect_registers(bank: IndirectBank, targets: tuple[int, int]) -> list[Register]:
    out = []
    for k in range(bank.count):
        number = bank.first + k
        out.append(Register(f"Indirect Address {number}", bank.address + 2 * k, 2, "RW", True, bank.data + k,
                            targets[0], targets[1]))
    for k in range(bank.count):
        out.append(Register(f"Indirect Data {bank.first + k}", bank.data + k, 1, "RW", False, 0, 0, 255))
    return out


def _field(table: dict[str, Any], key: str, kind: type | tuple[type, ...], where: str) -> Any:
    if key not in table:
        raise ModelFileError(f"{where}: missing key {key!r}")
    value = table[key]
    if isinstance(value, bool) and kind is not bool:
        raise ModelFileError(f"{where}: {key} = {value!r}: must be {getattr(kind, '__name__', kind)}")
    if not isinstance(value, kind):
        raise ModelFileError(f"{where}: {key} = {value!r}: must be {getattr(kind, '__name__', kind)}")
    return value


_MODEL_KEYS = {"number", "name", "protocol", "firmware", "eeprom_locked_by_torque", "source", "operating_modes"}
_MOTOR_KEYS = {"rated_voltage", "stall_torque", "stall_current", "no_load_speed", "resolution", "gear_ratio"}
_REGISTER_KEYS = {"name", "address", "size", "access", "initial", "range", "unit", "eeprom", "signed"}
_BANK_KEYS = ("first", "count", "address", "data")


def _no_unknown(table: dict[str, Any], known: set[str] | tuple[str, ...], where: str) -> None:
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise ModelFileError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")


def _register_entry(entry: Any, where: str) -> Register:
    if not isinstance(entry, dict):
        raise ModelFileError(f"{where}: must be a table {{name = ..., address = ...}}")
    _no_unknown(entry, _REGISTER_KEYS, where)
    name = _field(entry, "name", str, where)
    where = f"{where} ({name})"
    address = _field(entry, "address", int, where)
    size = _field(entry, "size", int, where)
    access = _field(entry, "access", str, where)
    unit = entry.get("unit", "")
    known_unit = isinstance(unit, str) and (not unit or unit in UNITS or unit in LABEL_UNITS)
    if address < 0 or size not in (1, 2, 4) or access not in ("R", "RW") or not known_unit:
        bad = ("address" if address < 0 else "size" if size not in (1, 2, 4)
               else "access" if access not in ("R", "RW") else "unit")
        raise ModelFileError(f"{where}: {bad} = {entry.get(bad)!r} is not one this code knows (address >= 0; "
                             f"size 1, 2, 4; access R, RW; units {sorted(UNITS) + sorted(LABEL_UNITS)})")
    flags = {key: entry.get(key, False) for key in ("eeprom", "signed")}
    for key, value in flags.items():
        if not isinstance(value, bool):
            raise ModelFileError(f"{where}: {key} = {value!r}: must be true or false")
    bounds = _field(entry, "range", list, where)
    if len(bounds) != 2 or not all(isinstance(v, int) and not isinstance(v, bool) for v in bounds):
        raise ModelFileError(f"{where}: range = {bounds!r}: must be [min, max], integers")
    low, high = bounds
    span = (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1) if flags["signed"] else (0, (1 << (8 * size)) - 1)
    if not span[0] <= low <= high <= span[1]:
        raise ModelFileError(f"{where}: range = {bounds!r}: must be min <= max within what {size} "
                             f"{'signed' if flags['signed'] else 'unsigned'} byte(s) hold {list(span)}")
    initial = _field(entry, "initial", int, where)
    if not low <= initial <= high:
        raise ModelFileError(f"{where}: initial = {initial} is outside its range [{low}, {high}]")
    return Register(name, address, size, access, flags["eeprom"], initial, low, high, unit, flags["signed"])


def _operating_modes(model: dict[str, Any], registers: dict[str, Register], where: str) -> tuple[int, ...]:
    """The [model] operating_modes list: required where there is an Operating Mode register, each a
    mode this code simulates, within the register's range; the current modes need current sensing."""
    if "Operating Mode" not in registers:
        if "operating_modes" in model:
            raise ModelFileError(f"{where}: operating_modes: the model has no Operating Mode register")
        return ()
    modes = _field(model, "operating_modes", list, where)
    reg = registers["Operating Mode"]
    known = {int(mode) for mode in OperatingMode}
    for mode in modes:
        if isinstance(mode, bool) or not isinstance(mode, int) or mode not in known:
            raise ModelFileError(f"{where}: operating_modes: {mode!r} is not an Operating Mode this code simulates "
                                 f"({', '.join(f'{int(m)} {m.name.lower()}' for m in OperatingMode)})")
        if not reg.minimum <= mode <= reg.maximum:
            raise ModelFileError(f"{where}: operating_modes: {mode} is outside Operating Mode's range "
                                 f"[{reg.minimum}, {reg.maximum}]")
        if mode in (OperatingMode.CURRENT, OperatingMode.CURRENT_BASED_POSITION) and "Goal Current" not in registers:
            raise ModelFileError(f"{where}: operating_modes: {mode} needs Goal Current, which the model has not")
    if reg.default not in modes or len(set(modes)) != len(modes):
        raise ModelFileError(f"{where}: operating_modes = {modes!r}: must list each mode once, the register's "
                             f"initial value ({reg.default}) among them")
    return tuple(sorted(modes))


def model_from_toml(data: dict[str, Any], file: str) -> ModelSpec:
    """A :class:`ModelSpec` from a parsed model file (raises :class:`ModelFileError`)."""
    for section in ("model", "motor", "control_table"):
        if not isinstance(data.get(section), dict):
            raise ModelFileError(f"{file}: missing table [{section}]")
    _no_unknown(data, {"model", "motor", "control_table"}, file)
    model, motor, table = data["model"], data["motor"], data["control_table"]
    _no_unknown(model, _MODEL_KEYS, f"{file}: [model]")
    _no_unknown(motor, _MOTOR_KEYS, f"{file}: [motor]")
    _no_unknown(table, {"registers", "indirect", "indirect_targets"}, f"{file}: [control_table]")
    number = _field(model, "number", int, f"{file}: [model]")
    protocol = _field(model, "protocol", int, f"{file}: [model]")
    firmware = _field(model, "firmware", int, f"{file}: [model]")
    if protocol not in (1, 2):
        raise ModelFileError(f"{file}: [model] protocol = {protocol}: must be 1 or 2")
    entries = _field(table, "registers", list, f"{file}: [control_table]")
    registers = [_register_entry(entry, f"{file}: [control_table] registers[{i}]") for i, entry in enumerate(entries)]
    names = [reg.name for reg in registers]
    doubled = sorted({name for name in names if names.count(name) > 1})
    if doubled:
        raise ModelFileError(f"{file}: [control_table] register {doubled[0]!r} is declared twice")
    by_name = {reg.name: reg for reg in registers}
    for key, value in (("Model Number", number), ("Firmware Version", firmware)):
        if key in by_name and by_name[key].default != value:
            raise ModelFileError(f"{file}: [control_table] {key} initial = {by_name[key].default} but [model] says "
                                 f"{value}")
    banks = []
    for i, bank in enumerate(table.get("indirect", [])):
        where = f"{file}: [[control_table.indirect]] #{i + 1}"
        if not isinstance(bank, dict):
            raise ModelFileError(f"{where}: must be a table")
        _no_unknown(bank, _BANK_KEYS, where)
        banks.append(IndirectBank(*(_field(bank, key, int, where) for key in _BANK_KEYS)))
        if banks[-1].count < 1 or banks[-1].first < 1:
            raise ModelFileError(f"{where}: first and count must be >= 1")
    if banks:
        if protocol != 2:
            raise ModelFileError(f"{file}: [[control_table.indirect]]: indirect addressing is Protocol 2.0 firmware's")
        targets = table.get("indirect_targets")
        end = max(reg.end for reg in registers + [r for b in banks for r in _indirect_registers(b, (0, 0))])
        if (not isinstance(targets, list) or len(targets) != 2 or not all(isinstance(v, int) for v in targets)
                or not 0 <= targets[0] <= targets[1] < end):
            raise ModelFileError(f"{file}: [control_table] indirect_targets = {targets!r}: the banks need "
                                 f"[first, last], the RAM addresses an Indirect Address may hold (within 0..{end - 1})")
        for bank in banks:
            registers += _indirect_registers(bank, (int(targets[0]), int(targets[1])))
    modes = _operating_modes(model, by_name, f"{file}: [model]")
    rpm = _field(motor, "no_load_speed", (int, float), f"{file}: [motor]")
    try:
        return ModelSpec(
            model_number=number, name=_field(model, "name", str, f"{file}: [model]"),
            protocol=protocol, firmware=firmware, registers=tuple(registers),
            eeprom_locked_by_torque=_field(model, "eeprom_locked_by_torque", bool, f"{file}: [model]"),
            stall_torque=float(_field(motor, "stall_torque", (int, float), f"{file}: [motor]")),
            no_load_speed=float(rpm) * _RPM,
            stall_current=float(_field(motor, "stall_current", (int, float), f"{file}: [motor]")),
            rated_voltage=float(_field(motor, "rated_voltage", (int, float), f"{file}: [motor]")),
            indirect=tuple(banks), source=str(model.get("source", "")), operating_modes=modes,
        )
    except (ValueError, OverflowError) as err:  # overlapping registers, a bank over a register
        raise ModelFileError(f"{file}: {err}") from None


def load_models() -> dict[int, ModelSpec]:
    """Every model file of the package, by model number."""
    import tomllib
    from importlib import resources

    models: dict[int, ModelSpec] = {}
    for entry in sorted(resources.files(MODELS_PACKAGE).iterdir(), key=lambda e: e.name):
        if not entry.name.endswith(".toml"):
            continue
        spec = model_from_toml(tomllib.loads(entry.read_text(encoding="utf-8")), f"models/{entry.name}")
        if spec.model_number in models:
            raise ModelFileError(f"models/{entry.name}: model number {spec.model_number} is also "
                                 f"{models[spec.model_number].name}'s")
        models[spec.model_number] = spec
        MODEL_FILES[spec.model_number] = f"{MODELS_PACKAGE.replace('.', '/')}/{entry.name}"
    return models


#: the environment variable naming folders of a lab's own model files (separated by os.pathsep)
MODELS_ENV = "SNAKE_HIL_MODELS"
#: largest model file read (a control table is a few kB of text)
MAX_MODEL_FILE_BYTES = 2**20


def add_model_folder(folder: str | Path) -> list[ModelSpec]:
    """Load every ``*.toml`` of a lab's folder into :data:`MODELS` (a wiring file's ``models`` key,
    :data:`MODELS_ENV`): all of them or, when one cannot be used, none. A file loaded before is
    skipped; a model number that another file defines is a :class:`ModelFileError` naming both
    files (one number, one definition)."""
    import tomllib

    path = Path(folder)
    if not path.is_dir():
        raise ModelFileError(f"{folder}: not a folder of servo-model files")
    added: dict[int, tuple[ModelSpec, str]] = {}
    for entry in sorted(path.glob("*.toml")):
        where = str(entry.resolve())
        if where in MODEL_FILES.values():
            continue
        try:
            raw = entry.read_bytes()
            if len(raw) > MAX_MODEL_FILE_BYTES:
                raise ModelFileError(f"{entry}: larger than {MAX_MODEL_FILE_BYTES} bytes")
            data = tomllib.loads(raw.decode("utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
            raise ModelFileError(f"{entry}: cannot be read as a model file ({err})") from None
        spec = model_from_toml(data, str(entry))
        number = spec.model_number
        if number in MODELS or number in added:
            other = MODEL_FILES.get(number, "the package") if number in MODELS else added[number][1]
            name = MODELS[number].name if number in MODELS else added[number][0].name
            raise ModelFileError(f"{entry}: model number {number} is already defined by {other} ({name}): one "
                                 "number, one model file")
        added[number] = (spec, where)
    for number, (spec, where) in added.items():  # every file could be used: now they are
        MODELS[number] = spec
        MODEL_FILES[number] = where
    return [spec for spec, _ in added.values()]


def lab_model_folders() -> list[str]:
    """The folders of the lab's model files loaded so far (not the package's), for a child process
    that must know the same models (the recorder: ``MODELS_ENV``)."""
    package = MODELS_PACKAGE.replace(".", "/")
    return sorted({str(Path(path).parent) for path in MODEL_FILES.values() if not path.startswith(package)})


#: why a folder :data:`MODELS_ENV` names could not be loaded (empty: each was): not raised at import,
#: where it would break every importer (the pytest plugin, a command's error handling), but by
#: :func:`require_environment_models` where models are used (every wiring file, ``check --models``)
ENVIRONMENT_ERRORS: list[ModelFileError] = []


def add_models_from_environment() -> None:
    """The folders :data:`MODELS_ENV` names, loaded into :data:`MODELS` (at import); a folder that
    cannot be used is logged and kept in :data:`ENVIRONMENT_ERRORS`."""
    for folder in os.environ.get(MODELS_ENV, "").split(os.pathsep):
        if folder.strip():
            try:
                add_model_folder(folder.strip())
            except ModelFileError as err:
                ENVIRONMENT_ERRORS.append(ModelFileError(f"{MODELS_ENV}: {err}"))
                log.error("%s", ENVIRONMENT_ERRORS[-1])


def require_environment_models() -> None:
    """Raise the first :data:`ENVIRONMENT_ERRORS`: a run or a listing never goes on without models
    the environment names."""
    if ENVIRONMENT_ERRORS:
        raise ENVIRONMENT_ERRORS[0]


#: where each model of MODELS was read from: the package's file, or a lab's (its absolute path)
MODEL_FILES: dict[int, str] = {}
MODELS.update(load_models())
add_models_from_environment()
#: the robot's servo (2.0 firmware) and its original firmware
MX64_P2 = MODELS[311]
MX64_P1 = MODELS[310]
