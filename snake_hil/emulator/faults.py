"""Fault injection on the emulated robot: one class per fault kind, hooked on the transports.

A fault acts where a real one would: on the status packets the emulated chain sends (a
manipulator the chain calls for every status packet -- drop, cut, corrupt -- and a reply delay),
on the chain or its servos at the fault's start and end (blackout, silent servo, overload), on
the frames the emulated CiA 402 drives put on the CAN wire (a frame filter: drop, error frame) or
on the drives at the fault's start and end (silent node, bus-off, EMCY), or on the NatNet frame
maker (dropout, freeze, noise, latency, lost body). The controller sees only
what arrives over the wire. The kinds a scenario may declare are the schema's
(:data:`snake_hil.scenario.faults.FAULT_KINDS`); each has exactly one class here, registered with
:func:`fault_class`. Adding a kind = one :class:`~snake_hil.scenario.faults.FaultKind` entry (its
docs) and one class.
"""

from __future__ import annotations

import dataclasses
import random
import threading
from collections.abc import Callable
from typing import Any, ClassVar

from snake_hil.scenario.faults import FaultPort, FaultSpec

FAULT_CLASSES: dict[str, type[InjectedFault]] = {}


def fault_class(cls: type[InjectedFault]) -> type[InjectedFault]:
    """Register the injector of one fault kind (class decorator)."""
    if cls.kind in FAULT_CLASSES:
        raise ValueError(f"two injectors for fault kind {cls.kind!r}")
    FAULT_CLASSES[cls.kind] = cls
    return cls


class InjectedFault:
    """One declared fault, acting between ``spec.at`` and ``spec.end``.

    ``bus`` is the emulated Dynamixel bus (:class:`~snake_hil.emulator.dynamixel.bus.EmulatedBus`),
    ``drives`` the emulated CAN drives (:class:`~snake_hil.emulator.canopen.chain.CanDriveChain`)
    and ``maker`` the NatNet frame maker; any may be None when the run has no such transport.
    """

    kind: ClassVar[str] = ""

    def __init__(self, spec: FaultSpec, bus: Any, maker: Any, run_seed: int = 0, drives: Any = None) -> None:
        self.spec = spec
        self.bus = bus
        self.drives = drives
        self.maker = maker
        self.rng = random.Random(run_seed * 1_000_003 + spec.seed)  # the run's stream for this fault
        self.active = False
        #: a fault a script cleared ends at this time, whatever its duration
        self.cleared_at: float | None = None

    def hits(self, servo_id: int | None = None) -> bool:
        """Whether this packet is affected: active, the fault's servo, and its probability."""
        if not self.active or (self.spec.servo is not None and servo_id is not None and self.spec.servo != servo_id):
            return False
        return self.spec.probability >= 1 or self.rng.random() < self.spec.probability

    def devices(self) -> list[Any]:
        return [d for d in self.bus.devices if self.spec.servo is None or d.id == self.spec.servo] if self.bus else []

    def nodes(self) -> list[int]:
        """The CANopen nodes the fault acts on (its ``servo``, else every drive)."""
        if self.drives is None:
            return []
        return [n for n in self.drives.drives if self.spec.servo is None or n == self.spec.servo]

    # hooks: time-triggered, and the transport's manipulators
    def begin(self) -> None:
        """The fault starts."""

    def finish(self) -> None:
        """The fault ends."""

    def on_status(self, servo_id: int, status: bytes) -> bytes | None:
        """A status packet on its way to the host: the bytes to send, or None to drop it."""
        return status

    def reply_delay(self, servo_id: int) -> float:
        """Extra seconds before this servo's status starts."""
        return 0.0

    def on_frame(self, node_id: int, cob_id: int, data: bytes) -> str | bytes:
        """A frame a CAN drive sends: "send", "drop", "error" (an error frame in its place), or the
        data to send in its place."""
        return "send"


@fault_class
class BusDrop(InjectedFault):
    """Status packets are lost on the way back (the servo did act on the instruction)."""

    kind = "bus_drop"

    def on_status(self, servo_id: int, status: bytes) -> bytes | None:
        return None if self.hits(servo_id) else status


@fault_class
class BusTruncate(InjectedFault):
    """Status packets arrive cut in half (the SDK sees a short or late packet)."""

    kind = "bus_truncate"

    def on_status(self, servo_id: int, status: bytes) -> bytes | None:
        return status[: max(1, len(status) // 2)] if self.hits(servo_id) else status


@fault_class
class BusCorrupt(InjectedFault):
    """One byte of a status packet is flipped (its CRC no longer matches)."""

    kind = "bus_corrupt"

    def on_status(self, servo_id: int, status: bytes) -> bytes | None:
        if not self.hits(servo_id):
            return status
        corrupted = bytearray(status)
        corrupted[self.rng.randrange(len(corrupted))] ^= 0x5A
        return bytes(corrupted)


@fault_class
class BusPositionForged(InjectedFault):
    """Replies to a Present Position read carry the servo's position plus ``value`` rad, with a valid
    CRC (a glitching encoder, a second servo answering with one ID): only a plausibility check on
    the controller's side can tell. A reply of Present Position's size is taken for one (4 bytes in
    2.0, 2 in 1.0: the only reads of that size the controller makes)."""

    kind = "bus_position_forged"

    def on_status(self, servo_id: int, status: bytes) -> bytes | None:
        from snake_hil.wire.dynamixel import protocol

        if not self.hits(servo_id):
            return status
        p2 = status[:4] == protocol.HEADER2
        packet = protocol.decode_frame2(status) if p2 else protocol.decode_frame1(status)
        size = 4 if p2 else 2
        if not isinstance(packet, protocol.Packet) or len(packet.params) != size:
            return status
        device = next((d for d in self.devices() if d.id == servo_id), None)
        if device is None:
            return status
        counts = round(self.spec.value / device.spec.scale("Present Position"))
        raw = int.from_bytes(packet.params, "little", signed=p2) + counts
        raw = raw % (1 << 32) if p2 else max(0, min(4095, raw))
        params = raw.to_bytes(size, "little")
        error = packet.error if p2 else packet.instruction
        assert error is not None
        return protocol.encode_status2(servo_id, error, params) if p2 else protocol.encode_status1(servo_id, error,
                                                                                                     params)


@fault_class
class BusLatency(InjectedFault):
    """Status packets start ``value`` seconds late."""

    kind = "bus_latency"

    def reply_delay(self, servo_id: int) -> float:
        return float(self.spec.value or 0.0) if self.hits(servo_id) else 0.0


@fault_class
class BusBlackout(InjectedFault):
    """The link is down: no byte reaches the servos, so their Bus Watchdog runs out."""

    kind = "bus_blackout"

    def begin(self) -> None:
        if self.bus is not None:
            self.bus.chain.blackout = True

    def finish(self) -> None:
        if self.bus is not None:
            self.bus.chain.blackout = False


@fault_class
class ServoSilent(InjectedFault):
    """The servo does not answer (in a chained read, the servos after it wait in vain too)."""

    kind = "servo_silent"

    def begin(self) -> None:
        for device in self.devices():
            device.silent = True

    def finish(self) -> None:
        for device in self.devices():
            device.silent = False


@fault_class
class ServoOverload(InjectedFault):
    """Overload Error in Hardware Error Status: Alert set and torque off until REBOOT."""

    kind = "servo_overload"

    def begin(self) -> None:
        from snake_hil.emulator.dynamixel.device import HW_OVERLOAD

        for device in self.devices():
            device.raise_hardware_error(HW_OVERLOAD)


@fault_class
class CanFrameDrop(InjectedFault):
    """A drive's frames are lost on the wire (the drive did act on what it heard)."""

    kind = "can_frame_drop"

    def on_frame(self, node_id: int, cob_id: int, data: bytes) -> str:
        return "drop" if self.hits(node_id) else "send"


@fault_class
class CanPositionForged(InjectedFault):
    """A drive's TPDO1 (statusword, position actual value) carries its position plus ``value`` rad:
    a frame the controller's CAN stack accepts, which only a plausibility check can refuse."""

    kind = "can_position_forged"

    def on_frame(self, node_id: int, cob_id: int, data: bytes) -> str | bytes:
        import struct

        if cob_id != 0x180 + node_id or len(data) != 6 or not self.hits(node_id) or self.drives is None:
            return "send"
        config = self.drives.drives[node_id].config
        statusword, position = struct.unpack("<Hi", data)
        forged = position + round(config.direction * self.spec.value * config.counts_per_radian)
        return struct.pack("<Hi", statusword, max(-(1 << 31), min((1 << 31) - 1, forged)))


@fault_class
class CanCorrupt(InjectedFault):
    """A drive's frames are destroyed on the wire (bit errors, ``probability`` per attempt): every
    node sees an error frame, and the drive sends again at once. Its transmit error counter climbs;
    past 255 it is bus-off, and back on the bus when the fault ends."""

    kind = "can_corrupt"

    def on_frame(self, node_id: int, cob_id: int, data: bytes) -> str:
        return "error" if self.hits(node_id) else "send"

    def finish(self) -> None:
        if self.drives is not None:
            self.drives.set_off_bus([n for n in self.nodes() if n in self.drives.off_bus], False)


@fault_class
class CanNodeSilent(InjectedFault):
    """The node is dead to the bus: no answer, no heartbeat, nothing heard; its time stands still."""

    kind = "can_node_silent"

    def begin(self) -> None:
        for node in self.nodes():
            self.drives.set_silent(node, True)

    def finish(self) -> None:
        for node in self.nodes():
            self.drives.set_silent(node, False)


#: error frames on the wire before a node goes bus-off (its transmit error counter, +8 each, past 255)
BUS_OFF_ERROR_FRAMES = 32


@fault_class
class CanBusOff(InjectedFault):
    """Error frames, then the drive(s) off the bus: they neither hear nor send, but their time runs
    on, so their heartbeat consumer stops them (fault 0x8130). Back on the bus at the end (the
    CAN controller's bus-off recovery), with EMCY 0x8140."""

    kind = "can_bus_off"

    def begin(self) -> None:
        if self.drives is None:
            return
        self.drives.send_error_frames(BUS_OFF_ERROR_FRAMES)
        self.drives.set_off_bus(self.nodes(), True)

    def finish(self) -> None:
        if self.drives is not None:
            self.drives.set_off_bus(self.nodes(), False)


#: CiA 301 error code of the overload the emulated drive reports: continuous over-current (device output)
OVERLOAD_ERROR = 0x2310


@fault_class
class CanEmcyOverload(InjectedFault):
    """The drive reports an overload by EMCY (0x2310) and stays in fault until a fault reset."""

    kind = "can_emcy_overload"

    def begin(self) -> None:
        for node in self.nodes():
            self.drives.raise_fault(node, OVERLOAD_ERROR)


@fault_class
class MocapDropout(InjectedFault):
    """Frames report the rigid body as not tracked; the last pose is held."""

    kind = "mocap_dropout"

    def begin(self) -> None:
        if self.maker is not None:
            self.maker.set_tracking(False)

    def finish(self) -> None:
        if self.maker is not None:
            self.maker.set_tracking(True)


@fault_class
class MocapLost(MocapDropout):
    """The rigid body is lost for good (until the end unless a duration is given)."""

    kind = "mocap_lost"


@fault_class
class MocapFreeze(InjectedFault):
    """The same datagram again and again (a hung Motive pipeline)."""

    kind = "mocap_freeze"

    def begin(self) -> None:
        if self.maker is not None:
            self.maker.frozen = True

    def finish(self) -> None:
        if self.maker is not None:
            self.maker.frozen = False


@fault_class
class MocapNoise(InjectedFault):
    """A burst of position noise of sigma ``value`` (and ten times the yaw noise)."""

    kind = "mocap_noise"

    def begin(self) -> None:
        if self.maker is not None:
            self._saved = (self.maker.config.position_noise, self.maker.config.yaw_noise)
            self.maker.set_noise(float(self.spec.value or 0.0), self.maker.config.yaw_noise * 10)

    def finish(self) -> None:
        if self.maker is not None:
            self.maker.set_noise(*self._saved)


@fault_class
class MocapLatency(InjectedFault):
    """Frames leave ``value`` seconds late."""

    kind = "mocap_latency"

    def begin(self) -> None:
        if self.maker is not None:
            self.maker.extra_latency = float(self.spec.value or 0.0)

    def finish(self) -> None:
        if self.maker is not None:
            self.maker.extra_latency = 0.0


Events = Callable[..., None]


class FaultInjector:
    """The declared faults of a run, on an emulated Dynamixel bus or CAN drive chain and/or a
    NatNet frame maker.

    Hooks the Dynamixel chain's status manipulator and reply delay, or the CAN drives' frame
    filter; :meth:`tick` starts and ends the faults at time t (the run's, or the plant process's
    since its start).
    """

    def __init__(self, faults: tuple[FaultSpec, ...], bus: Any = None, maker: Any = None,
                 events: Events | None = None, seeds: tuple[int, ...] | None = None, drives: Any = None,
                 seed_of: Callable[[int], int] | None = None) -> None:
        """``seeds``: one per fault, drawn from the run's seed (see :mod:`snake_hil.scenario.draw`);
        ``seed_of(index)``: the seed the fault at ``index`` would draw, for faults injected while
        running (:meth:`inject`; 0 without it)."""
        seeds = seeds if seeds is not None else (0,) * len(faults)
        self._bus, self._maker, self._drives = bus, maker, drives
        self._seed_of = seed_of
        self.faults = [FAULT_CLASSES[spec.kind](spec, bus, maker, seed, drives)
                       for spec, seed in zip(faults, seeds, strict=True)]
        self.events = events  # callable(t, kind, **data) or None
        self.t = 0.0
        #: faults injected while running, waiting for the next tick: (number, spec) to start, numbers to end
        self._to_start: list[tuple[int, FaultSpec]] = []
        self._to_end: list[int] = []
        self._pending = threading.Lock()  # inject/clear may come from another thread (the plant's stdin)
        self._injected = 0
        #: the injected faults by number, once started
        self.started: dict[int, InjectedFault] = {}
        self._hooked = False
        if self.faults:  # no declared fault: nothing to hook on every status packet
            self._hook()

    def _hook(self) -> None:
        if self._hooked:
            return
        self._hooked = True
        if self._bus is not None:
            self._bus.chain.reply_filter = self._on_status
            self._bus.chain.reply_delay = self._reply_delay
        if self._drives is not None:
            self._drives.frame_filter = self._on_frame

    def inject(self, spec: FaultSpec) -> int:
        """Start ``spec`` at the next :meth:`tick` (``at`` set to its time), as the next declared fault
        would be (its seed: ``seed_of`` the next index); its number. Thread-safe."""
        with self._pending:
            self._injected += 1
            self._to_start.append((self._injected, spec))
            return self._injected

    def clear(self, number: int) -> None:
        """End injected fault ``number`` at the next :meth:`tick`. Thread-safe."""
        with self._pending:
            self._to_end.append(number)

    def _take_pending(self, t: float) -> None:
        with self._pending:
            starting, self._to_start = self._to_start, []
            ending, self._to_end = self._to_end, []
        for number, spec in starting:
            spec = dataclasses.replace(spec, at=t)
            seed = self._seed_of(len(self.faults)) if self._seed_of is not None else 0
            fault = FAULT_CLASSES[spec.kind](spec, self._bus, self._maker, seed, self._drives)
            self.faults.append(fault)
            self.started[number] = fault
            self._hook()
        for number in ending:
            if number in self.started:
                self.started[number].cleared_at = t

    def _on_frame(self, node_id: int, cob_id: int, data: bytes) -> str | bytes:
        forged: bytes | None = None
        for fault in self.faults:
            if fault.active:
                verdict = fault.on_frame(node_id, cob_id, data)
                if isinstance(verdict, bytes):
                    data = forged = verdict
                elif verdict != "send":
                    return verdict
        return "send" if forged is None else forged

    def _on_status(self, servo_id: int, status: bytes) -> bytes | None:
        for fault in self.faults:
            if fault.active:
                result = fault.on_status(servo_id, status)
                if result is None:
                    return None
                status = result
        return status

    def _reply_delay(self, servo_id: int) -> float:
        return sum(fault.reply_delay(servo_id) for fault in self.faults if fault.active)

    def tick(self, t: float) -> None:
        """Start and end the faults whose window begins or ends at t (injected ones first taken in)."""
        self.t = t
        if self._to_start or self._to_end:
            self._take_pending(t)
        for fault in self.faults:
            active = fault.spec.active(t) and (fault.cleared_at is None or t < fault.cleared_at)
            if active == fault.active:
                continue
            fault.active = active
            if self.events is not None:
                self.events(t, "fault_injected" if active else "fault_cleared", fault=fault.kind,
                            servo=fault.spec.servo)
            if active:
                fault.begin()
            else:
                fault.finish()


class InProcessFaults(FaultPort):
    """The fault port of a robot emulated in this process: the run's :class:`FaultInjector`."""

    def __init__(self, injector: FaultInjector) -> None:
        self.injector = injector

    def inject(self, spec: FaultSpec) -> int:
        return self.injector.inject(spec)

    def clear(self, number: int) -> None:
        self.injector.clear(number)

    def began(self, number: int) -> float | None:
        fault = self.injector.started.get(number)
        return None if fault is None else fault.spec.at
