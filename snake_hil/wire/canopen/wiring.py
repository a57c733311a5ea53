"""CANopen wiring files (``bus = "canopen"``): which CiA 402 drive moves which joint, on which CAN bus.

::

    spec = 1
    bus = "canopen"
    interface = "virtual"       # python-can interface: virtual, udp_multicast, socketcan, pcan, kvaser, ...
    channel = "snake_hil"       # its channel: can0, PCAN_USBBUS1, a multicast group, a virtual bus name
    bitrate = 1000000           # [bit/s]
    controller_node = 127       # the controller's node ID (its heartbeat, which the drives watch)
    [[drive]]
    node = 1                    # CANopen node ID 1..127
    joint = "yaw1"              # yaw1..yaw{n-1}, pitch2..pitch{n}
    counts_per_rev = 4096       # encoder counts per motor turn
    gear_ratio = 1.0            # motor turns per joint turn
    direction = 1               # +1 or -1: joint angle sign relative to the drive's
    zero = 0                    # counts at joint angle 0

The same file configures the controller's CANopen client and the emulated drives. Unknown keys,
wrong types and bad values raise :class:`~snake_hil.wire.wiring.WiringError` naming the file, the
key and the value.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

from snake_hil.config import KeyDoc

__all__ = ["CANOPEN_KEYS", "CanWiring", "DriveWiring", "can_wiring_from_dict", "default_can_wiring"]

_JOINT = re.compile(r"^(yaw[1-9][0-9]*|pitch[2-9][0-9]*|pitch1[0-9]+)$")
BITRATES = (10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000)

#: every key of a CANopen wiring file (the reference's rows; the reader takes exactly these)
CANOPEN_KEYS = (
    KeyDoc("", "spec", "integer", "", "", "the wiring format version: 1", required=True),
    KeyDoc("", "bus", "string", "", "", 'must be "canopen"', required=True),
    KeyDoc("", "interface", "string", "", "",
           "the python-can interface: virtual, udp_multicast, socketcan, pcan, kvaser, ...", required=True),
    KeyDoc("", "channel", "string", "", "",
           "its channel: can0, PCAN_USBBUS1, a virtual bus's name; interface:channel is the default of --port",
           required=True),
    KeyDoc("", "bitrate", "integer", "1000000", "bit/s", f"one of {', '.join(map(str, BITRATES))}"),
    KeyDoc("", "controller_node", "integer", "127", "",
           "the controller's node ID 1..127 (its heartbeat, which the drives' consumers watch)"),
    KeyDoc("[[drive]]", "node", "integer", "", "", "the drive's node ID 1..127 (not the controller's)",
           required=True),
    KeyDoc("[[drive]]", "joint", "string", "", "", "the joint it moves: yaw1..yaw{n-1} or pitch2..pitch{n}",
           required=True),
    KeyDoc("[[drive]]", "counts_per_rev", "integer", "4096", "counts/rev", "encoder counts per motor turn"),
    KeyDoc("[[drive]]", "gear_ratio", "number", "1", "", "motor turns per joint turn"),
    KeyDoc("[[drive]]", "direction", "integer", "1", "", "+1 or -1: the joint angle's sign against the drive's"),
    KeyDoc("[[drive]]", "zero", "integer", "0", "counts", "the position count at joint angle 0"),
)
_TOP_KEYS = {row.key for row in CANOPEN_KEYS if not row.table} | {"drive"}
_DRIVE_KEYS = {row.key for row in CANOPEN_KEYS if row.table == "[[drive]]"}


@dataclass(frozen=True)
class DriveWiring:
    """One drive: its node ID (``id``, as a servo's ID is) and the joint's encoder."""

    id: int
    joint: str
    counts_per_rev: int = 4096
    gear_ratio: float = 1.0
    direction: int = 1
    zero: int = 0


@dataclass(frozen=True)
class CanWiring:
    interface: str
    channel: str
    bitrate: int
    servos: tuple[DriveWiring, ...]  # named as BusWiring's, so joint checks serve both
    controller_node: int = 127
    source: str = ""

    @property
    def protocol(self) -> str:
        return "canopen"

    @property
    def bus(self) -> str:
        """The wiring file's ``bus`` value: which chain client drives it."""
        return "canopen"

    def by_joint(self, joint: str) -> DriveWiring:
        for drive in self.servos:
            if drive.joint == joint:
                return drive
        raise KeyError(f"{self.source}: no drive for joint {joint!r}")


#: counts per turn of a joint (counts_per_rev x gear_ratio): at least this fine a resolution
#: (1,000 counts: 6.3 mrad) and at most this many, so that a joint's +/-3 rad range, its zero and
#: its top speed (6.6 rad/s) all stay within a 32-bit position or velocity value
MIN_COUNTS_PER_JOINT_TURN = 1_000
MAX_COUNTS_PER_JOINT_TURN = 2**29


def can_wiring_from_dict(data: dict[str, Any], source: str, error: type[Exception] = ValueError) -> CanWiring:
    """A validated :class:`CanWiring` from a parsed wiring file (``error``: the exception to raise)."""

    def fail(key: str, value: Any, problem: str) -> Exception:
        return error(f"{source}: {key} = {value!r}: {problem}")

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise fail(unknown[0], data[unknown[0]], f"unknown key (known: {', '.join(sorted(_TOP_KEYS))})")
    if data.get("spec") != 1:
        raise fail("spec", data.get("spec"), "must be 1")
    for key in ("interface", "channel"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise fail(key, data.get(key), "must be a non-empty string")
    bitrate = data.get("bitrate", 1_000_000)
    if isinstance(bitrate, bool) or bitrate not in BITRATES:
        raise fail("bitrate", bitrate, f"must be one of {', '.join(str(b) for b in BITRATES)}")
    controller = data.get("controller_node", 127)
    if isinstance(controller, bool) or not isinstance(controller, int) or not 1 <= controller <= 127:
        raise fail("controller_node", controller, "must be a node ID 1..127")
    entries = data.get("drive")
    if not isinstance(entries, list) or not entries:
        raise fail("drive", entries, "needs at least one [[drive]] table")
    drives = []
    for k, entry in enumerate(entries):
        where = f"drive[{k}]"
        if not isinstance(entry, dict):
            raise fail(where, entry, "must be a table")
        bad = sorted(set(entry) - _DRIVE_KEYS)
        if bad:
            raise fail(f"{where}.{bad[0]}", entry[bad[0]], f"unknown key (known: {', '.join(sorted(_DRIVE_KEYS))})")
        node = entry.get("node")
        if isinstance(node, bool) or not isinstance(node, int) or not 1 <= node <= 127 or node == controller:
            raise fail(f"{where}.node", node, f"must be a node ID 1..127, not the controller's ({controller})")
        joint = entry.get("joint")
        if not isinstance(joint, str) or not _JOINT.match(joint):
            raise fail(f"{where}.joint", joint, "must be yaw1..yaw{n-1} or pitch2..pitch{n}")
        counts = entry.get("counts_per_rev", 4096)
        if isinstance(counts, bool) or not isinstance(counts, int) or counts <= 0:
            raise fail(f"{where}.counts_per_rev", counts, "must be an integer > 0")
        gear = entry.get("gear_ratio", 1.0)
        if isinstance(gear, bool) or not isinstance(gear, (int, float)) or not math.isfinite(gear) or not gear > 0:
            raise fail(f"{where}.gear_ratio", gear, "must be a finite number > 0")
        per_turn = counts * float(gear)  # counts per turn of the joint
        if not MIN_COUNTS_PER_JOINT_TURN <= per_turn <= MAX_COUNTS_PER_JOINT_TURN:
            raise fail(f"{where}.counts_per_rev", counts,
                       f"with gear_ratio = {gear!r}: {per_turn:.6g} counts per joint turn, must be "
                       f"{MIN_COUNTS_PER_JOINT_TURN:,}..{MAX_COUNTS_PER_JOINT_TURN:,} (a resolution of "
                       f"{2 * math.pi / MIN_COUNTS_PER_JOINT_TURN:.4f} rad or finer, and every joint angle "
                       "and speed within a 32-bit count)")
        direction = entry.get("direction", 1)
        if direction not in (1, -1) or isinstance(direction, bool):
            raise fail(f"{where}.direction", direction, "must be 1 or -1")
        zero = entry.get("zero", 0)
        if isinstance(zero, bool) or not isinstance(zero, int) or not -(1 << 31) <= zero < 1 << 31:
            raise fail(f"{where}.zero", zero, "must be an integer count (32-bit)")
        drives.append(DriveWiring(node, joint, counts, float(gear), direction, zero))
    nodes = [d.id for d in drives]
    joints = [d.joint for d in drives]
    for key, doubled in (("node", sorted({v for v in nodes if nodes.count(v) > 1})),
                         ("joint", sorted({v for v in joints if joints.count(v) > 1}))):
        if doubled:
            raise fail(f"drive.{key}", doubled[0], "appears twice")
    return CanWiring(data["interface"], data["channel"], int(bitrate), tuple(drives), controller, source)



def default_can_wiring(n: int = 6, interface: str = "virtual", channel: str = "snake_hil") -> CanWiring:
    """The drives of an n-link robot by convention (``bus/sim{n}_canopen.toml``): yaw1..yaw{n-1} on
    nodes 1..n-1, then pitch2..pitch{n}; 4096 counts per turn, no gear, direction +1, zero 0."""
    joints = [f"yaw{i}" for i in range(1, n)] + [f"pitch{i}" for i in range(2, n + 1)]
    return CanWiring(interface, channel, 1_000_000, tuple(DriveWiring(k + 1, joint) for k, joint in enumerate(joints)),
                     source=f"<default CANopen n={n}>")
