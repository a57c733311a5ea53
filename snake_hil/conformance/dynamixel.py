"""Replay a run's Dynamixel instruction packets to a chain and compare its status packets with the
recorded ones: a trace of the physical robot as a conformance test of the emulator, a trace of
the emulator as a regression test of a firmware update.

The packets are those of a run's ``run.mcap`` (:func:`snake_hil.recording.mcap_run.read_packets`).
Every recorded instruction (``tx``) is written, raw, to the port at its recorded time from the
first one, divided by ``speed`` (a lockstep run's packets of one tick share a time: they go back
to back, each as soon as the previous exchange is over). Its answer window lasts until the next
instruction is written: the replay reads until the status packets it expects are in (every ID the
request addresses, at least as many as the recording has) or, after the last byte received, the
SDK's packet timeout passes (an answer's wire time at the port's baud plus
:data:`ANSWER_MARGIN`); bytes that come later, before the next instruction, still count. The
bytes read go through the protocol's streaming decoder and are compared with the status packets
recorded after the same instruction:

- the same status packets, by ID in the recorded order: one recorded and not received is a
  *missing* answer (a silent servo), one received and not recorded an *extra* one;
- for each pair, the same error byte, the same parameter length and the same parameter values,
  except the bytes of registers whose values follow the physics or the clock
  (:data:`LIVE_REGISTERS`, by name in each model's control table: :data:`LIVE_BYTES`). Which
  registers a status covers comes from its request: the address and length of a READ or
  SYNC_READ, each servo's of a BULK_READ; a PING's status holds the model number and firmware
  (:data:`PING_FIELDS`). An Indirect Data byte counts as the register its Indirect Address points
  at, as the replayed writes set it;
- bytes that make no status packet (a bad CRC, noise, an incomplete packet, an instruction echoed
  back) are an *unreadable* answer.

What a run's recording can tell: its ``run.mcap`` starts with the controller's model check (the
chain client's PINGs, at t = 0: the port's bytes are kept from its opening), so a servo of another
model shows in the PINGs' answers; past them it answers the run's requests like the recorded one
as long as it places the registers the run touches where the recorded one did (every Protocol 2.0
model here does). A lockstep run stamps all of its set-up exchanges with t = 0: they go back to back
and the first ticks go out late by as long as they take (``max_lag``).

Not compared: the values of a FAST_SYNC_READ's or FAST_BULK_READ's single status (error byte
and length only); a request whose recorded answers were themselves unreadable (noted). Port
handling, for a URL: :func:`replay_run` opens it with :func:`snake_hil.ports.open_port` and always
closes it. Controller side: speaks only the wire (raw bytes through a port), no emulator code.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from snake_hil.clock import Clock
from snake_hil.conformance import ConformanceReport, Finding, id_ranges
from snake_hil.ports import PORT_FAILURES, PortError, open_port, port_name
from snake_hil.wire.dynamixel.control_table import MODELS, MX64_P1, MX64_P2, ModelSpec
from snake_hil.wire.dynamixel.describe import Request, describe_request, parse_request, request_line, writes_of
from snake_hil.wire.dynamixel.protocol import BROADCAST_ID, BadPacket, Decoder, Packet
from snake_hil.wire.wiring import BusWiring

__all__ = ["ANSWER_MARGIN", "LIVE_BYTES", "LIVE_REGISTERS", "PING_FIELDS", "Difference", "PacketReplayReport",
           "describe_request", "recorded_protocol", "replay_packets", "replay_run"]

#: registers whose values follow the physics or the clock, by name (every model, both protocols):
#: their bytes in a status packet are not compared
LIVE_REGISTERS = frozenset({
    "Present Position", "Present Velocity", "Present Speed", "Present Current", "Current", "Present Load",
    "Present PWM", "Present Temperature", "Present Input Voltage", "Present Voltage", "Moving", "Moving Status",
    "Realtime Tick", "Position Trajectory", "Velocity Trajectory",
})


def _live_bytes(spec: ModelSpec) -> frozenset[int]:
    return frozenset(a for reg in spec.registers if reg.name in LIVE_REGISTERS for a in range(reg.address, reg.end))


#: model number -> the addresses of its :data:`LIVE_REGISTERS`' bytes (derived once from the control tables)
LIVE_BYTES: dict[int, frozenset[int]] = {number: _live_bytes(spec) for number, spec in MODELS.items()}
#: what a Protocol 2.0 PING's status parameters hold, in order (each as long as the model's register)
PING_FIELDS = ("Model Number", "Firmware Version")
#: an answer's timeout beyond its own wire time, as the SDK's packet timeout: twice the USB serial
#: adapter's latency timer (16 ms) + 2 ms; it restarts with every status packet received
ANSWER_MARGIN = 0.034
#: allowance per status packet for the servo's Return Delay Time (at most 254 x 2 us) and processing [s]
STATUS_DELAY = 0.001
#: the longest wait in one step while nothing arrives on a port whose time runs by itself [s]
IDLE_STEP = 0.0005
#: lines() shows this many differences one by one
SHOWN_DIFFERENCES = 30
#: bytes asked of the port per read
_CHUNK = 4096


# --- the report ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Difference:
    """One status packet (or its absence) that differs from the recording."""

    t: float  # the request's recorded time [s from the first instruction]
    request: str  # the request, decoded (describe_request)
    servo_id: int | None  # the answering ID (None: unreadable bytes)
    kind: str  # "missing", "extra", "error", "length", "value", "unreadable"
    recorded: str
    got: str
    #: the registers whose values differ ("value" only)
    registers: tuple[str, ...] = ()

    def line(self) -> str:
        who = f"ID {self.servo_id}" if self.servo_id is not None else "bytes"
        what = {"missing": "missing answer", "extra": "extra answer", "error": "error byte",
                "length": "parameter length", "value": "values", "unreadable": "unreadable answer"}[self.kind]
        return f"{self.t:9.3f} {self.request}: {who} {what}: recorded {self.recorded}, got {self.got}"


@dataclass
class PacketReplayReport(ConformanceReport):
    """What a replay sent, what came back, and every difference from the recording."""

    requests: int = 0  # instruction packets sent
    recorded_answers: int = 0
    received_answers: int = 0  # status packets decoded
    answers_compared: int = 0  # recorded status packets matched with a received one and compared
    differences: list[Difference] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    duration: float = 0.0  # recorded time from the first instruction to the last [s]
    speed: float = 1.0
    #: the registers whose values were left out of the comparison (LIVE_REGISTERS met in answers)
    not_compared: list[str] = field(default_factory=list)
    #: how late an instruction went out at worst, on the replay's schedule [s]
    max_lag: float = 0.0
    port: str = ""

    def findings(self) -> list[Finding]:
        return [Finding(d.t, d.kind, d.servo_id, d.line()) for d in self.differences]

    def lines(self, limit: int = SHOWN_DIFFERENCES) -> list[str]:
        """A short human report: what was sent, the verdict, the first ``limit`` differences."""
        where = f" to {self.port}" if self.port else ""
        out = [f"sent {self.requests} instruction packets{where} ({self.duration:.3f} s recorded, at {self.speed:g}x; "
               f"at worst {1e3 * self.max_lag:.1f} ms behind schedule)",
               f"status packets: {self.recorded_answers} recorded, {self.received_answers} received, "
               f"{self.answers_compared} compared"
               + (f" (values not compared, they follow the physics or the clock: {', '.join(self.not_compared)})"
                  if self.not_compared else "")]
        out.extend(f"note: {note}" for note in self.notes)
        if self.conformant:
            out.append("conformant: every status packet matches the recording")
            return out
        kinds = ", ".join(f"{count} {kind}" for kind, count in self.counts().items())
        ids: dict[int, int] = {}
        for difference in self.differences:
            if difference.servo_id is not None:
                ids[difference.servo_id] = ids.get(difference.servo_id, 0) + 1
        by_id = ", ".join(f"ID {i}: {count}" for i, count in sorted(ids.items()))
        out.append(f"NOT conformant: {len(self.differences)} difference(s) ({kinds})" + (f"; {by_id}" if by_id else ""))
        shown = _grouped(self.differences)
        out.extend(f"  {line}" for line in shown[:limit])
        if len(shown) > limit:
            out.append(f"  ... and {len(shown) - limit} more line(s)")
        return out


def _grouped(differences: list[Difference]) -> list[str]:
    """One line per difference; the missing (extra) answers of one request on one line."""
    lines: list[str] = []
    at = 0
    while at < len(differences):
        first = differences[at]
        end = at + 1
        if first.kind in ("missing", "extra"):
            while (end < len(differences) and differences[end].kind == first.kind
                   and (differences[end].t, differences[end].request) == (first.t, first.request)):
                end += 1
        if end - at == 1:
            lines.append(first.line())
        else:
            ids = [d.servo_id for d in differences[at:end] if d.servo_id is not None]
            what = "missing answers (recorded, not received)" if first.kind == "missing" else \
                "extra answers (received, not recorded)"
            lines.append(f"{first.t:9.3f} {first.request}: IDs {id_ranges(ids)} {what}")
        at = end
    return lines


# --- what a status holds ---------------------------------------------------------------------------

class _Written:
    """The bytes the replayed instructions wrote, by ID (for what an Indirect Address points at)."""

    def __init__(self) -> None:
        self.memory: dict[int, dict[int, int]] = {}

    def apply(self, packet: Packet) -> None:
        for servo_id, address, data in writes_of(packet):
            targets = list(self.memory) if servo_id == BROADCAST_ID else [servo_id]
            for target in targets:
                image = self.memory.setdefault(target, {})
                for k, byte in enumerate(data):
                    image[address + k] = byte

    def word(self, servo_id: int, address: int, default: int) -> int:
        image = self.memory.get(servo_id, {})
        low, high = image.get(address), image.get(address + 1)
        return (default & 0xFF if low is None else low) | ((default >> 8 & 0xFF if high is None else high) << 8)


#: one compared piece of a status's parameters: name, offset, size, not compared, signed
_Field = tuple[str, int, int, bool, bool]


def _fields(spec: ModelSpec, written: _Written, servo_id: int, address: int, length: int) -> list[_Field]:
    """The registers the bytes [address, address + length) of ``servo_id`` hold, as fields of its status."""
    live = LIVE_BYTES.get(spec.model_number, frozenset())
    out: list[_Field] = []
    at = address
    while at < address + length:
        reg = spec.at(at)
        if reg is None:
            out.append((f"address {at}", at - address, 1, False, False))
            at += 1
            continue
        end = min(reg.end, address + length)
        whole = reg.address == at and end == reg.end
        name = reg.name if whole else f"{reg.name} (bytes {at - reg.address}..{end - reg.address - 1})"
        pointer = spec.indirect_data.get(at)
        if pointer is not None:  # Indirect Data: the byte its Indirect Address points at
            pointer_reg = spec.at(pointer)
            target = written.word(servo_id, pointer, pointer_reg.default if pointer_reg is not None else at)
            target_reg = spec.at(target)
            shown = target_reg.name if target_reg is not None else f"address {target}"
            out.append((f"{name} (-> {shown})", at - address, end - at, target in live, False))
        else:
            out.append((name, at - address, end - at, reg.name in LIVE_REGISTERS, reg.signed and whole))
        at = end
    return out


def _ping_fields(spec: ModelSpec) -> list[_Field]:
    out: list[_Field] = []
    offset = 0
    for name in PING_FIELDS:
        size = spec.register(name).size if spec.has(name) else (2 if name == "Model Number" else 1)
        out.append((name, offset, size, False, False))
        offset += size
    return out


def _status_error(packet: Packet) -> int:
    """A status packet's error byte (Protocol 1.0 keeps it where an instruction would be)."""
    code = packet.error if packet.protocol == 2 else packet.instruction
    return (code or 0) & 0xFF


def _is_status(packet: Packet) -> bool:
    return packet.error is not None if packet.protocol == 2 else True


# --- one exchange -----------------------------------------------------------------------------------

class _Exchange:
    """One request in flight: the bytes read since it was written."""

    def __init__(self, request: Request, recorded: list[Packet], recorded_bad: int, protocol: int,
                 sent_at: float) -> None:
        self.request = request
        self.recorded = recorded
        self.recorded_bad = recorded_bad
        self.decoder = Decoder(protocol)
        self.statuses: list[Packet] = []
        self.bad: list[BadPacket] = []
        self.echoes: list[Packet] = []
        self.received = 0  # bytes read
        self.last = sent_at  # when the last status packet completed (the timeout restarts)

    def feed(self, data: bytes, now: float) -> None:
        self.received += len(data)
        for item in self.decoder.feed(data):
            if isinstance(item, BadPacket):
                self.bad.append(item)
            elif _is_status(item):
                self.statuses.append(item)
                self.last = now
            else:
                self.echoes.append(item)

    @property
    def wanted(self) -> int | None:
        """How many status packets end the wait (None: wait for the timeout, a broadcast PING)."""
        if self.request.asked is None:
            return None
        return max(len(self.request.asked), len(self.recorded))

    def complete(self) -> bool:
        wanted = self.wanted
        return wanted is not None and len(self.statuses) >= wanted


class _Replay:
    def __init__(self, port: Any, clock: Clock | None, models: Mapping[int, ModelSpec], protocol: int,
                 byte_time: float, margin: float, report: PacketReplayReport) -> None:
        self.port = port
        self.clock = clock
        self.models = models
        self.default = MX64_P2 if protocol == 2 else MX64_P1
        self.protocol = protocol
        self.byte_time = byte_time
        self.margin = margin
        self.report = report
        self.written = _Written()
        self.name = port_name(port)
        self.early = 0  # bytes that arrived before the first instruction

    # --- time and the port -------------------------------------------------------------------
    def now(self) -> float:
        if self.clock is not None:
            return self.clock.now()
        return float(self.port.getCurrentTime()) / 1000.0

    def _idle(self, until: float, before: float) -> None:
        """Nothing arrived: let time pass (a port on a virtual clock moved it while reading)."""
        now = self.now()
        if now - before >= 1e-5 or now >= until:
            return
        advance = getattr(self.clock, "advance_to", None)
        if callable(advance):  # a virtual clock that only moves when told to
            advance(min(until, now + IDLE_STEP))
        else:
            time.sleep(max(0.0, min(until - now, IDLE_STEP)))

    def _read(self, exchange: _Exchange | None, until: float) -> None:
        before = self.now()
        try:
            data = self.port.readPort(_CHUNK)
        except PORT_FAILURES as err:
            raise PortError(f"port {self.name} failed while reading: {err}") from None
        if data:
            self._take(exchange, bytes(data))
        else:
            self._idle(until, before)

    def _take(self, exchange: _Exchange | None, data: bytes) -> None:
        if exchange is None:
            self.early += len(data)
        else:
            exchange.feed(data, self.now())

    def _drain(self, exchange: _Exchange | None) -> None:
        """What already arrived, without waiting."""
        try:
            for _ in range(64):
                available = int(self.port.getBytesAvailable() or 0)
                if available <= 0:
                    return
                data = self.port.readPort(available)
                if not data:
                    return
                self._take(exchange, bytes(data))
        except PORT_FAILURES as err:
            raise PortError(f"port {self.name} failed while reading: {err}") from None

    def wait_until(self, exchange: _Exchange | None, target: float) -> None:
        """Until ``target`` on the replay's time, reading what comes for ``exchange``."""
        while self.now() < target:
            self._read(exchange, target)

    def timeout(self, exchange: _Exchange) -> float:
        """The wait for the next status packet after the last one (or after the request)."""
        request = exchange.request
        header = 11 if self.protocol == 2 else 6
        sizes = [len(p.raw) for p in exchange.recorded]
        sizes += [header + length for _, length in request.spans.values()]
        return self.byte_time * max([*sizes, header + 3]) + STATUS_DELAY + self.margin

    def collect(self, exchange: _Exchange) -> None:
        """Read until the answers it waits for are in, or the timeout passes."""
        wait = self.timeout(exchange)
        while not exchange.complete():
            deadline = exchange.last + wait
            if self.now() >= deadline:
                return
            self._read(exchange, deadline)

    def send(self, request: Request) -> float:
        try:
            written = self.port.writePort(request.raw)
        except PORT_FAILURES as err:
            raise PortError(f"port {self.name} failed while writing: {err}") from None
        if written != len(request.raw):
            self.report.notes.append(f"t = {request.t:.3f}: the port took {written} of {len(request.raw)} bytes")
        self.written.apply(request.packet)
        # the SDK's timeout starts when the request has left: its own wire time counts
        return self.now() + self.byte_time * len(request.raw)

    # --- comparing ---------------------------------------------------------------------------
    def finish(self, exchange: _Exchange) -> None:
        self._drain(exchange)
        report, request = self.report, exchange.request
        report.received_answers += len(exchange.statuses)
        report.recorded_answers += len(exchange.recorded)
        text = request_line(request, self.models)
        t = request.t
        unreadable = [f"{len(b.raw)} bytes ({b.reason}, ID byte {b.id})" for b in exchange.bad]
        unreadable += [f"an instruction packet ({request_line(parse_request(t, echo), self.models)})"
                       for echo in exchange.echoes]
        # what no packet accounts for, counted here from what was received
        good = sum(len(p.raw) for p in exchange.statuses + exchange.echoes)
        garbage = exchange.received - good - exchange.decoder.pending() - sum(len(b.raw) for b in exchange.bad)
        if garbage > 0:
            unreadable.append(f"{garbage} byte(s) of no packet")
        if exchange.decoder.pending():
            unreadable.append(f"an incomplete packet ({exchange.decoder.pending()} bytes)")
        if unreadable:
            report.differences.append(Difference(t, text, None, "unreadable", "none", "; ".join(unreadable)))
        if exchange.recorded_bad:
            report.notes.append(f"t = {t:.3f} {text}: {exchange.recorded_bad} recorded answer(s) unreadable in the "
                                "recording: its answers not compared")
            return
        for recorded, got in _align(exchange.recorded, exchange.statuses):
            if got is None:
                assert recorded is not None
                report.differences.append(Difference(t, text, recorded.id, "missing", _show(recorded), "nothing"))
            elif recorded is None:
                report.differences.append(Difference(t, text, got.id, "extra", "nothing", _show(got)))
            else:
                report.answers_compared += 1
                self._compare(t, text, request, recorded, got)

    def _compare(self, t: float, text: str, request: Request, recorded: Packet, got: Packet) -> None:
        differences = self.report.differences
        servo_id = recorded.id
        if _status_error(recorded) != _status_error(got):
            differences.append(Difference(t, text, servo_id, "error", f"0x{_status_error(recorded):02X}",
                                          f"0x{_status_error(got):02X}"))
        if len(recorded.params) != len(got.params):
            differences.append(Difference(t, text, servo_id, "length", f"{len(recorded.params)} ({_show(recorded)})",
                                          f"{len(got.params)} ({_show(got)})"))
            return
        if request.opaque:
            return
        spec = self.models.get(servo_id, self.default)
        span = request.spans.get(servo_id)
        if span is not None:
            fields = _fields(spec, self.written, servo_id, span[0], span[1])
        elif request.name == "PING" and self.protocol == 2:
            fields = _ping_fields(spec)
        else:
            fields = [("parameters", 0, len(recorded.params), False, False)]
        skipped = self.report.not_compared
        for name, _, _, live, _ in fields:
            if live and name not in skipped:
                skipped.append(name)
        if recorded.params == got.params:
            return
        names, was, now = [], [], []
        covered = 0
        for name, offset, size, live, signed in fields:
            covered = max(covered, offset + size)
            a, b = recorded.params[offset:offset + size], got.params[offset:offset + size]
            if live or a == b:
                continue
            names.append(name)
            was.append(f"{name} {_value(a, signed)}")
            now.append(f"{name} {_value(b, signed)}")
        if recorded.params[covered:] != got.params[covered:]:  # beyond what the request tells
            names.append("parameters")
            was.append(f"parameters {recorded.params[covered:].hex(' ')}")
            now.append(f"parameters {got.params[covered:].hex(' ')}")
        if names:
            differences.append(Difference(t, text, servo_id, "value", ", ".join(was), ", ".join(now), tuple(names)))


def _value(data: bytes, signed: bool) -> str:
    if len(data) in (1, 2, 4):
        return str(int.from_bytes(data, "little", signed=signed))
    return data.hex(" ")


def _show(packet: Packet) -> str:
    error = _status_error(packet)
    params = packet.params.hex(" ")
    return f"status error 0x{error:02X}" + (f" [{params}]" if params else "")


def _align(recorded: list[Packet], got: list[Packet]) -> list[tuple[Packet | None, Packet | None]]:
    """Pairs by ID in the recorded order: (recorded, None) missing, (None, received) extra."""
    pairs: list[tuple[Packet | None, Packet | None]] = []
    j = 0
    for packet in recorded:
        k = next((x for x in range(j, len(got)) if got[x].id == packet.id), None)
        if k is None:
            pairs.append((packet, None))
            continue
        pairs.extend((None, extra) for extra in got[j:k])
        pairs.append((packet, got[k]))
        j = k + 1
    pairs.extend((None, extra) for extra in got[j:])
    return pairs


# --- the recording -----------------------------------------------------------------------------------

def _decode_one(protocol: int, raw: bytes) -> Packet | None:
    items = Decoder(protocol).feed(raw)
    return items[0] if len(items) == 1 and isinstance(items[0], Packet) else None


def _exchanges(packets: Sequence[dict[str, Any]]) -> tuple[int, list[tuple[Request, list[Packet], int]], int]:
    """(protocol, [(request, its recorded status packets, how many of them were unreadable)],
    recorded status packets before the first instruction) of a recording (ValueError naming the
    packet if it is not one of read_packets')."""
    protocol: int | None = None
    out: list[tuple[Request, list[Packet], int]] = []
    before = 0
    for index, record in enumerate(packets):
        try:
            direction, raw = record["direction"], bytes.fromhex(record["bytes"])
            t = float(record["t"])
            packet_protocol = int(record.get("protocol", protocol or 2))
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise ValueError(f"packet {index + 1}: not a recorded Dynamixel packet "
                             f"({type(err).__name__}: {err})") from None
        if direction not in ("tx", "rx") or packet_protocol not in (1, 2) or not math.isfinite(t):
            raise ValueError(f"packet {index + 1}: not a recorded Dynamixel packet (direction {direction!r}, "
                             f"protocol {packet_protocol!r}, t {t!r})")
        if protocol is None:
            protocol = packet_protocol
        elif packet_protocol != protocol:
            raise ValueError(f"packet {index + 1}: Protocol {packet_protocol}.0 after Protocol {protocol}.0 packets")
        decoded = _decode_one(protocol, raw)
        if direction == "tx":
            if decoded is None or record.get("kind") == "BAD":
                raise ValueError(f"packet {index + 1}: a recorded instruction that does not decode ({record['bytes']})")
            out.append((parse_request(t, decoded), [], 0))
        elif not out:
            before += 1
        elif decoded is None or record.get("kind") == "BAD":
            request, answers, bad = out[-1]
            out[-1] = (request, answers, bad + 1)
        else:
            out[-1][1].append(decoded)
    return protocol or 2, out, before


def recorded_protocol(packets: Sequence[dict[str, Any]]) -> int | None:
    """The protocol of a recording's first packet (None: no packets, or none says)."""
    for record in packets:
        value = record.get("protocol") if isinstance(record, dict) else None
        if value in (1, 2):
            return int(value)
    return None


def _byte_time(port: Any, baud: int | None) -> float:
    if baud:
        return 10.0 / baud
    per_byte = getattr(port, "tx_time_per_byte", None)
    if isinstance(per_byte, int | float) and per_byte > 0:
        return float(per_byte) / 1000.0
    return 10.0 / 1_000_000


def replay_packets(packets: Sequence[dict[str, Any]], port: Any, speed: float = 1.0, clock: Clock | None = None, *,
                   models: Mapping[int, ModelSpec] | None = None, baud: int | None = None,
                   margin: float = ANSWER_MARGIN) -> PacketReplayReport:
    """Send the recorded instruction packets to an open ``port`` (a dynamixel_sdk PortHandler or
    alike) on their recorded schedule / ``speed`` and compare the status packets that come back
    with the recorded ones (see the module docstring).

    ``clock``: what the schedule and the timeouts run on (default: the port's own time, as the
    SDK's timeouts: the wall clock on a serial port, the virtual time of an in-process one; a
    virtual clock nothing else moves is advanced while waiting). ``models``: ID -> servo model,
    for register names and which bytes are live (default: the MX-64 of the recording's protocol).
    ``baud``: for the answers' wire time (default: the port's). Raises ValueError for a bad
    ``speed`` or packets that are not a recording's, PortError if the port fails."""
    if isinstance(speed, bool) or not isinstance(speed, int | float) or not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed {speed!r}: must be a finite number > 0")
    protocol, exchanges, before = _exchanges(packets)
    report = PacketReplayReport(speed=float(speed), port=port_name(port))
    if before:
        report.notes.append(f"{before} recorded status packet(s) before the first instruction: not compared")
    if not exchanges:
        return report
    replay = _Replay(port, clock, models or {}, protocol, _byte_time(port, baud), margin, report)
    t0 = exchanges[0][0].t
    report.duration = exchanges[-1][0].t - t0
    start = replay.now()
    replay._drain(None)
    pending: _Exchange | None = None
    for request, recorded, bad in exchanges:
        target = start + (request.t - t0) / speed
        replay.wait_until(pending, target)
        if pending is not None:
            replay.finish(pending)
        report.max_lag = max(report.max_lag, replay.now() - target)
        sent_at = replay.send(request)
        report.requests += 1
        pending = _Exchange(request, recorded, bad, protocol, sent_at)
        replay.collect(pending)
    if pending is not None:
        replay.collect(pending)
        replay.finish(pending)
    if replay.early:
        report.notes.append(f"{replay.early} byte(s) were waiting on the port before the first instruction (ignored)")
    return report


def replay_run(packets: Sequence[dict[str, Any]], url: str, wiring: BusWiring, speed: float = 1.0,
               clock: Clock | None = None) -> PacketReplayReport:
    """:func:`replay_packets` on the port ``url`` names (opened at the wiring's baud with
    :func:`~snake_hil.ports.open_port`, always closed), the servo models from ``wiring``."""
    protocol = recorded_protocol(packets)
    if protocol is not None and protocol != wiring.protocol:
        raise ValueError(f"the recording speaks Protocol {protocol}.0, {wiring.source or 'the wiring'} Protocol "
                         f"{wiring.protocol}.0")
    models = {servo.id: MODELS[servo.model] for servo in wiring.servos if servo.model in MODELS}
    port = open_port(url, wiring.baud)
    try:
        report = replay_packets(packets, port, speed, clock, models=models, baud=wiring.baud)
    finally:
        with contextlib.suppress(*PORT_FAILURES):
            port.closePort()
    report.port = url
    return report
