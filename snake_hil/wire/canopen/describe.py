"""What a CANopen frame says, for people: one frame (COB-ID and data) as its kind, the node it is
from or for, and its fields decoded by the object dictionary (CiA 301's predefined connection set:
NMT, SYNC, EMCY, PDOs, SDO, heartbeat). Pure: no bus, no clock.

The PDOs' contents are the mapping the controller configured (:class:`FrameLayout`, given by the
chain that set it up); a PDO it did not map is shown by its COB-ID and bytes. SDOs are decoded
from their command byte (CiA 301 7.2.4.3): initiate upload/download, segments, aborts (by the abort
code's name); an expedited value by its object's data type in the EDS. Block transfers and LSS are
named, not decoded. A frame as bytes (for a recording's pipe) is :func:`pack_frame`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from snake_hil.wire.canopen import cia402
from snake_hil.wire.canopen.dictionary import ObjectDictionary
from snake_hil.wire.canopen.protocol import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    RPDO_BASES,
    SDO_RX_BASE,
    SDO_TX_BASE,
    SYNC_COB_ID,
    TPDO_BASES,
    Abort,
    NmtCommand,
    NmtState,
)

__all__ = ["CanFrame", "FrameLayout", "describe_frame", "emcy_meaning", "pack_frame", "unpack_frame"]

#: a frame's header in :func:`pack_frame`: the identifier with its flag bits, then the DLC
_HEADER = struct.Struct("<IB")
_EXTENDED, _REMOTE, _ERROR = 1 << 31, 1 << 30, 1 << 29
#: CiA 301 emergency error code classes, by their high byte (the high nibble where a byte is not listed)
_EMCY_CLASSES: dict[int, str] = {
    0x00: "error reset or no error", 0x10: "generic error", 0x20: "current", 0x30: "voltage",
    0x40: "temperature", 0x50: "device hardware", 0x60: "device software", 0x70: "additional modules",
    0x80: "monitoring", 0x81: "communication", 0x82: "protocol error", 0x90: "external error",
    0xF0: "additional functions", 0xFF: "device specific",
}
_EMCY_CODES: dict[int, str] = {
    0x8110: "CAN overrun", 0x8120: "CAN error passive", 0x8130: "life guard or heartbeat error",
    0x8140: "recovered from bus off", 0x8210: "PDO not processed (length)", 0x8220: "PDO length exceeded",
}
_SDO_REQUESTS = {0: "download segment", 1: "initiate download", 2: "initiate upload", 3: "upload segment",
                 4: "abort", 5: "block upload", 6: "block download"}
_SDO_RESPONSES = {0: "upload segment", 1: "download segment", 2: "initiate upload", 3: "initiate download",
                  4: "abort", 5: "block download", 6: "block upload"}


@dataclass(frozen=True)
class CanFrame:
    """One classic CAN frame as it crossed the bus."""

    arbitration_id: int
    data: bytes
    extended: bool = False
    remote: bool = False
    error: bool = False
    dlc: int | None = None  # the DLC sent (a remote frame's, where it has no data); None: len(data)


def pack_frame(arbitration_id: int, data: bytes | bytearray, extended: bool = False, remote: bool = False,
               error: bool = False, dlc: int | None = None) -> bytes:
    """A frame as bytes: its identifier (flags in bits 29-31), its DLC, its data."""
    flags = (_EXTENDED if extended else 0) | (_REMOTE if remote else 0) | (_ERROR if error else 0)
    return _HEADER.pack((arbitration_id & 0x1FFF_FFFF) | flags, len(data) if dlc is None else dlc & 0xFF) + bytes(data)


def unpack_frame(packed: bytes) -> CanFrame:
    """The frame of :func:`pack_frame`'s bytes (ValueError if they are shorter than a header)."""
    if len(packed) < _HEADER.size:
        raise ValueError(f"a packed CAN frame has at least {_HEADER.size} bytes, not {len(packed)}")
    word, dlc = _HEADER.unpack_from(packed)
    return CanFrame(word & 0x1FFF_FFFF, packed[_HEADER.size:], bool(word & _EXTENDED), bool(word & _REMOTE),
                    bool(word & _ERROR), dlc)


@dataclass(frozen=True)
class FrameLayout:
    """What a bus's frames are decoded by: the PDOs its controller configured (COB-ID -> its name,
    e.g. "TPDO1", the node, the mapped objects as (index, subindex) in order) and the EDS of its
    drives (a path; None: the emulated drive's). Plain data: it is pickled to a recorder process."""

    pdos: Mapping[int, tuple[str, int, tuple[tuple[int, int], ...]]] = field(default_factory=dict)
    eds: str | None = None

    @classmethod
    def of(cls, entries: Iterable[tuple[int, str, int, Iterable[tuple[int, int]]]], eds: str | None = None
           ) -> FrameLayout:
        return cls({cob_id: (name, node, tuple((int(i), int(s)) for i, s in objects))
                    for cob_id, name, node, objects in entries}, eds)


def emcy_meaning(code: int) -> str:
    """An emergency error code in CiA 301's words (its class where the code itself is not listed)."""
    if code in _EMCY_CODES:
        return _EMCY_CODES[code]
    high = code >> 8
    return _EMCY_CLASSES.get(high, _EMCY_CLASSES.get(high & 0xF0, "unknown class"))


def describe_frame(frame: CanFrame, dictionary: ObjectDictionary | None = None,
                   layout: FrameLayout | None = None) -> tuple[str, int | None, dict[str, Any]]:
    """(kind, node, fields) of one frame. ``kind``: NMT, SYNC, EMCY, TPDO1..4, RPDO1..4, SDO
    request, SDO response, heartbeat, boot-up, node guarding, or another; ``node``: the node it is
    from or for (0: an NMT command to all; None: none). Never raises on a frame's contents."""
    cob_id, data = frame.arbitration_id, frame.data
    if frame.error:
        return "error frame", None, {}
    if frame.extended:
        return "extended frame", None, {}
    function, node = cob_id & 0x780, cob_id & 0x7F
    if cob_id == NMT_COB_ID:
        return "NMT", (data[1] if len(data) > 1 else None), _nmt(data)
    if cob_id == SYNC_COB_ID:
        return "SYNC", None, ({"counter": data[0]} if len(data) == 1 else {})
    if function == EMCY_BASE and node:
        return "EMCY", node, _emcy(data)
    if function == HEARTBEAT_BASE and node:
        if frame.remote:
            return "node guarding", node, {}
        if len(data) != 1:
            return "heartbeat", node, {"malformed": f"{len(data)} bytes"}
        state = data[0] & 0x7F
        try:
            name = NmtState(state).name.lower().replace("_", "-")
        except ValueError:
            name = f"0x{state:02X}"
        return ("boot-up" if state == NmtState.BOOT_UP else "heartbeat"), node, {"state": name}
    if function in (SDO_TX_BASE, SDO_RX_BASE) and node:
        return _sdo(function == SDO_RX_BASE, node, data, dictionary)
    if function in TPDO_BASES or function in RPDO_BASES:
        mapped = None if layout is None else layout.pdos.get(cob_id)
        if mapped is None:
            name = (f"TPDO{TPDO_BASES.index(function) + 1}" if function in TPDO_BASES
                    else f"RPDO{RPDO_BASES.index(function) + 1}")
            return name, node or None, {}
        name, mapped_node, objects = mapped
        return name, mapped_node, _pdo(data, objects, dictionary)
    return "other", None, {}


def _nmt(data: bytes) -> dict[str, Any]:
    if len(data) != 2:
        return {"malformed": f"{len(data)} bytes"}
    try:
        command = NmtCommand(data[0]).name.lower().replace("_", " ")
    except ValueError:
        command = f"0x{data[0]:02X}"
    return {"command": command, "target": "all" if data[1] == 0 else data[1]}


def _emcy(data: bytes) -> dict[str, Any]:
    if len(data) < 3:
        return {"malformed": f"{len(data)} bytes"}
    code = int.from_bytes(data[0:2], "little")
    return {"error_code": f"0x{code:04X}", "meaning": emcy_meaning(code), "error_register": data[2],
            **({"manufacturer": data[3:8].hex(" ")} if len(data) > 3 else {})}


def _object(dictionary: ObjectDictionary | None, index: int, subindex: int) -> tuple[str, Any]:
    entry = None if dictionary is None else dictionary.entry(index, subindex)
    return (f"0x{index:04X}.{subindex}" + ("" if entry is None else f" {entry.name}")), entry


def _value(entry: Any, raw: bytes) -> Any:
    """A value by its entry's type (an integer of its size where the dictionary has no entry)."""
    if entry is not None and entry.type.size in (None, len(raw)):
        try:
            return entry.type.decode(raw)
        except (struct.error, ValueError):
            pass
    return int.from_bytes(raw, "little")


def _sdo(request: bool, node: int, data: bytes, dictionary: ObjectDictionary | None) -> tuple[str, int, dict[str, Any]]:
    kind = "SDO request" if request else "SDO response"
    if len(data) != 8:
        return kind, node, {"malformed": f"{len(data)} bytes"}
    command = data[0]
    specifier = command >> 5
    service = (_SDO_REQUESTS if request else _SDO_RESPONSES).get(specifier, f"specifier {specifier}")
    fields: dict[str, Any] = {"service": service}
    initiate = specifier in ((1, 2) if request else (2, 3)) or specifier == 4
    if initiate:
        index, subindex = int.from_bytes(data[1:3], "little"), data[3]
        fields["object"], entry = _object(dictionary, index, subindex)
        if specifier == 4:
            code = int.from_bytes(data[4:8], "little")
            try:
                reason = Abort(code).name.lower().replace("_", " ")
            except ValueError:
                reason = "unknown"
            fields.update(abort_code=f"0x{code:08X}", reason=reason)
        elif command & 0x02 and service in ("initiate download", "initiate upload") and (
                request == (service == "initiate download")):  # expedited: the value is in the frame
            size = 4 - ((command >> 2) & 0x03) if command & 0x01 else 4
            fields["value"] = _value(entry, data[4:4 + size])
        elif command & 0x01:
            fields["size"] = int.from_bytes(data[4:8], "little")
    else:
        fields["toggle"] = (command >> 4) & 0x01
    return kind, node, fields


def _pdo(data: bytes, objects: tuple[tuple[int, int], ...], dictionary: ObjectDictionary | None) -> dict[str, Any]:
    fields: dict[str, Any] = {}
    offset = 0
    for index, subindex in objects:
        name, entry = _object(dictionary, index, subindex)
        size = None if entry is None else entry.type.size
        if size is None or offset + size > len(data):
            fields["malformed"] = f"{len(data)} bytes do not hold the mapping"
            return fields
        value = _value(entry, data[offset:offset + size])
        offset += size
        label = entry.name if entry is not None else name
        fields[label] = value
        if (index, subindex) == (0x6041, 0) and isinstance(value, int):
            state = cia402.state_of(value)
            fields["state"] = state.value if state is not None else f"no state (0x{value:04X})"
        elif (index, subindex) == (0x6040, 0) and isinstance(value, int):
            fields["command"] = cia402.command_of(value) or f"0x{value:04X}"
    if offset != len(data):
        fields["malformed"] = f"{len(data)} bytes for a {offset}-byte mapping"
    return fields
