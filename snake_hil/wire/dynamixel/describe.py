"""The one describer of Dynamixel packets (pure): what an instruction asks, in two views -- its fields
as the instruction lays them out (:func:`describe`: the ``trace`` command and the run's recording)
and one line for people (:func:`describe_request`: the conformance reports) -- from one reading of
its parameters (:func:`parse_request`: the IDs a request asks and the register span each answer
carries, which the replay compares answers by).

With each servo's model, addresses get their register names. Not decoded: the meaning of a status
packet's parameters (which register they are depends on the request), Protocol 1.0's bulk read in
the field view.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from snake_hil.wire.dynamixel.control_table import MX64_P1, MX64_P2, ModelSpec
from snake_hil.wire.dynamixel.protocol import BROADCAST_ID, BadPacket, Instruction, Packet

__all__ = ["Request", "describe", "describe_request", "id_ranges", "parse_request", "register_name", "request_line",
           "writes_of"]


def id_ranges(ids: Iterable[int]) -> str:
    """"1-3, 5" for [1, 2, 3, 5]."""
    runs: list[list[int]] = []
    for value in sorted(set(ids)):
        if runs and value == runs[-1][1] + 1:
            runs[-1][1] = value
        else:
            runs.append([value, value])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


#: a bulk instruction's entry for one servo: ID, address, length
_BULK_ENTRY = struct.Struct("<BHH").unpack_from


def _value(data: bytes) -> int | str:
    return int.from_bytes(data, "little") if len(data) in (1, 2, 4) else data.hex(" ")


def register_name(models: Mapping[int, ModelSpec] | None, servo_id: int, address: int) -> str | None:
    """The name of the register that starts at ``address`` on the servo ``servo_id`` (its model
    from ``models``, ID -> model); None for an unknown servo or an address inside a register."""
    spec = None if models is None else models.get(servo_id)
    register = None if spec is None else spec.at(address)
    return register.name if register is not None and register.address == address else None


def describe(packet: Packet | BadPacket, direction: str = "tx",
             models: Mapping[int, ModelSpec] | None = None) -> tuple[str, dict[str, Any]]:
    """(kind, fields) of a decoded packet. Protocol 1.0 frames a status like an instruction (its
    error byte where the instruction would be): the direction tells them apart. With ``models``
    (servo ID -> model) an instruction's address also gets its ``register`` name: the addressed
    servo's, a sync instruction's by its first servo, a bulk one's per servo."""
    if isinstance(packet, BadPacket):
        return "BAD", {"reason": packet.reason}
    params = packet.params
    if packet.error is not None or (packet.protocol == 1 and direction == "rx"):
        error = packet.error if packet.error is not None else packet.instruction or 0
        return "STATUS", {"error": error, **({"params": params.hex(" ")} if params else {})}
    try:
        name = Instruction(packet.instruction).name if packet.instruction is not None else "?"
    except ValueError:
        return f"0x{packet.instruction:02X}", {"params": params.hex(" ")} if params else {}
    wide = packet.protocol == 2  # 2.0: 2-byte addresses and lengths
    step = 2 if wide else 1

    def number(at: int) -> int:
        return int.from_bytes(params[at:at + step], "little")

    fields: dict[str, Any] = {}

    def named(servo_id: int, address: int) -> dict[str, Any]:
        register = register_name(models, servo_id, address)
        return {"address": address} if register is None else {"address": address, "register": register}

    if name in ("READ", "WRITE", "REG_WRITE") and len(params) >= step:
        fields.update(named(packet.id, number(0)))
        if name == "READ" and len(params) >= 2 * step:
            fields["length"] = number(step)
        elif name != "READ":
            fields["value"] = _value(params[step:])
    elif name in ("SYNC_READ", "FAST_SYNC_READ") and len(params) >= 2 * step:
        ids = list(params[2 * step:])
        fields.update(named(ids[0] if ids else packet.id, number(0)), length=number(step), ids=ids)
    elif name == "SYNC_WRITE" and len(params) >= 2 * step:
        address, length = number(0), number(step)
        values: dict[str, Any] = {}
        body = params[2 * step:]
        for at in range(0, len(body) - length, length + 1) if length else ():
            values[str(body[at])] = _value(body[at + 1:at + 1 + length])
        fields.update(named(body[0] if body else packet.id, address), length=length, values=values)
    elif name in ("BULK_WRITE", "BULK_READ", "FAST_BULK_READ") and wide:  # per servo: ID, address, length[, data]
        servos: dict[str, Any] = {}
        at, end = 0, len(params)
        writes = name == "BULK_WRITE"
        while at + 5 <= end:
            servo_id, address, length = _BULK_ENTRY(params, at)
            at += 5
            if writes:
                servos[str(servo_id)] = {**named(servo_id, address), "value": _value(params[at:at + length])}
                at += length
            else:
                servos[str(servo_id)] = {**named(servo_id, address), "length": length}
        fields["servos"] = servos
    elif params:
        fields["params"] = params.hex(" ")
    return name, fields


@dataclass(frozen=True)
class Request:
    """A recorded instruction and what its status packets hold."""

    t: float
    raw: bytes
    packet: Packet
    #: the IDs whose status it asks for, in order (None: any, a broadcast PING)
    asked: list[int] | None
    #: ID -> (address, length) of the data its status carries (READ, SYNC_READ, BULK_READ)
    spans: dict[int, tuple[int, int]]
    #: its values are not compared (FAST_SYNC_READ / FAST_BULK_READ: one status for all)
    opaque: bool = False

    @property
    def name(self) -> str:
        try:
            return Instruction(self.packet.instruction or 0).name
        except ValueError:
            return f"instruction 0x{self.packet.instruction or 0:02X}"


def _number(params: bytes, at: int, step: int) -> int:
    return int.from_bytes(params[at:at + step], "little")


def parse_request(t: float, packet: Packet) -> Request:
    params, wide = packet.params, packet.protocol == 2
    step = 2 if wide else 1
    code = packet.instruction
    if packet.id == BROADCAST_ID:
        if code == Instruction.PING:
            return Request(t, packet.raw, packet, None, {})
        if code == Instruction.SYNC_READ and wide and len(params) >= 4:
            span = (_number(params, 0, 2), _number(params, 2, 2))
            ids = list(params[4:])
            return Request(t, packet.raw, packet, ids, dict.fromkeys(ids, span))
        if code == Instruction.BULK_READ:
            spans: dict[int, tuple[int, int]] = {}
            ids = []
            if wide:  # ID, address (2), length (2) per servo
                for at in range(0, len(params) - 4, 5):
                    ids.append(params[at])
                    spans[params[at]] = (_number(params, at + 1, 2), _number(params, at + 3, 2))
            else:  # 0x00, then length, ID, address per servo
                for at in range(1, len(params) - 2, 3):
                    ids.append(params[at + 1])
                    spans[params[at + 1]] = (params[at + 2], params[at])
            return Request(t, packet.raw, packet, ids, spans)
        if code in (Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ) and wide:
            return Request(t, packet.raw, packet, [BROADCAST_ID], {}, opaque=True)
        return Request(t, packet.raw, packet, [], {})  # a broadcast write or action: no status
    if code == Instruction.READ and len(params) >= 2 * step:
        return Request(t, packet.raw, packet, [packet.id],
                        {packet.id: (_number(params, 0, step), _number(params, step, step))})
    return Request(t, packet.raw, packet, [packet.id], {})


def _span_name(spec: ModelSpec, address: int, length: int) -> str:
    """"Present Position (132, 4 bytes)", "Goal PWM .. Goal Position (100, 20 bytes)", "address 300, 2 bytes"."""
    first, last = spec.at(address), spec.at(address + length - 1) if length else None
    size = f"{length} byte{'s' if length != 1 else ''}"
    if first is None or last is None or first.address != address or last.end != address + length:
        return f"address {address}, {size}"
    names = first.name if first is last else f"{first.name} .. {last.name}"
    return f"{names} ({address}, {size})"


def describe_request(packet: Packet, models: Mapping[int, ModelSpec] | None = None) -> str:
    """A request for people: "SYNC_READ Present Position (132, 4 bytes) of IDs 1-10",
    "WRITE Torque Enable (64) = 1 to ID 3", "PING ID 3". ``models``: ID -> model (register names;
    default the MX-64 of the packet's protocol)."""
    try:
        request = parse_request(0.0, packet)
        return request_line(request, models or {})
    except Exception:  # a request this code cannot take apart is still shown
        return f"instruction 0x{packet.instruction or 0:02X} to ID {packet.id}"


def request_line(request: Request, models: Mapping[int, ModelSpec]) -> str:
    """The one line of :func:`describe_request` for a request already parsed."""
    packet, name = request.packet, request.name
    default = MX64_P2 if packet.protocol == 2 else MX64_P1
    params, step = packet.params, 2 if packet.protocol == 2 else 1
    target = "all IDs (broadcast)" if packet.id == BROADCAST_ID else f"ID {packet.id}"
    if name == "PING":
        return f"PING {target}"
    if request.spans:
        ids = request.asked or []
        spec = models.get(ids[0], default) if ids else default
        distinct = set(request.spans.values())
        if len(distinct) == 1:
            address, length = next(iter(distinct))
            whom = f"ID {ids[0]}" if len(ids) == 1 and packet.id != BROADCAST_ID else f"IDs {id_ranges(ids)}"
            return f"{name} {_span_name(spec, address, length)} of {whom}"
        parts = [f"ID {i}: {_span_name(models.get(i, default), *request.spans[i])}" for i in ids]
        return f"{name} " + "; ".join(parts)
    if request.opaque:
        return f"{name} of IDs {id_ranges(packet.params[4:] if name == 'FAST_SYNC_READ' else packet.params[::5])}"
    if name in ("WRITE", "REG_WRITE") and len(params) > step:
        address, data = _number(params, 0, step), params[step:]
        spec = models.get(packet.id, default)
        reg = spec.at(address)
        label = f"{reg.name} ({address})" if reg is not None and reg.address == address else f"address {address}"
        value = int.from_bytes(data, "little") if len(data) in (1, 2, 4) else data.hex(" ")
        return f"{name} {label} = {value} to {target}"
    if name in ("SYNC_WRITE", "BULK_WRITE"):
        return _describe_write(packet, name, models, default)
    return f"{name} {target}"


def _describe_write(packet: Packet, name: str, models: Mapping[int, ModelSpec], default: ModelSpec) -> str:
    writes = writes_of(packet)
    if not writes:
        return f"{name} (empty)"
    ids = [servo_id for servo_id, _, _ in writes]
    spans = {(address, len(data)) for _, address, data in writes}
    if len(spans) == 1:
        address, length = next(iter(spans))
        return f"{name} {_span_name(models.get(ids[0], default), address, length)} to IDs {id_ranges(ids)}"
    return f"{name} to IDs {id_ranges(ids)}"


def writes_of(packet: Packet) -> list[tuple[int, int, bytes]]:
    """(ID, address, data) of every servo a write instruction writes (broadcast WRITE: ID 0xFE)."""
    params, wide = packet.params, packet.protocol == 2
    step = 2 if wide else 1
    code = packet.instruction
    out: list[tuple[int, int, bytes]] = []
    if code in (Instruction.WRITE, Instruction.REG_WRITE) and len(params) > step:
        out.append((packet.id, _number(params, 0, step), params[step:]))
    elif code == Instruction.SYNC_WRITE and len(params) >= 2 * step:
        address, length = _number(params, 0, step), _number(params, step, step)
        body = params[2 * step:]
        for at in range(0, len(body) - length, length + 1) if length else ():
            out.append((body[at], address, body[at + 1:at + 1 + length]))
    elif code == Instruction.BULK_WRITE and wide:
        at = 0
        while at + 5 <= len(params):
            servo_id, address, length = params[at], _number(params, at + 1, 2), _number(params, at + 3, 2)
            out.append((servo_id, address, params[at + 5:at + 5 + length]))
            at += 5 + length
    return out
