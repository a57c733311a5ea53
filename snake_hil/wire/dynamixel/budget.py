"""The wire budget of one control tick on a Dynamixel chain: which packets, how many bytes, how long.

Per tick the controller's chain client (``robot.dynamixel``) sends, in Protocol 2.0, one Sync Read
of every servo's Present Position (4 bytes; each servo answers in turn, in ID order) and one Bulk
Write of every goal (4 bytes each, no reply); in Protocol 1.0, one Read of Present Position
(2 bytes) per servo and one Sync Write of Goal Position and Moving Speed. Each reply starts after
the servo's Return Delay Time (units of 2 us) and its processing time, and every byte takes 10 bits
(8N1). The packets are the encoder's own (:mod:`snake_hil.wire.dynamixel.protocol`), with zero
data, so byte stuffing of real values (rare: ``FF FF FD`` in the data) is not counted.

Fast Sync Read, which would collapse the replies into one packet with one delay, is not used: the
MX-64 (2.0 firmware) does not answer it. Does not count: the USB adapter's latency timer (FTDI's
default of 16 ms holds every short reply; 1 ms is recommended; the emulated links model it), the
host's and the SDK's own time, retries.
"""

from __future__ import annotations

from dataclasses import dataclass

from snake_hil.wire.dynamixel.protocol import (
    BROADCAST_ID,
    Instruction,
    encode_instruction1,
    encode_instruction2,
    encode_status1,
    encode_status2,
)

#: a servo's time from the end of a request (or of the reply before its own) to its Return Delay
#: Time [s] (MX-64 and MX-106 take about 50 us: resibots/dynamixel_control_hw#7)
PROCESSING_DELAY = 50e-6
#: bits on the wire per byte: 8N1
BITS_PER_BYTE = 10
#: the unit of the Return Delay Time register [s]
RETURN_DELAY_UNIT = 2e-6


@dataclass(frozen=True)
class Exchange:
    """One transaction of a tick: its request, its replies and the delays before them."""

    name: str
    request_bytes: int
    reply_bytes: int
    replies: int
    #: time on the wire [s] (request and replies) and the servos' delays before their replies [s]
    wire_s: float
    delay_s: float

    @property
    def total_s(self) -> float:
        return self.wire_s + self.delay_s


@dataclass(frozen=True)
class TickBudget:
    """The exchanges of one tick at a baud rate, a Return Delay Time and a control period."""

    servos: int
    protocol: int
    baud: int
    return_delay_units: int
    period_s: float
    exchanges: tuple[Exchange, ...]

    @property
    def bytes(self) -> int:
        return sum(e.request_bytes + e.reply_bytes for e in self.exchanges)

    @property
    def total_s(self) -> float:
        return sum(e.total_s for e in self.exchanges)

    @property
    def share(self) -> float:
        """The bus's share of the control period."""
        return self.total_s / self.period_s

    def lines(self) -> list[str]:
        """The budget as a table for a terminal."""
        out = [f"{self.servos} servos, Protocol {self.protocol}.0 at {self.baud:,} bps, Return Delay Time "
               f"{self.return_delay_units} ({self.return_delay_units * RETURN_DELAY_UNIT * 1e6:g} us), "
               f"period {self.period_s * 1e3:g} ms",
               f"  {'exchange':<34} {'bytes':>6} {'replies':>7} {'wire ms':>8} {'delays ms':>9} {'total ms':>8}"]
        for e in self.exchanges:
            out.append(f"  {e.name:<34} {e.request_bytes + e.reply_bytes:>6} {e.replies:>7} {e.wire_s * 1e3:>8.2f} "
                       f"{e.delay_s * 1e3:>9.2f} {e.total_s * 1e3:>8.2f}")
        out.append(f"  {'per tick':<34} {self.bytes:>6} {'':>7} {'':>8} {'':>9} {self.total_s * 1e3:>8.2f}"
                   f"  = {100 * self.share:.0f} % of the period")
        return out


def _exchange(name: str, request: bytes, replies: list[bytes], baud: int, return_delay_units: int) -> Exchange:
    reply_bytes = sum(len(r) for r in replies)
    wire = (len(request) + reply_bytes) * BITS_PER_BYTE / baud
    delay = len(replies) * (PROCESSING_DELAY + return_delay_units * RETURN_DELAY_UNIT)
    return Exchange(name, len(request), reply_bytes, len(replies), wire, delay)


def tick_budget(ids: list[int], protocol: int, baud: int, control_rate: float,
                return_delay_units: int = 0) -> TickBudget:
    """The wire budget of one tick for the servos ``ids`` (the controller writes Return Delay
    Time 0 at start-up, so that is the default)."""
    if not ids:
        raise ValueError("a chain with no servos has no budget")
    if protocol == 2:
        read_params = bytes(2) + (4).to_bytes(2, "little") + bytes(ids)
        read = _exchange(f"Sync Read of Present Position (x{len(ids)})",
                         encode_instruction2(BROADCAST_ID, Instruction.SYNC_READ, read_params),
                         [encode_status2(i, 0, bytes(4)) for i in ids], baud, return_delay_units)
        write_params = b"".join(bytes([i]) + bytes(2) + (4).to_bytes(2, "little") + bytes(4) for i in ids)
        write = _exchange(f"Bulk Write of the goals (x{len(ids)})",
                          encode_instruction2(BROADCAST_ID, Instruction.BULK_WRITE, write_params), [], baud,
                          return_delay_units)
        exchanges = (read, write)
    else:
        reads = [_exchange("", encode_instruction1(i, Instruction.READ, bytes([36, 2])),
                           [encode_status1(i, 0, bytes(2))], baud, return_delay_units) for i in ids]
        read = Exchange(f"Read of Present Position (x{len(ids)})", sum(r.request_bytes for r in reads),
                        sum(r.reply_bytes for r in reads), len(ids), sum(r.wire_s for r in reads),
                        sum(r.delay_s for r in reads))
        write_params = bytes([30, 4]) + b"".join(bytes([i]) + bytes(4) for i in ids)
        write = _exchange(f"Sync Write of the goals (x{len(ids)})",
                          encode_instruction1(BROADCAST_ID, Instruction.SYNC_WRITE, write_params), [], baud,
                          return_delay_units)
        exchanges = (read, write)
    return TickBudget(len(ids), protocol, baud, return_delay_units, 1.0 / control_rate, exchanges)
