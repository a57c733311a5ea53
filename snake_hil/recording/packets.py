"""What a Dynamixel packet says, for people: a recorded byte stream as decoded packets. Pure.

The bytes of each direction (``tx``: the controller's instructions, ``rx``: the servos' status
packets) go through the protocol's streaming decoder (:class:`~snake_hil.wire.dynamixel.protocol.Decoder`)
and come out as records: time, direction, ID, instruction or status, and the parameters read as
the instruction lays them out (address, length, the IDs of a sync read, each servo's value of a
sync write, each servo's address and value of a bulk write; 1-, 2- and 4-byte values as
little-endian integers), and given each servo's model the names of the registers the addresses
start: :func:`snake_hil.wire.dynamixel.describe.describe`, the one packet describer (the
conformance reports use its one-line view).
"""

from __future__ import annotations

import functools
import json
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from snake_hil.wire.dynamixel.control_table import ModelSpec
from snake_hil.wire.dynamixel.describe import describe, register_name
from snake_hil.wire.dynamixel.protocol import (
    HEADER1,
    HEADER2,
    MAX_LENGTH2,
    BadPacket,
    Decoder,
    Instruction,
    Packet,
    crc16,
    decode_frame1,
    decode_frame2,
)

__all__ = ["PacketRecord", "PacketStream", "whole_packets"]

#: decoded packets kept by their bytes (a chain repeats its requests and many of its answers
#: tick after tick); the memory is emptied when full
FRAGMENT_CACHE = 4096


@dataclass(frozen=True)
class PacketRecord:
    """One packet as it crossed the port."""

    t: float
    direction: str  # "tx" (instruction) or "rx" (status)
    protocol: int
    id: int
    kind: str  # the instruction's name, "STATUS", or "BAD" (checksum or framing)
    raw: bytes
    fields: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"t": round(self.t, 6), "direction": self.direction, "protocol": self.protocol, "id": self.id,
                "kind": self.kind, "bytes": self.raw.hex(" "), **self.fields}

    def line(self) -> str:
        """One line, as a bus sniffer prints it."""
        shown = " ".join(f"{key}={value}" for key, value in self.fields.items())
        return f"{self.t:10.6f} {self.direction} id {self.id:>3} {self.kind:<13} {shown}".rstrip()


def whole_packets(protocol: int, data: bytes) -> list[bytes] | None:
    """``data`` cut into packets by their headers' lengths, if it is whole packets and nothing
    else (what the SDK writes, and what a chain answers a request with); None otherwise, and for
    any header the streaming decoder would skip. The checksums are not checked here."""
    frames = []
    at, end = 0, len(data)
    while at < end:
        if protocol == 2:
            if not data.startswith(HEADER2, at) or at + 7 > end:
                return None
            length = data[at + 5] | (data[at + 6] << 8)
            if not 3 <= length <= MAX_LENGTH2:
                return None
            total = 7 + length
        else:
            if not data.startswith(HEADER1, at) or at + 4 > end or data[at + 2] == 0xFF or data[at + 3] < 2:
                return None
            total = 4 + data[at + 3]
        if at + total > end:
            return None
        frames.append(data[at:at + total])
        at += total
    return frames


class PacketStream:
    """Bytes of both directions in, packet records out (one decoder per direction)."""

    def __init__(self, protocol: int = 2, models: Mapping[int, ModelSpec] | None = None) -> None:
        """``models``: servo ID -> model, for the register names (:func:`describe`)."""
        self._decoders = {"tx": Decoder(protocol), "rx": Decoder(protocol)}
        self.protocol = protocol
        self.models = models
        self._bulk_texts: dict[tuple[int, ...], str] = {}  # the goals' text layout by their IDs and addresses
        self._fragments: dict[str, dict[bytes, str]] = {"tx": {}, "rx": {}}

    def _decoded(self, direction: str, data: bytes) -> list[tuple[Packet | BadPacket, str, dict[str, Any]]]:
        decoder = self._decoders.get(direction)
        if decoder is None:
            raise ValueError(f"direction must be 'tx' or 'rx', got {direction!r}")
        return [(packet, *describe(packet, direction, self.models)) for packet in decoder.feed(data)]

    def feed(self, t: float, direction: str, data: bytes) -> list[PacketRecord]:
        return [PacketRecord(t, direction, packet.protocol, packet.id, kind, packet.raw, fields)
                for packet, kind, fields in self._decoded(direction, data)]

    def feed_dicts(self, t: float, direction: str, data: bytes) -> list[dict[str, Any]]:
        """:meth:`feed`, each packet as :meth:`PacketRecord.as_dict` gives it (without the records:
        the recording's path, once per tick)."""
        stamp = round(t, 6)
        return [{"t": stamp, "direction": direction, "protocol": packet.protocol, "id": packet.id, "kind": kind,
                 "bytes": packet.raw.hex(" "), **fields} for packet, kind, fields in self._decoded(direction, data)]

    def json_objects(self, direction: str, data: bytes) -> list[str]:
        """:meth:`feed_dicts` without the time, each packet as its JSON object's text: what the
        recording writes, once per tick. A packet already seen is not decoded again (its bytes
        find its text); bytes that are not whole, good packets take the streaming decoder."""
        cache = self._fragments.get(direction)
        if cache is None:
            raise ValueError(f"direction must be 'tx' or 'rx', got {direction!r}")
        frames = None if self._decoders[direction].pending() else whole_packets(self.protocol, data)
        if frames is not None:
            texts = []
            for frame in frames:
                text = cache.get(frame)
                if text is None:
                    text = self._fresh(direction, frame)
                    if text is None:
                        break
                    if len(cache) >= FRAGMENT_CACHE:
                        cache.clear()
                    cache[frame] = text
                texts.append(text)
            else:
                return texts
        return [self._text(direction, packet, kind, fields) for packet, kind, fields in self._decoded(direction, data)]

    def _fresh(self, direction: str, frame: bytes) -> str | None:
        """The text of one whole packet, or None if it is not a good one (a checksum, a framing).
        The two packets a control tick is made of are read in place (a status; a bulk write of
        4-byte values: the goals), the others through :func:`describe`; the texts are the same."""
        if self.protocol == 2 and b"\xff\xff\xfd" not in frame[7:-2]:  # not stuffed: the bytes are the body
            if crc16(frame[:-2]) != frame[-2] | (frame[-1] << 8):
                return None
            code = frame[7]
            if direction == "rx" and code == Instruction.STATUS and len(frame) >= 11:
                params = frame[9:-2]
                return _status_text("rx", 2, frame[4], frame, frame[8], params.hex(" ") if params else None)
            if direction == "tx" and code == Instruction.BULK_WRITE:
                count, rest = divmod(len(frame) - 10, 9)  # per servo: ID, address, length 4, a 4-byte value
                # (each ID once: describe keeps the last value of an ID named twice)
                if count and not rest:
                    entries = _uniform_bulk_write(count)(frame, 8)
                    if all(length == 4 for length in entries[2::4]) and len(set(entries[0::4])) == count:
                        return (f'{{"direction":"tx","protocol":2,"id":{frame[4]},"kind":"BULK_WRITE",'
                                f'"bytes":"{frame.hex(" ")}","servos":{{{self._bulk_text(entries) % entries}}}}}')
        packet = decode_frame2(frame) if self.protocol == 2 else decode_frame1(frame)
        if isinstance(packet, BadPacket):
            return None
        return self._text(direction, packet, *describe(packet, direction, self.models))

    def _bulk_text(self, entries: tuple[int, ...]) -> str:
        """The format of a bulk write's ``servos`` for its IDs and addresses (each entry's length
        consumed but not written), with the register names (:func:`describe`'s text)."""
        key = entries[0::4] + entries[1::4]
        text = self._bulk_texts.get(key)
        if text is None:
            parts = []
            for servo_id, address in zip(entries[0::4], entries[1::4], strict=True):
                register = register_name(self.models, servo_id, address)
                shown = "" if register is None else ',"register":' + json.dumps(register)
                parts.append('"%d":{"address":%d' + shown.replace("%", "%%") + '%.0s,"value":%d}')
            text = ",".join(parts)
            if len(self._bulk_texts) < FRAGMENT_CACHE:
                self._bulk_texts[key] = text
        return text

    @staticmethod
    def _text(direction: str, packet: Packet | BadPacket, kind: str, fields: dict[str, Any]) -> str:
        if kind == "STATUS" and "error" in fields:
            return _status_text(direction, packet.protocol, packet.id, packet.raw, fields["error"],
                                fields.get("params"))
        return json.dumps({"direction": direction, "protocol": packet.protocol, "id": packet.id, "kind": kind,
                           "bytes": packet.raw.hex(" "), **fields}, separators=(",", ":"))


def _status_text(direction: str, protocol: int, servo_id: int, raw: bytes, error: int, params: str | None) -> str:
    """A status packet's JSON text, written directly (ints and hex strings only): most of a run's packets."""
    return (f'{{"direction":"{direction}","protocol":{protocol},"id":{servo_id},"kind":"STATUS",'
            f'"bytes":"{raw.hex(" ")}","error":{error}' + (f',"params":"{params}"}}' if params is not None else "}"))


@functools.lru_cache(maxsize=64)
def _uniform_bulk_write(count: int) -> Any:
    """The unpack of ``count`` bulk-write entries of 4-byte values (ID, address, length, value each)."""
    return struct.Struct("<" + "BHHI" * count).unpack_from
