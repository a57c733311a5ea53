"""The controller's CANopen chain client on the ``canopen`` package (on python-can): CiA 402 drives
from a CANopen wiring file, behind the same interface as the Dynamixel chain client, so the run loop
cannot tell which bus it drives.

Set-up per drive, by SDO (torque off throughout): NMT pre-operational; mode of operation (cyclic
synchronous velocity; cyclic synchronous position for yaw joints commanded by position); TPDO1 =
statusword + position actual value, sent on every SYNC; RPDO1 = controlword + target velocity and
RPDO2 = target position, asynchronous (applied on receipt, as a Dynamixel goal write is); the
drive's heartbeat every :data:`DRIVE_HEARTBEAT_MS`. Then NMT operational and the 402 sequence
shutdown -> switch on -> enable operation, each confirmed by the statusword. Per control tick:
one SYNC, the TPDOs of every drive (a missing one is a failed read), then the RPDOs and the
controller's own heartbeat.

The CANopen analogue of the Bus Watchdog: each drive's consumer heartbeat (0x1016) watches the
controller's heartbeat (sent every tick on 0x700 + ``controller_node``); a drive that misses it for
the armed period stops (fault 0x8130) by itself. A drive in fault is reported by
:meth:`hardware_errors` with its error code; a heartbeat fault by :meth:`expired_watchdogs`, and
:meth:`rearm_watchdog` resets and re-enables it. The safe stop: quick stop to every drive at once
through its RPDO1, the ramp watched in the TPDO1 statuswords, then disable voltage, each drive
confirmed by its next statusword; SDO only for the drives that did not confirm.

What the bus tells by itself: a drive whose heartbeat has not been heard for
:data:`NODE_LOST_AFTER` heartbeat periods (counted in control ticks, so on any clock) is in
:meth:`lost_nodes`; an EMCY with an error code is in :meth:`emergencies` at once; error frames
are counted. Every frame either way counts its wire time (:mod:`snake_hil.wire.canopen.timing`):
:meth:`bus_summary` gives the bus load per control period.

Not done here: SDO block transfer, the drive vendor's own EDS (the wiring's drives are taken to
be the emulated drive's), CAN FD.
"""

from __future__ import annotations

import collections
import contextlib
import copy
import functools
import logging
import math
import struct
import threading
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.ports import can_url, open_can_bus, parse_can_url
from snake_hil.robot.chain import ChainError, ChainLimits, JointChain, JointCommand, RawReading, speed_cap
from snake_hil.robot.startup import TransientMissError
from snake_hil.wire.canopen import cia402
from snake_hil.wire.canopen.cia402 import Mode, State
from snake_hil.wire.canopen.describe import FrameLayout, pack_frame
from snake_hil.wire.canopen.dictionary import load_eds
from snake_hil.wire.canopen.protocol import RPDO_BASES, TPDO_BASES
from snake_hil.wire.canopen.timing import BusLoadMeter
from snake_hil.wire.canopen.wiring import CanWiring, DriveWiring

log = logging.getLogger(__name__)

__all__ = ["HEARTBEAT_FAULT", "CanopenChain"]

#: the error code of a drive that lost the controller's heartbeat (CiA 301: life guard / heartbeat error)
HEARTBEAT_FAULT = 0x8130
#: CiA 301 error codes 0x81xx: communication (CAN overrun, error passive, life guard / heartbeat, bus-off)
COMMUNICATION_ERRORS = 0x8100
#: the controller's heartbeat state byte (operational)
_OPERATIONAL = 0x05
#: each drive's producer heartbeat, set up by start() [ms]
DRIVE_HEARTBEAT_MS = 100
#: the canopen notifier's longest wait for a frame [s]: how long close() waits for its reader
#: (canopen's default, 1 s, adds a second to the end of every run)
NOTIFIER_CYCLE = 0.1
#: a drive is lost after this many heartbeat periods without one
NODE_LOST_AFTER = 3
#: heartbeats of one node are counted over this long [s]: more than DOUBLED_BEATS x the number its
#: period gives (+2) is a second producer of its heartbeat. A drive that fell behind sends the beats
#: it owes at once (at most 1 s of them): with this window it cannot pass the bound by that alone
HEARTBEAT_WINDOW = 2.0
DOUBLED_BEATS = 1.5
#: how long the safe stop waits for the TPDOs that answer one of its SYNCs [s]
STOP_ANSWER_TIMEOUT = 0.1
#: the PDOs this client maps on every drive, by name: what each carries, in order (set up by SDO)
PDO_OBJECTS: dict[str, tuple[str, ...]] = {
    "TPDO1": ("Statusword", "Position actual value"),
    "RPDO1": ("Controlword", "Target velocity"),
    "RPDO2": ("Target position",),
}


def drive_eds() -> str:
    return str(resources.files("snake_hil.wire.canopen").joinpath("drive.eds"))


class CanopenChain(JointChain):
    """Yaw and pitch drives of one robot on one CAN bus (the wiring's python-can interface and channel)."""

    bus = "canopen"
    fault_target = "can"
    trace_formats = ("asc", "blf")

    def __init__(self, wiring: CanWiring, n: int, yaw_command: str = "velocity", limits: ChainLimits | None = None,
                 dt: float = 0.02, tpdo_timeout: float | None = None, bus: Any = None, url: str | None = None) -> None:
        """``bus``: an open python-can bus to use instead of opening one (tests, lockstep); ``url``:
        the bus as ``interface:channel`` (:func:`snake_hil.ports.can_url`) instead of the wiring's
        (a plant process's udp_multicast group). ``tpdo_timeout`` [s]: how long a read waits for
        the TPDOs (default: 0.6 control periods; 0.5 s on a given bus, which a lockstep loop
        drives: its ticks take no wall time)."""
        super().__init__(wiring, n, yaw_command, limits, dt)
        self.wiring: CanWiring = wiring
        self.tpdo_timeout = tpdo_timeout if tpdo_timeout is not None else (0.5 if bus is not None else 0.6 * dt)
        self._given_bus = bus
        #: how long the safe stop lets a quick stop ramp down before it disables the voltage [s]
        #: (on a given bus, lockstep's, the physics waits for the loop: no ramp can run meanwhile)
        self.quick_stop_wait = 0.0 if bus is not None else 1.0
        self._own_bus: Any = None
        self._trace: Any = None  # a python-can log writer
        if url:
            self._interface, self._channel, self._udp_port = parse_can_url(url)
        else:
            self._interface, self._channel, self._udp_port = wiring.interface, wiring.channel, None
        self.network: Any = None
        self.nodes: dict[int, Any] = {}
        self._received: dict[int, tuple[int, int]] = {}
        self._tpdo_of: dict[int, int] = {}  # TPDO1 COB-ID -> node
        self._rpdo_cob: dict[int, tuple[int, int]] = {}  # node -> (RPDO1, RPDO2) COB-IDs
        self._cycle = threading.Condition()
        self._statusword: dict[int, int] = {}
        self._configured = False  # PDOs set up by start()
        self._heartbeat_ms = 0
        self.meter = BusLoadMeter(wiring.bitrate)
        self._loads: list[float] = []  # wire time / the period it came in (at least a control period), per read
        self._last_take = 0.0  # monotonic time of the last read's take
        self._heartbeats_heard: dict[int, int] = {}  # node -> heartbeats heard since start()
        self._nmt_states: dict[int, int] = {}  # node -> the state byte of its last heartbeat
        #: why the bus counts as unreachable (no drive answered the safe stop's SYNC), or ""
        self._unreachable = ""
        self._tpdos_this_cycle: dict[int, int] = {}  # node -> TPDO1 frames since the last SYNC
        self._duplicated: list[int] = []  # nodes whose TPDO1 came more than once in the last two cycles
        self._doubled_streak: dict[int, int] = {}  # node -> cycles in a row with more than one TPDO1
        self._heartbeats_seen: dict[int, int] = {}  # node -> the count at the last read
        #: per read: (reads so far, monotonic time, node -> heartbeats heard), over HEARTBEAT_WINDOW
        self._beat_samples: collections.deque[tuple[int, float, dict[int, int]]] = collections.deque()
        self._reads = 0
        self._doubled_beats: list[int] = []  # nodes heard beating more often than one producer can
        self._ticks_silent: dict[int, int] = {}  # node -> reads since its last heartbeat
        self._emergencies: dict[int, int] = {}  # node -> error code of an EMCY not yet taken
        self._emcy_lock = threading.Lock()
        #: EMCYs of communication errors (0x81xx but the heartbeat fault) received
        self.communication_emergencies = 0
        #: statuswords that said fault where the drive's Error code said none
        self.unconfirmed_faults = 0
        self._sdo_failures: dict[int, str] = {}

    @classmethod
    def for_wiring(cls, wiring: Any, n: int, url: str = "", *, yaw_command: str = "velocity",
                   limits: ChainLimits | None = None, dt: float = 0.02, transport: Any = None) -> CanopenChain:
        return cls(wiring, n, yaw_command, limits=limits, dt=dt, bus=transport, url=url or None)

    @classmethod
    def url_in_wiring(cls, wiring: Any) -> str:
        """``interface:channel`` of the wiring; a udp_multicast group needs its port from outside."""
        if wiring.interface == "udp_multicast":
            raise ChainError(f"{wiring.source}: a udp_multicast bus needs --port udp_multicast:GROUP:PORT "
                             "(snake-hil hil serves one and passes it on)")
        return f"{wiring.interface}:{wiring.channel}"

    @property
    def url(self) -> str:
        return can_url(self._interface, self._channel, self._udp_port)

    # --- connection --------------------------------------------------------------------------
    def open(self, keep_startup: bool = False) -> None:
        import canopen

        network = canopen.Network()
        network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        try:
            bus = self._given_bus
            if bus is None:
                bus = self._own_bus = open_can_bus(self._interface, self._channel, self.wiring.bitrate, self._udp_port)
            metered = _MeteredBus(bus, self.meter)
            network.bus = metered  # type: ignore[assignment]
            network.notifier = _notifier(network, bus)
            network.notifier.add_listener(_MeterListener(self.meter))
            if keep_startup:  # every frame from here on, for a trace and a tap that come later
                self._trace = _SerialTrace(None, self._trace_clock(), keep=True)
                _listen_first(network.notifier, self._trace)
                metered.trace = self._trace
        except Exception as err:
            if self._own_bus is not None:
                self._own_bus.shutdown()
                self._own_bus = None
            raise ChainError(f"{self.wiring.source}: cannot open CAN interface {self.url}: {err}") from None
        self.network = network
        eds = drive_eds()
        for drive in self.servos:
            node = network.add_node(drive.id, eds)
            node.sdo.RESPONSE_TIMEOUT = 0.3
            # one retry after a timeout (canopen counts the first try: 1 = none). Seen twice in
            # ~1500 set-ups on a loaded 2-core machine: an answer later than 0.3 s
            node.sdo.MAX_RETRIES = 2
            node.emcy.add_callback(functools.partial(self._on_emcy, drive.id))
            node.nmt.add_heartbeat_callback(functools.partial(self._on_heartbeat, drive.id))
            self.nodes[drive.id] = node

    def _on_emcy(self, node_id: int, entry: Any) -> None:
        """An EMCY from a drive (the network's thread). CiA 301: 0x00xx is an error reset; 0x81xx a
        communication error (overrun, error passive, heartbeat, back from bus-off), which the
        heartbeats and TPDOs show for themselves -- logged and counted, not a drive fault. The first
        drive fault of a node is kept until taken (a later heartbeat fault does not hide it)."""
        code = int(entry.code)
        if code & 0xFF00 == 0:
            return
        if code & 0xFF00 == COMMUNICATION_ERRORS and code != HEARTBEAT_FAULT:
            self.communication_emergencies += 1
            log.warning("canopen chain: node %d reports a communication error (EMCY 0x%04X)", node_id, code)
            return
        with self._emcy_lock:
            if self._emergencies.get(node_id, HEARTBEAT_FAULT) == HEARTBEAT_FAULT:
                self._emergencies[node_id] = code

    def _on_heartbeat(self, node_id: int, state: int) -> None:
        with self._emcy_lock:
            self._heartbeats_heard[node_id] = self._heartbeats_heard.get(node_id, 0) + 1
            self._nmt_states[node_id] = state

    def not_operational(self) -> dict[int, str]:
        """Drives whose last heartbeat (after start) says they are not NMT Operational: they send no
        PDOs and take no targets. A boot-up (0x00) counts too: the drive restarted."""
        if not self._configured:
            return {}
        with self._emcy_lock:
            states = dict(self._nmt_states)
        names = {0x00: "boot-up", 0x04: "stopped", 0x7F: "pre-operational"}
        return {node: names.get(state, f"state 0x{state:02X}") for node, state in states.items()
                if state != _OPERATIONAL and node in self.nodes}

    def restart_nodes(self, ids: list[int]) -> None:
        """NMT Start to each of ``ids`` (a drive stopped by an NMT Stop keeps its 402 state)."""
        for node in ids:
            if node in self.nodes:
                self._transmit(lambda node=node: self.nodes[node].nmt.send_command(0x01))

    def _trace_clock(self) -> Callable[[], float]:
        """What the trace stamps frames on: the wall clock, or the run's (:class:`_RunTime`)."""
        return time.time if self.run_clock is None else _RunTime(self.run_clock, self.dt)

    @property
    def frame_layout(self) -> FrameLayout:
        """The PDOs this client maps on its drives (:data:`PDO_OBJECTS`, on the predefined
        connection set's COB-IDs) and their EDS (the emulated drive's): what the recording decodes
        the frames by."""
        dictionary = load_eds(1)
        objects = {pdo: [(entry.index, entry.subindex) for entry in map(dictionary.named, names)]
                   for pdo, names in PDO_OBJECTS.items()}
        bases = {f"TPDO{k + 1}": base for k, base in enumerate(TPDO_BASES)}
        bases.update({f"RPDO{k + 1}": base for k, base in enumerate(RPDO_BASES)})
        return FrameLayout.of((bases[pdo] + drive.id, pdo, drive.id, objects[pdo])
                              for drive in self.servos for pdo in PDO_OBJECTS)

    def tap(self, sink: Callable[[tuple[str, bytes]], None] | None) -> None:
        """Hand every frame this client sends and receives to ``sink`` from now on, as ("tx" or
        "rx", :func:`~snake_hil.wire.canopen.describe.pack_frame` bytes), the frames since the
        opening first when they were kept (``open(keep_startup=True)``); None: stop. Called from
        the bus's receiving thread too: ``sink`` must be thread-safe (a list's append is)."""
        if self.network is None:
            return
        if self._trace is None:
            if sink is None:
                return
            self._trace = _SerialTrace(None, self._trace_clock(), keep=False)
            _listen_first(self.network.notifier, self._trace)
            self.network.bus.trace = self._trace
        self._trace.tap(sink)

    def record_trace(self, path: Path) -> None:
        """Write every frame this client sends and receives, from now on, to ``path`` in a python-can
        log format chosen by its suffix (``.asc``, ``.blf``, ``.log``, ``.csv``), readable by
        ``can.LogReader`` and the usual CAN tools. Closed with the client."""
        import can

        if self.network is None:
            raise ChainError("open the chain before recording its trace")
        if self._trace is not None:  # kept since the opening
            self._trace.attach(can.Logger(str(path)))
            return
        self._trace = _SerialTrace(can.Logger(str(path)), self._trace_clock(), keep=False)
        _listen_first(self.network.notifier, self._trace)
        self.network.bus.trace = self._trace


    def close(self) -> None:
        if self.network is None:
            return
        network, self.network = self.network, None
        try:
            if network.notifier is not None:
                network.notifier.stop(1.0)  # before the bus closes under its receiving thread
            network.bus = None
            if self._trace is not None:
                self._trace.stop()
                self._trace = None
            if self._own_bus is not None:
                self._rejected_at_close = self._rejected_datagrams()
                self._own_bus.shutdown()
                self._own_bus = None
        except Exception:
            log.exception("canopen chain: error closing the network")

    _rejected_at_close = 0

    def _rejected_datagrams(self) -> int:
        """Datagrams on a loopback group that were not frames, on this client's own bus (so far)."""
        bus = self._own_bus
        return int(getattr(bus, "rejected_datagrams", 0) or 0) if bus is not None else self._rejected_at_close

    def _sdo_write(self, drive: DriveWiring, name: Any, value: int, sub: int | None = None) -> None:
        node = self.nodes[drive.id]
        try:
            entry = node.sdo[name] if sub is None else node.sdo[name][sub]
            entry.raw = value
        except Exception as err:
            raise ChainError(f"drive node {drive.id} ({drive.joint}): writing {value} to {name}"
                             f"{'' if sub is None else f' sub {sub}'} failed: {err}") from None

    def _sdo_read(self, drive: DriveWiring, name: Any) -> int:
        try:
            return int(self.nodes[drive.id].sdo[name].raw)
        except Exception as err:
            raise ChainError(f"drive node {drive.id} ({drive.joint}): reading {name} failed: {err}") from None

    def check(self) -> dict[int, int]:
        """Read every drive's device type (CiA 402 servo drive: 0x0192 in its low 16 bits)."""
        types = {}
        for drive in self.servos:

            def device_type_of(drive: DriveWiring = drive) -> int:
                try:
                    return self._sdo_read(drive, "Device type")
                except ChainError as err:  # no SDO answer (yet): a drive still booting, a busy machine
                    raise TransientMissError(str(err)) from None

            try:
                device_type = self.startup.run("sdo", f"node {drive.id}'s device type", device_type_of)
            except TransientMissError as miss:
                raise ChainError(f"{miss} ({self.startup.describe()})") from None
            if device_type & 0xFFFF != 402:
                raise ChainError(f"{self.wiring.source}: node {drive.id} ({drive.joint}) is device type "
                                 f"0x{device_type:08X}, not a CiA 402 drive")
            types[drive.id] = device_type
        return types

    # --- start / stop ----------------------------------------------------------------------------
    def _configure_drive(self, drive: DriveWiring) -> None:
        node = self.nodes[drive.id]
        node.nmt.state = "PRE-OPERATIONAL"
        position = drive in self.yaw and self.yaw_command == "position"
        self._sdo_write(drive, "Controlword", 0x00)  # disable voltage: torque off while configuring
        self._sdo_write(drive, "Producer heartbeat time", DRIVE_HEARTBEAT_MS)
        self._sdo_write(drive, "Modes of operation",
                        Mode.CYCLIC_SYNCHRONOUS_POSITION if position else Mode.CYCLIC_SYNCHRONOUS_VELOCITY)
        try:
            node.tpdo.read()
            node.rpdo.read()
            for k in (2, 3, 4):
                node.tpdo[k].enabled = False
            node.tpdo[1].clear()
            for name in PDO_OBJECTS["TPDO1"]:
                node.tpdo[1].add_variable(name)
            node.tpdo[1].trans_type = 1
            node.tpdo[1].enabled = True
            node.tpdo.save()
            node.rpdo[1].clear()
            for name in PDO_OBJECTS["RPDO1"]:
                node.rpdo[1].add_variable(name)
            node.rpdo[1].trans_type = 255
            node.rpdo[1].enabled = True
            node.rpdo[2].clear()
            for name in PDO_OBJECTS["RPDO2"]:
                node.rpdo[2].add_variable(name)
            node.rpdo[2].trans_type = 255
            node.rpdo[2].enabled = position
            for k in (3, 4):
                node.rpdo[k].enabled = False
            node.rpdo.save()
        except ChainError:
            raise
        except Exception as err:
            raise ChainError(f"drive node {drive.id} ({drive.joint}): PDO set-up failed: {err}") from None
        # the cyclic frames by COB-ID, packed here: the mappings above fix their layout
        self._tpdo_of[node.tpdo[1].cob_id & 0x7FF] = drive.id
        self.network.subscribe(node.tpdo[1].cob_id & 0x7FF, self._on_tpdo)
        self._rpdo_cob[drive.id] = (node.rpdo[1].cob_id & 0x7FF, node.rpdo[2].cob_id & 0x7FF)

    def _on_tpdo(self, cob_id: int, data: bytearray, timestamp: float) -> None:
        """TPDO1 (statusword U16, position actual I32) of a drive, from the network's thread."""
        node_id = self._tpdo_of.get(cob_id)
        if node_id is None or len(data) != 6:
            return
        statusword, position = _TPDO1.unpack(bytes(data))
        with self._cycle:
            self._received[node_id] = (statusword, position)
            self._tpdos_this_cycle[node_id] = self._tpdos_this_cycle.get(node_id, 0) + 1
            self._cycle.notify_all()

    def _enable(self, drive: DriveWiring) -> None:
        for controlword, state in ((0x06, State.READY_TO_SWITCH_ON), (0x07, State.SWITCHED_ON),
                                   (0x0F, State.OPERATION_ENABLED)):
            self._sdo_write(drive, "Controlword", controlword)
            word = self._sdo_read(drive, "Statusword")
            if cia402.state_of(word) != state:
                raise ChainError(f"drive node {drive.id} ({drive.joint}): controlword 0x{controlword:02X} left it "
                                 f"in {cia402.state_of(word)} (statusword 0x{word:04X}), not {state.value}")

    def _configure(self) -> None:
        for drive in self.servos:
            self._configure_drive(drive)
        for drive in self.servos:
            self.nodes[drive.id].nmt.state = "OPERATIONAL"
        self._configured = True

    def _activate(self) -> None:
        for drive in self.servos:
            self._enable(drive)
        self.meter.take()  # the bus load counts the run's control periods, not the set-up
        self._loads.clear()
        self._last_take = time.monotonic()
        with self._emcy_lock:  # a fault during the set-up failed the enable sequence already
            self._emergencies.clear()
            self._nmt_states.clear()  # the set-up's pre-operational heartbeats are not the run's

    def _controlwords(self, controlword: int) -> bool:
        """RPDO1 to every drive: ``controlword`` and target velocity 0; then the controller's heartbeat."""
        if self.network is None or not self._configured:
            return False
        ok = True
        for drive in self.servos:
            velocity_cob, _ = self._rpdo_cob[drive.id]
            ok &= self._transmit(lambda c=velocity_cob: self.network.send_message(c, _RPDO1.pack(controlword, 0)))
        return ok & self._transmit(self._heartbeat)

    def _stop_all_at_once(self) -> set[int]:
        """The fast safe stop, no SDO: quick stop (controlword 0x02) to every drive through its RPDO1,
        the quick stop's ramp watched in the TPDO1 statuswords (at most :attr:`quick_stop_wait`),
        then disable voltage (0x00), each drive confirmed by its next statusword (switch on disabled;
        a drive in fault is off already). A bus on which no drive answers a SYNC is unreachable:
        :attr:`port_lost`, and the one-by-one confirmations by SDO are not tried. What a drive does
        when the controller is gone without this: its consumer heartbeat (0x1016) faults it (0x8130)
        after the armed time, which switches its power stage off. A drive whose heartbeat says it is
        not NMT Operational (an NMT Stop from another node, a reset) takes no PDO and no SDO: it is
        sent NMT Start first, whatever ``restart_stopped_nodes`` says, so that the stop reaches it
        (stopped, it would keep its last target until its heartbeat consumer runs out)."""
        if self.network is None or not self._configured:
            return set()
        off = (State.SWITCH_ON_DISABLED, State.FAULT)
        unreachable = sorted(self.not_operational())
        if unreachable:
            log.warning("canopen chain: node(s) %s not operational: NMT Start, so that the safe stop reaches them",
                        unreachable)
            self.restart_nodes(unreachable)
        self._controlwords(0x02)  # quick stop
        deadline = time.monotonic() + self.quick_stop_wait
        answered = self._sync_cycle(STOP_ANSWER_TIMEOUT)
        if not answered:
            self._unreachable = "no drive answered a SYNC during the safe stop"
            log.error("canopen chain: %s: the bus or the drives are gone", self._unreachable)
            return set()
        while (any(cia402.state_of(word) == State.QUICK_STOP_ACTIVE for word, _ in answered.values())
               and time.monotonic() < deadline):
            answered = self._sync_cycle(STOP_ANSWER_TIMEOUT) or answered
        self._controlwords(0x00)  # disable voltage
        confirmed = self._sync_cycle(STOP_ANSWER_TIMEOUT) or {}
        return {node for node, (word, _) in confirmed.items() if cia402.state_of(word) in off}

    @property
    def port_lost(self) -> str | None:
        if self._unreachable:
            return self._unreachable
        return super().port_lost

    def _stop_servo(self, drive: DriveWiring) -> bool:
        if self._unreachable:  # no SDO can get through either: not tried, the report says why
            return False
        self._transmit(self._heartbeat)  # the other drives' watchdogs keep hearing us meanwhile
        return self._stop_drive(drive)

    def _after_stop(self, drive: DriveWiring) -> None:
        if self._heartbeat_ms and not self._unreachable:
            try:
                self._sdo_write(drive, "Consumer heartbeat time", 0, sub=1)
            except Exception:
                log.warning("canopen chain: node %d is off, but its heartbeat consumer could not be cleared",
                            drive.id)

    def _incomplete_stop(self, failed: list[int]) -> str:
        why = f": {self._unreachable}" if self._unreachable else ""
        return f"drive(s) {failed} could not be confirmed disabled{why}"

    def _stop_drive(self, drive: DriveWiring) -> bool:
        """Quick stop (the drive ramps down on its quick stop deceleration and, by its option code,
        ends in switch on disabled), then disable voltage; True once the statusword confirms the
        torque off (switch on disabled; a drive in fault has it off already)."""
        off = (State.SWITCH_ON_DISABLED, State.FAULT)
        if cia402.state_of(self._sdo_read(drive, "Statusword")) in off:
            return True
        self._sdo_write(drive, "Controlword", 0x02)  # quick stop
        deadline = time.monotonic() + self.quick_stop_wait
        while cia402.state_of(self._sdo_read(drive, "Statusword")) == State.QUICK_STOP_ACTIVE:
            if time.monotonic() > deadline:
                break
            time.sleep(0.005)
        self._sdo_write(drive, "Controlword", 0x00)  # disable voltage
        return cia402.state_of(self._sdo_read(drive, "Statusword")) in off

    # --- watchdog and faults -------------------------------------------------------------------
    def arm_watchdog(self, seconds: float) -> None:
        """Each drive stops by itself (fault 0x8130) when the controller's heartbeat is missing this long."""
        self._heartbeat_ms = max(1, min(0xFFFF, round(seconds * 1000)))
        for drive in self.servos:
            self._sdo_write(drive, "Consumer heartbeat time", (self.wiring.controller_node << 16) | self._heartbeat_ms,
                            sub=1)
        self._transmit(self._heartbeat)  # the drives watch from this one on

    def _faulted(self) -> dict[int, int]:
        """Node -> error code of every drive whose last statusword reports a fault, confirmed by an SDO
        read of its Error code. A code of 0 confirms nothing (a statusword that was not the drive's, or
        a glitch): counted in ``unconfirmed_faults``, not a fault. A read that gets no answer is a
        communication fault (:meth:`communication_faults`), asked again at the next poll."""
        faults = {}
        self._sdo_failures = {}
        for drive in self.servos:
            word = self._statusword.get(drive.id, 0)
            if cia402.state_of(word) in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                try:
                    code = self._sdo_read(drive, "Error code")
                except ChainError as err:
                    self._sdo_failures[drive.id] = str(err)
                    continue
                if code == 0:
                    self.unconfirmed_faults += 1
                    log.warning("canopen chain: node %d's statusword 0x%04X says fault, its Error code says none",
                                drive.id, word)
                    continue
                faults[drive.id] = code
        return faults

    def communication_faults(self) -> dict[int, str]:
        return dict(self._sdo_failures)

    def second_producers(self) -> list[int]:
        """Nodes whose TPDO1 came more than once a SYNC cycle, two cycles running, or whose
        heartbeat came more often than one producer sends it (:data:`HEARTBEAT_WINDOW`)."""
        return sorted(set(self._duplicated) | set(self._doubled_beats))

    def not_enabled(self) -> dict[int, str]:
        """Drives whose statusword of the last SYNC is not Operation Enabled (nor a fault), by state."""
        if not self._torque:
            return {}
        out = {}
        for drive in self.servos:
            word = self._statusword.get(drive.id)
            if word is None:
                continue
            state = cia402.state_of(word)
            if state is None:
                out[drive.id] = f"statusword 0x{word:04X}"
            elif state not in (State.OPERATION_ENABLED, State.FAULT, State.FAULT_REACTION_ACTIVE):
                out[drive.id] = str(state.value)
        return out

    def hardware_errors(self) -> dict[int, int]:
        return {node: code for node, code in self._faulted().items() if code != HEARTBEAT_FAULT}

    def emergencies(self) -> dict[int, int]:
        """Node -> error code of every EMCY received since the last call (a heartbeat fault, 0x8130,
        is the watchdog's: see :meth:`expired_watchdogs`)."""
        with self._emcy_lock:
            taken, self._emergencies = self._emergencies, {}
        return {node: code for node, code in taken.items() if code != HEARTBEAT_FAULT}

    def lost_nodes(self) -> list[int]:
        """Drives whose heartbeat has not been heard for NODE_LOST_AFTER periods (after start())."""
        limit = NODE_LOST_AFTER * DRIVE_HEARTBEAT_MS / 1000.0
        return sorted(node for node, ticks in self._ticks_silent.items() if ticks * self.dt > limit + 1e-9)

    def _count_heartbeats(self) -> None:
        """One read = one control period: a drive whose count has not moved is one tick more silent."""
        with self._emcy_lock:
            heard = dict(self._heartbeats_heard)
        for drive in self.servos:
            count = heard.get(drive.id, 0)
            if count != self._heartbeats_seen.get(drive.id):
                self._heartbeats_seen[drive.id] = count
                self._ticks_silent[drive.id] = 0
            else:
                self._ticks_silent[drive.id] = self._ticks_silent.get(drive.id, 0) + 1
        self._doubled_beats = self._count_beats_per_window(heard)

    def _count_beats_per_window(self, heard: dict[int, int]) -> list[int]:
        """Nodes that sent more heartbeats over the last :data:`HEARTBEAT_WINDOW` than one producer
        can: the window's length is the longer of its reads x the control period and the wall
        time (a fast lockstep run or a stalled loop never makes one producer look like two)."""
        self._reads += 1
        now = time.monotonic()
        samples = self._beat_samples
        samples.append((self._reads, now, heard))
        while len(samples) > 2 and max((self._reads - samples[1][0]) * self.dt,
                                       now - samples[1][1]) >= HEARTBEAT_WINDOW:
            samples.popleft()
        reads, then, before = samples[0]
        elapsed = max((self._reads - reads) * self.dt, now - then)
        if not self._configured or elapsed < 0.5 * HEARTBEAT_WINDOW:
            return []
        bound = DOUBLED_BEATS * elapsed / (DRIVE_HEARTBEAT_MS / 1000.0) + 2
        return sorted(node for node, count in heard.items()
                      if node in self.nodes and count - before.get(node, 0) > bound)

    def bus_summary(self) -> dict[str, Any]:
        """The wire's figures for the run summary: bitrate, frames, error frames, and the wire time
        of each control period's frames as a fraction of the period (mean and peak; a tick that
        ran long counts its real length)."""
        loads = self._loads
        return {"can_bitrate": self.wiring.bitrate, "can_frames": self.meter.frames,
                "can_error_frames": self.meter.error_frames,
                "can_communication_emcys": self.communication_emergencies,
                "can_unconfirmed_faults": self.unconfirmed_faults,
                # datagrams on a loopback group that were not frames (snake_hil_loopback skips them)
                "can_rejected_datagrams": self._rejected_datagrams(),
                "can_bus_load_mean": round(float(np.mean(loads)), 4) if loads else None,
                "can_bus_load_peak": round(float(np.max(loads)), 4) if loads else None}

    def expired_watchdogs(self) -> list[int]:
        return [node for node, code in self._faulted().items() if code == HEARTBEAT_FAULT]

    def rearm_watchdog(self, ids: list[int]) -> None:
        """Fault reset and enable again the drives that lost the heartbeat; goals restart where they are."""
        for drive in self.servos:
            if drive.id in ids:
                self._sdo_write(drive, "Controlword", 0x00)
                self._sdo_write(drive, "Controlword", 0x80)  # fault reset
                # targets where the joint is before it is enabled: no jump to a goal from before the fault
                self._sdo_write(drive, "Target velocity", 0)
                self._sdo_write(drive, "Target position", self._sdo_read(drive, "Position actual value"))
                self._enable(drive)

    # --- per tick ------------------------------------------------------------------------------
    def _angle(self, drive: DriveWiring, counts: int) -> float:
        return drive.direction * (counts - drive.zero) * 2.0 * math.pi / (drive.counts_per_rev * drive.gear_ratio)

    def _counts(self, drive: DriveWiring, angle: float) -> int:
        return round(drive.zero + drive.direction * angle * drive.counts_per_rev * drive.gear_ratio / (2.0 * math.pi))

    def _counts_per_second(self, drive: DriveWiring, rate: float) -> int:
        cap = speed_cap(self.limits.max_speed, 2.0 * math.pi / (drive.counts_per_rev * drive.gear_ratio))
        counts = round(drive.direction * rate * drive.counts_per_rev * drive.gear_ratio / (2.0 * math.pi))
        return max(-cap, min(cap, counts))

    def _transmit(self, send: Any) -> bool:
        try:
            send()
        except Exception as err:
            self._port_errors += 1
            self.last_port_error = f"{type(err).__name__}: {err}"
            log.warning("canopen chain: sending on %s failed: %s", self.url, self.last_port_error)
            notifier = getattr(self.network, "notifier", None)
            if notifier is not None and getattr(notifier, "exception", None) is not None:
                # one bad frame received would otherwise fail every later send (canopen re-raises it)
                log.warning("canopen chain: receiving on %s failed: %s", self.url, notifier.exception)
                notifier.exception = None
            return False
        self._port_errors = 0
        return True

    def _read_joints(self) -> RawReading:
        """One SYNC and the TPDO1 of every drive; before :meth:`start` has set the PDOs up, each
        position by SDO."""
        if not self._configured:
            return self._read_by_sdo()
        received = self._sync_cycle(self.tpdo_timeout)
        if received is None:
            return RawReading(None, len(self.servos))
        wanted = {d.id for d in self.servos}
        # after the TPDOs: every frame queued before the SYNC has been handled (a lockstep run's
        # heartbeats are counted on the same tick every time)
        # the frames of the period that ends here, over its length: a control period, or the wall
        # time since the last read when a tick ran long; on the run's own clock (lockstep) the
        # period is dt whatever the wall time (a loaded machine's long tick is not a longer period)
        now = time.monotonic()
        period = self.dt if self.run_clock is not None else max(self.dt, now - self._last_take)
        self._loads.append(self.meter.take() / period)
        self._last_take = now
        self._count_heartbeats()
        for node_id, (word, _) in received.items():
            self._statusword[node_id] = word
        missing = wanted - set(received)
        if missing:
            return RawReading(None, len(missing))
        return RawReading(np.array([self._angle(d, received[d.id][1]) for d in self.servos]))

    def _sync_cycle(self, timeout: float) -> dict[int, tuple[int, int]] | None:
        """One SYNC and the TPDO1s that answer it within ``timeout``: node -> (statusword, position);
        None if the SYNC could not be sent."""
        with self._cycle:
            self._received.clear()
            # a synchronous TPDO is sent once a SYNC: more frames of one between two SYNCs mean a
            # second producer of its COB-ID (two drives with one node ID, a tool sending them)
            # -- in two cycles running: one TPDO that came late, after the next SYNC, is not one
            counted, self._tpdos_this_cycle = self._tpdos_this_cycle, {}
            self._doubled_streak = {node: self._doubled_streak.get(node, 0) + 1
                                    for node, count in counted.items() if count > 1}
            self._duplicated = sorted(node for node, streak in self._doubled_streak.items() if streak >= 2)
        if self.network is None or not self._transmit(self.network.sync.transmit):
            return None
        wanted = {d.id for d in self.servos}
        deadline = time.monotonic() + timeout
        with self._cycle:
            while not wanted <= set(self._received):
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cycle.wait(left)
            return dict(self._received)

    def _read_by_sdo(self) -> RawReading:
        try:
            counts = {d.id: self._sdo_read(d, "Position actual value") for d in self.servos}
        except ChainError as err:
            log.warning("canopen chain: %s", err)
            return RawReading(None, len(self.servos))
        return RawReading(np.array([self._angle(d, counts[d.id]) for d in self.servos]))

    def _send(self, command: JointCommand) -> bool:
        """RPDOs with every drive's target (velocity, or position for position-commanded yaw joints),
        then the controller's heartbeat."""
        self.yaw_goal_sent = command.yaw_goal
        if self.network is None or not self._configured:  # no PDOs before start()
            return False
        ok = True
        rates = (list(zip(self.yaw, command.yaw_rate, strict=True))
                 + list(zip(self.pitch, command.pitch_rate, strict=True)))
        for k, (drive, rate) in enumerate(rates):
            velocity_cob, position_cob = self._rpdo_cob[drive.id]
            if k < len(self.yaw) and self.yaw_command == "position":
                target = _clamp_i32(self._counts(drive, float(command.yaw_goal[k])))
                ok &= self._transmit(lambda c=position_cob, t=target: self.network.send_message(c, _RPDO2.pack(t)))
            controlword = 0x0F if self._torque else 0x00
            velocity = _clamp_i32(self._counts_per_second(drive, float(rate)))
            ok &= self._transmit(lambda c=velocity_cob, w=controlword, v=velocity:
                                 self.network.send_message(c, _RPDO1.pack(w, v)))
        ok &= self._transmit(self._heartbeat)
        return ok

    def describe(self) -> list[str]:
        """Every drive's device type and position by SDO, torque untouched."""
        types = self.check()
        lines = [f"{len(types)} CiA 402 drives answer on {self.url} ({self.wiring.source})"]
        for drive in self.servos:
            counts = self._sdo_read(drive, "Position actual value")
            lines.append(f"  node {drive.id:>3} {drive.joint:<7} device type 0x{types[drive.id]:08X}  "
                         f"angle {self._angle(drive, counts):+.4f} rad")
        return lines

    def _heartbeat(self) -> None:
        self.network.send_message(0x700 + self.wiring.controller_node, bytes([_OPERATIONAL]))


#: the cyclic PDOs as this client maps them: TPDO1 statusword + position, RPDO1 controlword + velocity, RPDO2 position
_TPDO1, _RPDO1, _RPDO2 = struct.Struct("<Hi"), struct.Struct("<Hi"), struct.Struct("<i")


def _clamp_i32(value: int) -> int:
    return max(-(1 << 31), min((1 << 31) - 1, value))


class _RunTime:
    """A trace's time on the run's clock (lockstep's virtual time): from the wall-clock time the
    trace began, the tick's run time plus the wall time since the tick began squeezed into the tick
    (``x dt / (x + dt)``: about x for the few ms a tick's frames take, never into the next tick).
    Every frame of control tick k is so stamped within [k dt, (k + 1) dt), in the order it passed;
    the set-up before the first tick, within [0, dt). Its times keep the frames' order, not their
    spacing in wall time."""

    def __init__(self, clock: Any, dt: float) -> None:
        self._clock, self._dt = clock, dt
        self._epoch = time.time()
        self._tick = -math.inf
        self._tick_began = 0.0

    def __call__(self) -> float:
        run_time, wall = float(self._clock.now()), time.monotonic()
        if run_time != self._tick:
            self._tick, self._tick_began = run_time, wall
        since = wall - self._tick_began
        return self._epoch + run_time + since * self._dt / (since + self._dt)


class _SerialTrace:
    """A python-can log writer fed from two threads (the notifier's and the sender's), one frame at
    a time: the writers' text files are not thread-safe. Every frame is stamped here, on one clock
    for both directions (``clock``: the wall clock, or the run's: :class:`_RunTime`), never earlier
    than the frame written before it, so the file's times never go backwards. Until a writer is
    attached (the run folder exists) and a tap given (the recording's sink, or None), the frames are
    kept (``keep``), so both start at the bus's opening. The tap gets each frame as ("tx"/"rx",
    packed bytes). One bus, one channel: a frame's channel name is not written, or ASC and BLF
    would make a channel number of its trailing digits."""

    #: frames kept before a writer is attached (a chain opened but never run stays small)
    KEPT = 20_000

    def __init__(self, writer: Any, clock: Callable[[], float], keep: bool) -> None:
        self._writer = writer
        self._clock = clock
        self._lock = threading.Lock()
        self._kept: list[Any] = []
        self._keeping = keep
        self._sink: Callable[[tuple[str, bytes]], None] | None = None
        self._tapped = False  # a tap (or None) was given: the kept frames went to it
        self._last = -math.inf

    def attach(self, writer: Any) -> None:
        with self._lock:
            self._writer = writer
            for message in self._kept:
                writer.on_message_received(message)
            self._forget_kept()

    def tap(self, sink: Callable[[tuple[str, bytes]], None] | None) -> None:
        with self._lock:
            self._sink = sink
            if sink is not None and not self._tapped:
                for message in self._kept:
                    sink(_piece(message))
            self._tapped = True
            self._forget_kept()

    def _forget_kept(self) -> None:
        if self._writer is not None and self._tapped:
            self._kept, self._keeping = [], False

    def frame(self, message: Any, rx: bool) -> None:
        message = copy.copy(message)
        message.channel = None
        message.is_rx = rx
        with self._lock:
            self._last = message.timestamp = max(float(self._clock()), self._last)
            if self._writer is not None:
                self._writer.on_message_received(message)
            if self._sink is not None:
                self._sink(_piece(message))
            if self._keeping and len(self._kept) < self.KEPT:
                self._kept.append(message)

    def on_message_received(self, message: Any) -> None:
        self.frame(message, rx=bool(message.is_rx))

    def __call__(self, message: Any) -> None:
        self.on_message_received(message)

    def on_error(self, exc: Exception) -> None:
        log.warning("canopen chain: trace: %s", exc)

    def stop(self) -> None:
        with self._lock:
            if self._writer is not None:
                self._writer.stop()


def _listen_first(notifier: Any, listener: Any) -> None:
    """Put ``listener`` before the notifier's others (canopen's dispatch among them): a received
    frame is then traced before the SDO client or the chain it answers wakes up and sends the next
    one, so the trace's order is the exchange's (appended last, a reply was traced after the next
    request on a loaded machine, and the replay took it for an answer to that one). A new list,
    not an insert: the notifier's thread may be going through the old one."""
    notifier.listeners = [listener, *notifier.listeners]


def _piece(message: Any) -> tuple[str, bytes]:
    """A python-can message as a recording's piece: its direction and its packed frame."""
    return ("rx" if message.is_rx else "tx", pack_frame(
        message.arbitration_id, bytes(message.data), message.is_extended_id, message.is_remote_frame,
        message.is_error_frame, message.dlc))


class _MeteredBus:
    """The network's bus: every frame it sends counts its wire time and, once a trace records,
    goes to the trace too (as transmitted)."""

    def __init__(self, bus: Any, meter: BusLoadMeter) -> None:
        self._bus = bus
        self._meter = meter
        self.trace: Any = None

    def send(self, message: Any, timeout: float | None = None) -> None:
        with contextlib.suppress(ValueError):  # a frame the timing model cannot size still goes out
            self._meter.add(message)
        if self.trace is not None:
            self.trace.frame(message, rx=False)  # logged before it goes: a reply never precedes its request
        self._bus.send(message, timeout)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._bus, name)


class _MeterListener:
    """Counts the wire time of every frame received (error frames included). Never raises: an
    exception in a listener would end the notifier's thread, and every frame after it unheard."""

    def __init__(self, meter: BusLoadMeter) -> None:
        self._meter = meter
        self._warned = False

    def on_message_received(self, message: Any) -> None:
        try:
            self._meter.add(message)
        except Exception as err:  # a frame the timing model cannot size (e.g. an 11-bit ID past 0x7FF)
            if not self._warned:
                self._warned = True
                log.warning("canopen chain: a received frame is left out of the bus load: %s", err)

    def __call__(self, message: Any) -> None:
        self.on_message_received(message)

    def on_error(self, exc: Exception) -> None:
        pass

    def stop(self) -> None:
        pass


def _notifier(network: Any, bus: Any) -> Any:
    """A python-can notifier that dispatches a bus's frames to the network (as connect() does)."""
    import can

    return can.Notifier(bus, network.listeners, 0.05)  # its thread notices a stop within 50 ms
