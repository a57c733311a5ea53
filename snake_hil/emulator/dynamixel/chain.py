"""A chain of emulated servos on one half-duplex link, with the bus timing of real MX-64s.

:meth:`ChainEmulator.receive` takes the bytes the host wrote and returns the status packets the servos
send back, each with the time at which its last byte is on the wire. Timing model (switchable):
the request occupies the wire for its bytes x 10 bits / baud; each reply starts a processing
delay plus the servo's Return Delay Time after the previous transmission ends and lasts its own
bytes x 10 / baud. Chained SYNC_READ / BULK_READ replies follow the request's ID order; a servo
that stays silent (missing, wrong baud, Status Return Level 0, fault) silences every later one,
as on the real bus where each servo waits for its predecessor's status. Two servos with the same
ID answer at once: their bytes collide (bitwise OR of the frames, each one byte time later than
the previous, as real servos never start bit-aligned) and the host sees garbage.
A servo answers only when its Baud Rate register matches the port's speed (within 3 %).
An incomplete packet is discarded when the bus stays idle longer than the packet timeout (see
:attr:`TimingModel.packet_timeout`), so a partial header -- a client killed mid-write, noise that
looks like a header -- costs at most the request that follows within that time, never the bus.
Not modelled: bus arbitration glitches, line noise (use the fault hooks); the USB adapter's latency
timer is the links' (:mod:`snake_hil.emulator.dynamixel.usb`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

from snake_hil.emulator.dynamixel.device import DynamixelDevice
from snake_hil.wire.dynamixel.budget import BITS_PER_BYTE, PROCESSING_DELAY
from snake_hil.wire.dynamixel.protocol import BROADCAST_ID, BadPacket, Decoder, Instruction, Packet

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TimingModel:
    """How long the wire and the servos take; ``enabled=False`` answers instantly."""

    enabled: bool = True
    processing_delay: float = PROCESSING_DELAY  # s, from the end of the request (or predecessor) to RDT start
    bits_per_byte: int = BITS_PER_BYTE  # 8N1
    #: s; an incomplete packet is discarded when no byte follows it for this long (None: never).
    #: Applies whether or not ``enabled`` is set. ASSUMPTION: ROBOTIS does not publish the MX-64
    #: firmware's receive timeout; real servos do resynchronise after a broken packet, and 5 ms is
    #: far above any gap inside one packet from a host (the SDK writes a packet in one call, which
    #: a USB-serial adapter buffers and sends back to back) yet well below the SDK's 34 ms status
    #: timeout, so the request after a broken one is already heard.
    packet_timeout: float | None = 5e-3

    def __post_init__(self) -> None:
        if self.packet_timeout is not None and not self.packet_timeout > 0:
            raise ValueError(f"packet_timeout must be > 0 s or None, got {self.packet_timeout!r}")

    def wire_time(self, nbytes: int, baud: int) -> float:
        return nbytes * self.bits_per_byte / baud if self.enabled else 0.0


class Reply(NamedTuple):
    """Bytes the chain sends and the time their last byte reaches the host (immutable; a named
    tuple because one is made for every status packet)."""

    time: float
    data: bytes
    ids: tuple[int, ...] = ()


ReplyFilter = Callable[[int, bytes], bytes | None]

#: instructions that cannot arm a Bus Watchdog, turn torque on or clear an expired watchdog (the
#: group writes are judged servo by servo, by the registers they write)
_WATCHDOG_NEUTRAL = frozenset((Instruction.PING, Instruction.READ, Instruction.SYNC_READ, Instruction.BULK_READ,
                               Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ, Instruction.SYNC_WRITE,
                               Instruction.BULK_WRITE))


@dataclass
class ChainEmulator:
    """Every servo on one link, all speaking the same protocol."""

    devices: list[DynamixelDevice]
    protocol: int = 2
    timing: TimingModel = field(default_factory=TimingModel)
    #: the link's speed in bits per second (the pty's termios setting, or the in-process port's)
    port_baud: int = 1_000_000
    #: fault hook: called with (servo ID, status bytes); returns the bytes to send, or None to drop
    reply_filter: ReplyFilter | None = None
    #: fault hook: extra seconds before a servo's status starts (added latency)
    reply_delay: Callable[[int], float] | None = None
    #: fault: the link is down, no byte reaches the servos (their Bus Watchdog runs out)
    blackout: bool = False

    def __post_init__(self) -> None:
        if any(d.protocol != self.protocol for d in self.devices):
            raise ValueError(f"every servo of a Protocol {self.protocol} chain must use that protocol")
        self.decoder = Decoder(self.protocol)
        self.requests = 0
        self.bad_packets = 0
        self.internal_errors = 0
        #: incomplete packets discarded by the packet timeout (and their bytes)
        self.dropped_partial = 0
        self.dropped_partial_bytes = 0
        self._last_tick: float | None = None
        #: when the bus was last busy: the end of the last bytes heard or of the last reply sent
        self._last_activity: float | None = None
        #: no Bus Watchdog can run out before this time while the servos' state stays as it is (see
        #: :meth:`tick`); -inf: check them at the next tick
        self._watch_from = -math.inf
        #: the backends that move by themselves (``advance(dt)``), looked up once per device list
        self._advancing: tuple[list[DynamixelDevice], int, list[Callable[[float], None]]] | None = None

    # --- topology ----------------------------------------------------------------------------
    def by_id(self, servo_id: int) -> list[DynamixelDevice]:
        return [d for d in self.devices if d.id == servo_id]

    def _ids(self) -> dict[int, list[DynamixelDevice]]:
        """Every device by its current ID (in chain order): ``by_id`` for all IDs at once.

        Valid until an ID changes (a write covering the ID register, a factory reset)."""
        index: dict[int, list[DynamixelDevice]] = {}
        for device in self.devices:
            index.setdefault(device.id, []).append(device)
        return index

    def _hears(self, device: DynamixelDevice) -> bool:
        return abs(device.baud - self.port_baud) <= 0.03 * self.port_baud

    def _advancers(self) -> list[Callable[[float], None]]:
        devices = self.devices
        cached = self._advancing
        if cached is None or cached[0] is not devices or cached[1] != len(devices):
            advancers = [a for a in (getattr(d.backend, "advance", None) for d in devices) if a is not None]
            cached = self._advancing = (devices, len(devices), advancers)
        return cached[2]

    # --- time ----------------------------------------------------------------------------------
    def tick(self, now: float, min_interval: float = 0.0) -> None:
        """Advance standalone servos to ``now`` and run the bus watchdogs.

        ``min_interval``: do nothing if the last tick is more recent than this (the pty link
        ticks at most once a millisecond; the watchdog's resolution is 20 ms).

        The watchdogs are checked servo by servo only from shortly before the earliest time one of
        them could run out (:meth:`DynamixelDevice.watchdog_deadline`; the in-process port ticks on every
        poll of the SDK). Only an instruction that may arm a watchdog or turn torque on moves that
        time earlier (a contact only moves it later; a fault can only turn torque off):
        :meth:`receive` then has every servo checked at the next tick. Code that changes a servo's
        Torque Enable or Bus Watchdog otherwise must call :meth:`servos_changed`.
        """
        last = self._last_tick
        if last is not None:
            if now - last < min_interval:
                return
            dt = max(0.0, now - last)
            for advance in self._advancers():
                advance(dt)
        self._last_tick = now
        if now >= self._watch_from:
            for device in self.devices:
                device.check_watchdog(now)
            earliest = min((device.watchdog_deadline() for device in self.devices), default=math.inf)
            # a margin far above the rounding of ``now - last_contact``: from then on, checked exactly
            self._watch_from = earliest - 1e-6 * max(1.0, abs(earliest)) if earliest < math.inf else math.inf

    def servos_changed(self) -> None:
        """Have every servo's Bus Watchdog checked at the next tick (its state changed outside
        :meth:`receive`)."""
        self._watch_from = -math.inf

    # --- traffic -----------------------------------------------------------------------------
    def expire_partial(self, now: float) -> bool:
        """Discard an incomplete packet if the bus has been idle longer than the packet timeout.

        Returns True if bytes were discarded. Called by :meth:`receive` when new bytes arrive,
        and by a link that watches the line (the pty link, each time it finds no byte waiting).
        """
        timeout = self.timing.packet_timeout
        pending = self.decoder.pending()
        if timeout is None or not pending or self._last_activity is None:
            return False
        if now - self._last_activity <= timeout:
            return False
        self.decoder.reset()
        self.dropped_partial += 1
        self.dropped_partial_bytes += pending
        log.debug("chain: discarded an incomplete packet of %d byte(s) after %.1f ms idle", pending,
                  (now - self._last_activity) * 1e3)
        return True

    def receive(self, data: bytes, now: float, expire: bool = True) -> list[Reply]:
        """Bytes written by the host at ``now`` -> status packets the chain sends back.

        ``expire``: first discard an incomplete packet whose last byte is older than the packet
        timeout. A link that cannot tell when bytes arrived (the pty link reads them when its
        thread gets to it, possibly late) passes False and calls :meth:`expire_partial` when it
        sees the line idle instead, so its own scheduling delays never split a packet.
        """
        if self.blackout:  # the link is down: the servos hear nothing (and so do not reset their watchdog)
            return []
        if expire:
            self.expire_partial(now)
        replies: list[Reply] = []
        cursor = now
        for item in self.decoder.feed(data):
            cursor += self.timing.wire_time(len(item.raw), self.port_baud)
            if isinstance(item, BadPacket):
                self.bad_packets += 1
                cursor = self._bad_packet(item, cursor, replies)
                continue
            if item.error is not None:
                continue  # a status packet on the bus (another master's echo): servos ignore it
            self.requests += 1
            if item.instruction not in _WATCHDOG_NEUTRAL:  # it may arm a watchdog or turn torque on
                self._watch_from = -math.inf
            try:
                cursor = self._dispatch(item, cursor, replies)
            except Exception:  # a malformed request must never take the bus down
                self.internal_errors += 1
                log.exception("chain: error while handling %r", item)
        self._last_activity = max(cursor, now + self.timing.wire_time(len(data), self.port_baud))
        return replies

    def _send(self, device: DynamixelDevice, status: bytes, cursor: float, replies: list[Reply]) -> tuple[float, bool]:
        """Queue one servo's status after ``cursor``; returns (new cursor, sent)."""
        timing = self.timing
        servo_id = device.id
        start = cursor + (timing.processing_delay + device.return_delay if timing.enabled else 0.0)
        if self.reply_delay is not None:
            start += self.reply_delay(servo_id)
        if self.reply_filter is not None:
            filtered = self.reply_filter(servo_id, status)
            if filtered is None:
                return cursor, False
            status = filtered
        end = start + timing.wire_time(len(status), self.port_baud)
        replies.append(Reply(end, status, (servo_id,)))
        return end, True

    def _bad_packet(self, item: BadPacket, cursor: float, replies: list[Reply]) -> float:
        from snake_hil.emulator.dynamixel.device import CRC_ERROR, P1_CHECKSUM

        for device in self.by_id(item.id):
            if device.config.reply_to_bad_crc and self._hears(device) and not device.silent:
                code = CRC_ERROR if self.protocol == 2 else P1_CHECKSUM
                cursor, _ = self._send(device, device.status(code), cursor, replies)
        return cursor

    def _unicast(self, packet: Packet, cursor: float, replies: list[Reply]) -> float:
        targets = [d for d in self.by_id(packet.id) if self._hears(d)]
        statuses = []
        for device in targets:
            device.last_contact = cursor
            status = device.handle(packet.instruction or 0, packet.params, broadcast=False)
            if status is not None and not device.silent:
                statuses.append((device, status))
        if len(statuses) == 1:
            cursor, _ = self._send(statuses[0][0], statuses[0][1], cursor, replies)
        elif len(statuses) > 1:  # duplicate IDs: the frames collide on the wire, never bit-aligned
            length = max(len(s) for _, s in statuses) + len(statuses) - 1
            garbage = bytearray(length)
            for offset, (_, status) in enumerate(statuses):
                for i, byte in enumerate(status):
                    garbage[i + offset] |= byte
            cursor, _ = self._send(statuses[0][0], bytes(garbage), cursor, replies)
        return cursor

    def _dispatch(self, packet: Packet, cursor: float, replies: list[Reply]) -> float:
        instruction = packet.instruction
        params = packet.params
        p2 = self.protocol == 2
        if instruction == Instruction.SYNC_READ and p2:
            if len(params) < 5:
                return cursor
            address, length = params[0] | params[1] << 8, params[2] | params[3] << 8
            return self._chained_read(list(params[4:]), [(address, length)] * (len(params) - 4), cursor, replies)
        if instruction == Instruction.BULK_READ:
            ids, spans = [], []
            if p2:
                for i in range(0, len(params) - 4, 5):
                    ids.append(params[i])
                    spans.append((params[i + 1] | params[i + 2] << 8, params[i + 3] | params[i + 4] << 8))
            else:
                body = params[1:] if params[:1] == b"\x00" else params
                for i in range(0, len(body) - 2, 3):
                    ids.append(body[i + 1])
                    spans.append((body[i + 2], body[i]))
            return self._chained_read(ids, spans, cursor, replies)
        if instruction == Instruction.SYNC_WRITE:
            head = 4 if p2 else 2
            if len(params) < head:
                return cursor
            address = params[0] | (params[1] << 8 if p2 else 0)
            length = (params[2] | params[3] << 8) if p2 else params[1]
            stride = 1 + length
            index = self._ids()
            for i in range(head, len(params) - stride + 1, stride):
                index = self._silent_write(params[i], address, params[i + 1 : i + stride], cursor, index)
            return cursor
        if instruction == Instruction.BULK_WRITE and p2:
            i = 0
            index = self._ids()
            while i + 5 <= len(params):
                servo_id = params[i]
                address, length = params[i + 1] | params[i + 2] << 8, params[i + 3] | params[i + 4] << 8
                index = self._silent_write(servo_id, address, params[i + 5 : i + 5 + length], cursor, index)
                i += 5 + length
            return cursor
        if instruction in (Instruction.FAST_SYNC_READ, Instruction.FAST_BULK_READ) and p2:
            if instruction == Instruction.FAST_SYNC_READ:
                if len(params) < 5:
                    return cursor
                address, length = params[0] | params[1] << 8, params[2] | params[3] << 8
                ids, spans = list(params[4:]), [(address, length)] * (len(params) - 4)
            else:
                ids = [params[i] for i in range(0, len(params) - 4, 5)]
                spans = [(params[i + 1] | params[i + 2] << 8, params[i + 3] | params[i + 4] << 8)
                         for i in range(0, len(params) - 4, 5)]
            return self._fast_read(ids, spans, cursor, replies)
        if packet.id == BROADCAST_ID:
            for device in sorted(self.devices, key=lambda d: d.id):
                if not self._hears(device):
                    continue
                device.last_contact = cursor
                status = device.handle(instruction or 0, params, broadcast=True)
                if status is not None and not device.silent:  # broadcast PING, in ID order
                    cursor, _ = self._send(device, status, cursor, replies)
            return cursor
        return self._unicast(packet, cursor, replies)

    def _fast_read(self, ids: list[int], spans: list[tuple[int, int]], cursor: float,
                   replies: list[Reply]) -> float:
        """FAST_SYNC_READ / FAST_BULK_READ: one status from ID 0xFE with a block per servo.

        Each block is ERR, ID, data, CRC16 -- the running CRC of every byte before it, so the last
        block's CRC is the packet's. Not byte-stuffed. Answered only if every listed servo has
        ``fast_read`` enabled (MX(2.0) does not list the instruction); otherwise silence.
        """
        from snake_hil.wire.dynamixel.protocol import HEADER2, crc16

        devices = []
        if not ids:
            return cursor
        for servo_id in ids:
            targets = [d for d in self.by_id(servo_id) if self._hears(d) and not d.silent]
            if not targets or not targets[0].config.fast_read:
                return cursor
            devices.append(targets[0])
        for device in devices:
            device.last_contact = cursor
        blocks_length = sum(4 + length for _, length in spans)
        frame = bytearray(HEADER2 + bytes([BROADCAST_ID, (1 + blocks_length) & 0xFF, (1 + blocks_length) >> 8, 0x55]))
        for device, (address, length) in zip(devices, spans, strict=True):
            error, data = device.read(address, length)
            alert = 0x80 if device.hardware_error else 0
            frame += bytes([error | alert, device.id]) + data.ljust(length, b"\x00")
            crc = crc16(bytes(frame))
            frame += bytes([crc & 0xFF, crc >> 8])
        cursor, _ = self._send(devices[0], bytes(frame), cursor, replies)
        return cursor

    def _silent_write(self, servo_id: int, address: int, data: bytes, cursor: float,
                      index: dict[int, list[DynamixelDevice]]) -> dict[int, list[DynamixelDevice]]:
        """One servo's part of a SYNC_WRITE / BULK_WRITE; returns ``index`` (renewed if an ID changed)."""
        targets = index.get(servo_id)
        if not targets:
            return index
        changed = False
        port_baud = self.port_baud
        for device in targets:
            if abs(device.baud - port_baud) <= 0.03 * port_baud:  # it hears the port (:meth:`_hears`)
                if device.touches_watchdog(address, len(data)):
                    self._watch_from = -math.inf
                device.last_contact = cursor
                device.write(address, data)
                changed = changed or device.id != servo_id
        return self._ids() if changed else index

    def _chained_read(self, ids: list[int], spans: list[tuple[int, int]], cursor: float,
                      replies: list[Reply]) -> float:
        index = self._ids()  # a read changes no ID, nor any servo's baud
        port_baud = self.port_baud
        tolerance = 0.03 * port_baud
        hearing = {}
        for servo_id in ids:  # every addressed servo heard the instruction (resets its Bus Watchdog)
            targets = [d for d in index.get(servo_id, ()) if abs(d.baud - port_baud) <= tolerance]
            for device in targets:
                device.last_contact = cursor
            hearing[servo_id] = targets
        sync_read = Instruction.SYNC_READ
        for servo_id, (address, length) in zip(ids, spans, strict=True):
            for device in hearing[servo_id]:
                if not device.silent and device.answers(sync_read):
                    break
            else:
                break  # the next servo waits for a status that never comes
            error, data = device.read(address, length)
            cursor, sent = self._send(device, device.status(error, data), cursor, replies)
            if not sent:
                break
        return cursor
