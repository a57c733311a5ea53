"""Bus wiring files (``bus/*.toml``): which servo drives which joint, for the emulator and the robot.

::

    spec = 1
    port = "/dev/ttyUSB0"       # optional: the robot's port, --port's default for --mode robot and
                                # --dry-run ("sim" or absent: none); the emulator ignores it
    models = "models"           # optional: a folder of the lab's own servo-model files
    baud = 1000000
    protocol = 2
    [[servo]]
    id = 1
    model = 311                 # 311 = MX-64 2.0 firmware, 310 = MX-64 Protocol 1.0
    joint = "yaw1"              # yaw1..yaw{n-1}, pitch2..pitch{n}
    direction = 1               # +1 or -1: joint angle sign relative to the servo's
    zero_offset = 2048          # raw position at joint angle 0

Every key: :data:`DYNAMIXEL_KEYS` (``snake-hil check --wiring-keys``). The same file configures
the controller's chain client and the emulated chain, so "swap the port" stays true. Unknown keys,
wrong types and bad values raise :class:`WiringError` naming the file, the key and the value.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from snake_hil.buses import bus_type, imported
from snake_hil.config import KeyDoc, read_toml_file
from snake_hil.wire.canopen.wiring import CanWiring
from snake_hil.wire.dynamixel import ModelFileError
from snake_hil.wire.dynamixel.control_table import MODELS, add_model_folder, require_environment_models

SPEC_VERSION = 1
#: largest wiring file read (a wiring file is a few kB of text)
MAX_FILE_BYTES = 2**20
_JOINT = re.compile(r"^(yaw[1-9][0-9]*|pitch[2-9][0-9]*|pitch1[0-9]+)$")


class WiringError(ValueError):
    """A wiring file cannot be used; the message names the file, key and value."""


@dataclass(frozen=True)
class ServoWiring:
    id: int
    model: int
    joint: str
    direction: int = 1
    zero_offset: int = 2048


@dataclass(frozen=True)
class BusWiring:
    port: str
    baud: int
    protocol: int
    servos: tuple[ServoWiring, ...]
    source: str = ""

    @property
    def bus(self) -> str:
        """The wiring file's ``bus`` value: which chain client drives it."""
        return "dynamixel"

    def by_joint(self, joint: str) -> ServoWiring:
        for servo in self.servos:
            if servo.joint == joint:
                return servo
        raise KeyError(f"{self.source}: no servo drives joint {joint!r}")


BAUDS = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000)

#: every key of a Dynamixel wiring file (the reference's rows; the reader takes exactly these)
DYNAMIXEL_KEYS = (
    KeyDoc("", "spec", "integer", "", "", f"the wiring format version; this version reads spec = {SPEC_VERSION}",
           required=True),
    KeyDoc("", "bus", "string", '"dynamixel"', "", 'the bus type: "dynamixel" (this table) or "canopen"'),
    KeyDoc("", "port", "string", '""', "",
           "the robot's port: a device (/dev/ttyUSB0) or a port URL (spy:..., emulated:...); the default of "
           "--port for runs and --dry-run; \"sim\" or empty: none (the emulators ignore it)"),
    KeyDoc("", "baud", "integer", "", "bps", f"the chain's baud rate, one of {', '.join(map(str, BAUDS))}",
           required=True),
    KeyDoc("", "protocol", "integer", "", "", "the Dynamixel protocol every servo of the chain speaks: 1 or 2",
           required=True),
    KeyDoc("", "models", "string", "unset", "",
           "a folder of the lab's own servo-model files, relative to the wiring file: every *.toml in it is "
           "loaded with the wiring (as SNAKE_HIL_MODELS's folders are)"),
    KeyDoc("[[servo]]", "id", "integer", "", "", "the servo's ID: 0..252 (Protocol 2.0), 0..253 (1.0)",
           required=True),
    KeyDoc("[[servo]]", "model", "integer", "", "",
           "the servo's model number, as a ping answers it: 311 = MX-64 2.0 firmware, 310 = MX-64 Protocol 1.0 "
           "(every model known: snake-hil check --models)", required=True),
    KeyDoc("[[servo]]", "joint", "string", "", "", "the joint it drives: yaw1..yaw{n-1} or pitch2..pitch{n}",
           required=True),
    KeyDoc("[[servo]]", "direction", "integer", "1", "", "+1 or -1: the joint angle's sign against the servo's"),
    KeyDoc("[[servo]]", "zero_offset", "integer", "2048", "", "the raw position (0..4095) at joint angle 0"),
)
_PYTHON_TYPES: dict[str, type] = {"integer": int, "string": str}
_TOP: dict[str, type] = {**{row.key: _PYTHON_TYPES[row.type] for row in DYNAMIXEL_KEYS
                            if not row.table and row.key != "bus"}, "servo": list}
_KIND_NAMES = {int: "an integer", str: "a string", list: "an array of tables ([[servo]])"}
_SHOWN_LENGTH = 120


def _shown(value: Any) -> str:
    """repr(value) for a message, cut so that the message stays one readable line."""
    text = repr(value)
    return text if len(text) <= _SHOWN_LENGTH else text[: _SHOWN_LENGTH - 3] + "..."


_SERVO = {row.key: _PYTHON_TYPES[row.type] for row in DYNAMIXEL_KEYS if row.table == "[[servo]]"}


def _typed(file: str, where: str, key: str, value: Any, kind: type) -> Any:
    if (isinstance(value, bool) and kind is not bool) or not isinstance(value, kind):
        raise WiringError(f"{file}: {where}{key} = {_shown(value)}: must be {_KIND_NAMES.get(kind, kind.__name__)}")
    return value


def wiring_from_dict(data: dict[str, Any], file: str = "<wiring>") -> BusWiring:
    require_environment_models()  # a SNAKE_HIL_MODELS folder that did not load stops here, in one line
    if data.get("bus", "dynamixel") != "dynamixel":
        raise WiringError(f"{file}: bus = {data['bus']!r}: this needs a Dynamixel chain (a CANopen wiring runs "
                          "with snake-hil run / hil --mode lockstep, or robot)")
    data = {key: value for key, value in data.items() if key != "bus"}
    for key, value in data.items():
        if key not in _TOP:
            raise WiringError(f"{file}: unknown key {key!r} (= {_shown(value)}); known keys: {', '.join(_TOP)}")
        _typed(file, "", key, value, _TOP[key])
    if data.get("spec") != SPEC_VERSION:
        raise WiringError(f"{file}: spec = {data.get('spec')!r}: this version reads spec = {SPEC_VERSION}")
    for key in ("baud", "protocol", "servo"):
        if key not in data:
            raise WiringError(f"{file}: missing key {key!r}")
    protocol = data["protocol"]
    if protocol not in (1, 2):
        raise WiringError(f"{file}: protocol = {protocol!r}: must be 1 or 2")
    if data["baud"] not in BAUDS:
        raise WiringError(f"{file}: baud = {data['baud']!r}: must be one of {list(BAUDS)}")
    if "models" in data:  # the lab's own model files, before the servos name them
        if not data["models"].strip():
            raise WiringError(f"{file}: models = {data['models']!r}: must name a folder (relative to the wiring file)")
        try:
            add_model_folder(Path(file).parent / data["models"])
        except ModelFileError as err:
            raise WiringError(f"{file}: models = {data['models']!r}: {err}") from None
    servos = []
    for index, table in enumerate(data["servo"]):
        where = f"[[servo]] #{index + 1} "
        if not isinstance(table, dict):
            raise WiringError(f"{file}: {where}must be a table, got {_shown(table)}")
        for key, value in table.items():
            if key not in _SERVO:
                raise WiringError(
                    f"{file}: {where}unknown key {key!r} (= {_shown(value)}); known keys: {', '.join(_SERVO)}"
                )
            _typed(file, where, key, value, _SERVO[key])
        for key in ("id", "model", "joint"):
            if key not in table:
                raise WiringError(f"{file}: {where}missing key {key!r}")
        servo = ServoWiring(**table)
        limit = 252 if protocol == 2 else 253
        if not 0 <= servo.id <= limit:
            raise WiringError(f"{file}: {where}id = {servo.id}: must be 0..{limit}")
        if servo.model not in MODELS:
            known = ", ".join(f"{number} ({spec.name})" for number, spec in sorted(MODELS.items()))
            raise WiringError(f"{file}: {where}model = {servo.model}: known models {known}")
        if MODELS[servo.model].protocol != protocol:
            raise WiringError(f"{file}: {where}model = {servo.model}: speaks Protocol {MODELS[servo.model].protocol}, "
                              f"the bus is Protocol {protocol}")
        if servo.direction not in (1, -1):
            raise WiringError(f"{file}: {where}direction = {servo.direction}: must be 1 or -1")
        if not _JOINT.match(servo.joint):
            raise WiringError(f"{file}: {where}joint = {servo.joint!r}: must be yaw<i> or pitch<i>")
        if not 0 <= servo.zero_offset <= 4095:
            raise WiringError(f"{file}: {where}zero_offset = {servo.zero_offset}: must be 0..4095")
        servos.append(servo)
    ids = [s.id for s in servos]
    if len(set(ids)) != len(ids):
        raise WiringError(f"{file}: servo ids {ids}: every id must be unique")
    joints = [s.joint for s in servos]
    if len(set(joints)) != len(joints):
        raise WiringError(f"{file}: joints {joints}: every joint must appear once")
    return BusWiring(data.get("port", ""), data["baud"], protocol, tuple(servos), file)


def load_wiring(path: str | Path) -> BusWiring:
    """Read and validate a Dynamixel wiring TOML file (raises :class:`WiringError`, one line)."""
    data = read_toml_file(path, "wiring file", MAX_FILE_BYTES, WiringError)
    return wiring_from_dict(data, str(path))


#: a wiring file of either bus
AnyWiring = BusWiring | CanWiring


def load_any_wiring(path: str | Path) -> AnyWiring:
    """A wiring file of any bus type (:data:`snake_hil.buses.BUS_TYPES`: ``bus = "dynamixel"``, the
    default, or ``"canopen"``), read by its bus's reader."""
    data = read_toml_file(path, "wiring file", MAX_FILE_BYTES, WiringError)
    try:
        kind = bus_type(str(data.get("bus", "dynamixel")))
    except KeyError as err:
        raise WiringError(f"{path}: {err.args[0]}") from None
    wiring: AnyWiring = imported(kind.wiring)(data, str(path), WiringError)
    return wiring


def dynamixel_wiring(data: dict[str, Any], source: str, error: type[Exception] = ValueError) -> BusWiring:
    """The Dynamixel bus's reader (:data:`snake_hil.buses.BUS_TYPES`): raises WiringError itself."""
    return wiring_from_dict(data, source)


#: the conventional chain's baud rate by size: (largest n, baud) -- 1 Mbps up to 12 links, 4 Mbps
#: beyond, where 30 servos at 1 Mbps would take 9.2 ms of a 50 Hz tick (``wire.dynamixel.budget``)
DEFAULT_BAUDS = ((12, 1_000_000), (16, 4_000_000))


def default_baud(n: int) -> int:
    """The baud rate of the conventional n-link chain (:data:`DEFAULT_BAUDS`)."""
    for largest, baud in DEFAULT_BAUDS:
        if n <= largest:
            return baud
    return DEFAULT_BAUDS[-1][1]


def default_wiring(n: int = 6, protocol: int = 2, baud: int | None = None) -> BusWiring:
    """The chain of an n-link robot by convention (``bus/sim{n}.toml``): yaw1..yaw{n-1} on IDs
    1..n-1, then pitch2..pitch{n}; direction +1, zero offset 2048, baud :func:`default_baud`
    unless given. The emulators' default."""
    baud = default_baud(n) if baud is None else baud
    model = 311 if protocol == 2 else 310
    joints = [f"yaw{i}" for i in range(1, n)] + [f"pitch{i}" for i in range(2, n + 1)]
    servos = tuple(ServoWiring(i + 1, model, joint) for i, joint in enumerate(joints))
    return BusWiring("sim", baud, protocol, servos, f"<default n={n}>")
