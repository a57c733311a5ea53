"""A CANopen object dictionary read from an EDS file (CiA 306): entries by (index, subindex), with
their data type, access, default (``$NODEID`` resolved), limits and PDO mappability, and the codec
of their values on the wire (little-endian, CiA 301 basic types).

For the emulated drives' side; the controller's canopen client reads the same EDS with the canopen
package's own importer. Not modelled: DOMAIN objects, compact sub-object notation, object links.
"""

from __future__ import annotations

import configparser
import re
import struct
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

__all__ = ["DRIVE_EDS", "DataType", "EdsError", "Entry", "ObjectDictionary", "load_eds"]

#: the emulated CiA 402 drive's EDS (package data)
DRIVE_EDS = "drive.eds"

#: CiA 301 basic data types: code -> (name, struct format; "" for a visible string)
_TYPES: dict[int, tuple[str, str]] = {
    0x01: ("BOOLEAN", "<?"), 0x02: ("INTEGER8", "<b"), 0x03: ("INTEGER16", "<h"), 0x04: ("INTEGER32", "<i"),
    0x05: ("UNSIGNED8", "<B"), 0x06: ("UNSIGNED16", "<H"), 0x07: ("UNSIGNED32", "<I"), 0x08: ("REAL32", "<f"),
    0x09: ("VISIBLE_STRING", ""), 0x15: ("INTEGER64", "<q"), 0x1B: ("UNSIGNED64", "<Q"),
}
_ACCESS = {"ro", "wo", "rw", "rwr", "rww", "const"}


class EdsError(ValueError):
    """An EDS file this code cannot use; the message names the file, section and key."""


@dataclass(frozen=True)
class DataType:
    code: int
    name: str
    fmt: str

    @property
    def size(self) -> int | None:
        """Bytes on the wire (None: a string, as long as its value)."""
        return struct.calcsize(self.fmt) if self.fmt else None

    @property
    def signed(self) -> bool:
        return self.fmt[-1:] in ("b", "h", "i", "q")

    @property
    def bounds(self) -> tuple[int, int] | None:
        if not self.fmt or self.fmt[-1] in "?f":
            return None
        bits = 8 * struct.calcsize(self.fmt)
        return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if self.signed else (0, (1 << bits) - 1)

    def encode(self, value: int | float | str) -> bytes:
        if not self.fmt:
            return str(value).encode("ascii")
        return struct.pack(self.fmt, value)

    def decode(self, data: bytes) -> int | float | str:
        if not self.fmt:
            return data.decode("ascii", errors="replace")
        value: int | float = struct.unpack(self.fmt, data)[0]
        return int(value) if self.fmt[-1] == "?" else value


@dataclass(frozen=True)
class Entry:
    """One value of the dictionary: an object's (index, subindex)."""

    index: int
    subindex: int
    name: str
    type: DataType
    access: str
    default: int | float | str
    pdo_mappable: bool
    low: int | None = None
    high: int | None = None

    @property
    def readable(self) -> bool:
        return self.access != "wo"

    @property
    def writable(self) -> bool:
        return self.access in ("wo", "rw", "rwr", "rww")

    @property
    def bits(self) -> int:
        """Its length in a PDO mapping entry (strings are not mappable)."""
        return 8 * (self.type.size or 0)


@dataclass(frozen=True)
class ObjectDictionary:
    """The entries of one node (its ``$NODEID`` resolved), by (index, subindex)."""

    node_id: int
    entries: dict[tuple[int, int], Entry]

    def entry(self, index: int, subindex: int = 0) -> Entry | None:
        return self.entries.get((index, subindex))

    def has_object(self, index: int) -> bool:
        return any(key[0] == index for key in self.entries)


def _number(text: str, node_id: int, where: str) -> int:
    text = text.strip()
    match = re.fullmatch(r"\$NODEID\s*\+\s*(\S+)|(\S+)\s*\+\s*\$NODEID", text, flags=re.IGNORECASE)
    try:
        if match:
            return node_id + int(match.group(1) or match.group(2), 0)
        return int(text, 0)
    except ValueError:
        raise EdsError(f"{where}: {text!r} is not a number") from None


def load_eds(node_id: int, source: str | Path | None = None) -> ObjectDictionary:
    """The dictionary of node ``node_id`` from an EDS file (default: the emulated drive's)."""
    if not 1 <= node_id <= 127:
        raise EdsError(f"node ID {node_id} must be 1..127")
    if source is None:
        text = resources.files(__package__).joinpath(DRIVE_EDS).read_text(encoding="utf-8")
        name = DRIVE_EDS
    else:
        text = Path(source).read_text(encoding="utf-8")
        name = str(source)
    parser = configparser.RawConfigParser(inline_comment_prefixes=(";",), comment_prefixes=(";", "#"))
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    try:
        parser.read_string(text, source=name)
    except configparser.Error as err:
        raise EdsError(f"{name}: {err}") from None
    entries: dict[tuple[int, int], Entry] = {}
    for section in parser.sections():
        match = re.fullmatch(r"([0-9A-Fa-f]{4})(?:sub([0-9A-Fa-f]+))?", section)
        if not match:
            continue
        values = parser[section]
        where = f"{name} [{section}]"
        object_type = _number(values.get("ObjectType", "0x7"), node_id, f"{where} ObjectType")
        if object_type != 0x7:  # a record or array: its sub-sections hold the values
            continue
        index = int(match.group(1), 16)
        subindex = int(match.group(2), 16) if match.group(2) else 0
        for key in ("ParameterName", "DataType", "AccessType"):
            if key not in values:
                raise EdsError(f"{where}: missing {key}")
        code = _number(values["DataType"], node_id, f"{where} DataType")
        if code not in _TYPES:
            raise EdsError(f"{where}: DataType 0x{code:04X} is not one this code knows "
                           f"({', '.join(f'0x{c:04X} {n}' for c, (n, _) in _TYPES.items())})")
        kind = DataType(code, *_TYPES[code])
        access = values["AccessType"].strip().lower()
        if access not in _ACCESS:
            raise EdsError(f"{where}: AccessType {access!r} must be one of {', '.join(sorted(_ACCESS))}")
        raw = values.get("DefaultValue", "0" if kind.fmt else "")
        default: int | float | str
        if not kind.fmt:
            default = raw
        elif kind.fmt[-1] == "f":
            default = float(raw)
        else:
            default = _number(raw, node_id, f"{where} DefaultValue") if raw.strip() else 0
            bounds = kind.bounds
            if bounds is not None and not bounds[0] <= default <= bounds[1]:
                raise EdsError(f"{where}: DefaultValue {default} does not fit {kind.name}")
        low = _number(values["LowLimit"], node_id, f"{where} LowLimit") if "LowLimit" in values else None
        high = _number(values["HighLimit"], node_id, f"{where} HighLimit") if "HighLimit" in values else None
        mappable = _number(values.get("PDOMapping", "0"), node_id, f"{where} PDOMapping") != 0
        entries[(index, subindex)] = Entry(index, subindex, values["ParameterName"], kind, access, default,
                                           mappable, low, high)
    return ObjectDictionary(node_id, entries)
