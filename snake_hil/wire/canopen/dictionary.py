"""A CANopen object dictionary read from an EDS file (CiA 306): entries by (index, subindex), with
their data type, access, default (``$NODEID`` resolved), limits and PDO mappability, and the codec
of their values on the wire (little-endian, CiA 301 basic types).

For the emulated drives' side, read with the canopen package's importer as the controller's
client reads it. Not modelled: DOMAIN objects, object links.
"""

from __future__ import annotations

import struct
import warnings
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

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

    def named(self, name: str) -> Entry:
        """The entry of that name (KeyError naming it if there is none)."""
        for entry in self.entries.values():
            if entry.name == name:
                return entry
        raise KeyError(f"no object named {name!r} in node {self.node_id}'s dictionary")


def load_eds(node_id: int, source: str | Path | None = None) -> ObjectDictionary:
    """The dictionary of node ``node_id`` from an EDS file (default: the emulated drive's).

    The file is read by the canopen package's own importer (:func:`canopen.objectdictionary.import_od`,
    the one the controller's client uses, ``$NODEID`` resolved there); this adds what the emulated
    drive needs and checks that canopen does not: every data type one of :data:`_TYPES`, every
    access type known, every default within its type."""
    from canopen.objectdictionary import ODVariable, import_od

    if not 1 <= node_id <= 127:
        raise EdsError(f"node ID {node_id} must be 1..127")
    path = str(resources.files(__package__).joinpath(DRIVE_EDS)) if source is None else str(source)
    name = DRIVE_EDS if source is None else str(source)
    try:
        with warnings.catch_warnings():  # canopen 2.4 logs an unknown data type with the deprecated Logger.warn
            warnings.simplefilter("ignore", DeprecationWarning)
            od = import_od(path, node_id)
    except Exception as err:  # canopen raises what its parser meets: configparser, KeyError, ValueError
        raise EdsError(f"{name}: {type(err).__name__}: {err}") from None
    variables: list[Any] = []
    for obj in od.values():
        variables.extend([obj] if isinstance(obj, ODVariable) else obj.values())
    entries: dict[tuple[int, int], Entry] = {}
    for variable in variables:
        index, subindex = variable.index, variable.subindex
        section = f"{index:04X}" + (f"sub{subindex:X}" if not isinstance(od.get(index), ODVariable) else "")
        where = f"{name} [{section}]"
        code = variable.data_type
        if code not in _TYPES:
            known_to_canopen = "" if code != 0x0F else " (DOMAIN: what canopen makes of a type it does not know)"
            raise EdsError(f"{where}: DataType 0x{code or 0:04X}{known_to_canopen} is not one this code knows "
                           f"({', '.join(f'0x{c:04X} {n}' for c, (n, _) in _TYPES.items())})")
        kind = DataType(code, *_TYPES[code])
        access = str(variable.access_type).strip().lower()
        if access not in _ACCESS:
            raise EdsError(f"{where}: AccessType {access!r} must be one of {', '.join(sorted(_ACCESS))}")
        default: int | float | str
        raw = variable.default
        if not kind.fmt:
            default = "" if raw is None else str(raw)
        elif kind.fmt[-1] == "f":
            default = float(raw or 0.0)
        else:
            default = int(raw or 0)
            bounds = kind.bounds
            if bounds is not None and not bounds[0] <= default <= bounds[1]:
                raise EdsError(f"{where}: DefaultValue {default} does not fit {kind.name}")
        entries[(index, subindex)] = Entry(index, subindex, variable.name, kind, access, default,
                                           bool(variable.pdo_mappable), variable.min, variable.max)
    return ObjectDictionary(node_id, entries)
