"""A chain of emulated CiA 402 drives on one python-can bus, served by a thread until stopped.

Any python-can interface carries it: ``virtual`` (in-process), ``udp_multicast`` (across processes
on this machine: loopback only, TTL 1 -- python-can's default group is link-local), or hardware.
The thread takes every frame off the bus and hands it to the drives it is for, and ticks the
drives' time (heartbeats, stops coming to rest) on the given clock.

Bus timing (given a ``bitrate``): every frame on the wire, either way, occupies it for its
duration (:mod:`snake_hil.wire.canopen.timing`, its own stuff bits counted); :attr:`meter` adds
the wire time up. Served on the wall clock, a drive's frame leaves when the wire would have
carried it, behind the frames before it (a SYNC's TPDOs queue up as on a real bus); on a virtual
clock (lockstep) the time is only accounted. Faults on the wire: a frame filter (drop a drive's
frame before the controller's receive queue, or destroy it on the wire: an error frame, and the
drive sends it again at once, as a CAN controller does), error frames, and nodes cut off the
bus (bus-off: they neither hear nor send, but their own time runs on -- their heartbeat consumer
notices). Each node keeps a transmit error counter (ISO 11898-1: +8 per destroyed frame, -1 per
frame sent); past 255 it is bus-off until :meth:`set_off_bus` brings it back.

Not modelled: arbitration between the controller's and the drives' frames (a frame from the
bus is taken to hold the wire from its arrival: the sender did not wait for it), receive error
counters and the error-passive state, the bus-off recovery's 128 x 11 recessive bits (a node
comes back when the fault that sent it off ends). A paced frame's wait happens with the chain's
lock held (at low bitrates a fault's start may wait a few ms for it).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

from snake_hil.clock import Clock, WallClock
from snake_hil.emulator.canopen.drive import DriveBackend, DriveConfig, EmulatedDrive
from snake_hil.wire.canopen.protocol import HEARTBEAT_BASE, NMT_COB_ID
from snake_hil.wire.canopen.timing import BusLoadMeter

log = logging.getLogger(__name__)

__all__ = ["CanDriveChain"]

#: how long the serving thread waits for a frame before it ticks the drives [s]
POLL = 0.001
#: the drives' time advances at least this often while frames keep coming [s]
TICK = 0.001
#: a paced frame may leave this much before the wire would have carried it [s]: the thread sleeps
#: only for a longer backlog. Each sleep costs a GIL hand-over (up to the 5 ms switch interval in
#: the plant process, whose physics thread is busy), so sleeping per frame at 1 Mbit/s would make
#: a SYNC's TPDOs far later than the wire does. The backlog still bounds what gets through to what
#: the wire carries, and at low bitrates a burst is spread as on the wire.
PACING_SLACK = 0.002

#: what a fault does to one of a drive's frames: "send", "drop", or "error" (destroyed on the wire)
FrameFilter = Callable[[int, int, bytes], str | bytes]
#: ISO 11898-1 fault confinement: a transmit error adds 8 to the node's transmit error counter, a
#: frame sent takes 1 off; past 255 the node is bus-off
TEC_ERROR, TEC_BUS_OFF = 8, 255
#: CiA 301 EMCY error code of a node back from bus-off
RECOVERED_FROM_BUS_OFF = 0x8140


class CanDriveChain:
    """Drives by node ID, served on ``bus`` (a python-can ``BusABC``) between start() and stop()."""

    def __init__(self, bus: object, configs: Sequence[DriveConfig], backends: Mapping[int, DriveBackend],
                 clock: Clock | None = None, tick_in_thread: bool = True, bitrate: int | None = None,
                 paced: bool | None = None) -> None:
        """``tick_in_thread``: the serving thread advances the drives' time on ``clock`` (off:
        :meth:`tick` does, e.g. in lockstep). ``bitrate`` [bit/s]: model the wire's timing
        (``paced``, by default when ``tick_in_thread``: on the wall clock; else only accounted);
        None: frames go as fast as the interface carries them."""
        import can

        if not isinstance(bus, can.BusABC):
            raise TypeError(f"bus must be a python-can bus, got {type(bus).__name__}")
        ids = [c.node_id for c in configs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"node IDs must be unique: {ids}")
        self.bus = bus
        self.clock = clock or WallClock()
        self.tick_in_thread = tick_in_thread
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_in = 0
        self._booting = True
        self._markers: dict[int, threading.Event] = {}
        self._routes: dict[int, list[EmulatedDrive]] = {}
        self._routes_version = -1
        self._last_tick = -1.0
        #: the longest time between two of the serving thread's ticks [s]: about POLL, more when the
        #: machine did not schedule the thread (a replay says so)
        self.longest_tick_gap = 0.0
        #: the wire time of every frame, either way (None: no timing model)
        self.meter = BusLoadMeter(bitrate) if bitrate else None
        self._paced = bool(bitrate) and (tick_in_thread if paced is None else paced)
        self._wire_free = 0.0  # perf_counter time the wire is free again
        self._answering_since: float | None = None  # perf_counter time the frame being handled came in
        #: fault hook: (node, COB-ID, data) of a drive's frame -> "send", "drop", "error" or the data
        #: to send in its place
        self.frame_filter: FrameFilter | None = None
        #: nodes cut off the bus (bus-off)
        self.off_bus: set[int] = set()
        #: each node's transmit error counter (frames destroyed on the wire raise it)
        self.transmit_errors: dict[int, int] = {}
        self._pending_boot: list[tuple[int, bytes, int]] = []
        self.drives = {c.node_id: EmulatedDrive(c, backends[c.node_id], self._sender(c.node_id)) for c in configs}
        self._booting = False

    def _sender(self, node_id: int) -> Callable[[int, bytes], None]:
        return lambda cob_id, data: self._send(cob_id, data, node_id)

    def _cut_off(self, node_id: int) -> bool:
        return node_id in self.off_bus

    def _send(self, cob_id: int, data: bytes, node_id: int) -> None:
        import can

        if self._booting:  # boot-up messages of the construction go out when serving starts
            self._pending_boot.append((cob_id, data, node_id))
            return
        if self._cut_off(node_id):
            return
        verdict = self.frame_filter(node_id, cob_id, data) if self.frame_filter is not None else "send"
        if isinstance(verdict, bytes):  # forged on the way
            data, verdict = verdict, "send"
        while verdict == "error":  # destroyed: every node flags it, and the sender tries again at once
            self._put(can.Message(is_error_frame=True, arbitration_id=0, data=b"", is_extended_id=False))
            self.transmit_errors[node_id] = self.transmit_errors.get(node_id, 0) + TEC_ERROR
            if self.transmit_errors[node_id] > TEC_BUS_OFF:
                log.warning("canopen chain: node %d is bus-off (transmit error counter %d)", node_id,
                            self.transmit_errors[node_id])
                self.off_bus.add(node_id)
                return
            verdict = self.frame_filter(node_id, cob_id, data) if self.frame_filter is not None else "send"
            if isinstance(verdict, bytes):
                data, verdict = verdict, "send"
        if verdict == "drop":
            return
        if self.transmit_errors.get(node_id):
            self.transmit_errors[node_id] -= 1
        self._put(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def _put(self, message: Any) -> None:
        self._occupy_wire(message)
        try:
            self.bus.send(message)
        except Exception as err:  # a full or closed bus must not stop the drives
            log.warning("canopen chain: cannot send %s: %s", message, err)

    def _occupy_wire(self, message: object) -> None:
        """Account the frame's wire time; paced, wait until the wire would have carried it."""
        if self.meter is None:
            return
        try:
            seconds = self.meter.add(message)
        except ValueError:  # a frame the timing model cannot size: not accounted
            return
        if not self._paced:
            return
        now = time.perf_counter()
        # queued when the drive made it (an answer: when its request came in), not when an
        # oversleeping thread gets to it -- a SYNC's TPDOs go back to back
        ready = self._answering_since if self._answering_since is not None else now
        self._wire_free = max(ready, self._wire_free) + seconds
        if self._wire_free - now > PACING_SLACK:
            time.sleep(self._wire_free - now - PACING_SLACK)

    def _arrival(self, message: object) -> float:
        """When a frame came in, on perf_counter: its receive timestamp (wall clock, stamped by the
        interface) if plausible, else now -- not when this thread got round to it."""
        now = time.perf_counter()
        stamp = getattr(message, "timestamp", 0.0) or 0.0
        arrived = stamp + now - time.time()
        return arrived if now - 0.5 < arrived <= now else now

    def send_error_frames(self, count: int) -> None:
        """Error frames on the wire (a node's error flags), e.g. before it goes bus-off."""
        import can

        with self._lock:
            for _ in range(count):
                self._put(can.Message(is_error_frame=True, arbitration_id=0, data=b"", is_extended_id=False))

    def start(self) -> CanDriveChain:
        if self._thread is None:
            self._stop.clear()
            for cob_id, data, node_id in self._pending_boot:
                self._send(cob_id, data, node_id)
            self._pending_boot.clear()
            self._thread = threading.Thread(target=self._serve, name="canopen-drives", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def __enter__(self) -> CanDriveChain:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def settle(self, timeout: float = 1.0) -> bool:
        """Wait until every frame sent to the drives so far has been handled (lockstep: the RPDOs of a
        tick take effect before the physics steps): a marker goes into the drives' receive queue
        behind them, and the serving thread signals when it reaches it. Needs a bus with a receive
        queue (python-can's virtual bus); elsewhere returns False at once."""
        import can

        queue = getattr(self.bus, "queue", None)
        if queue is None or self._thread is None:
            return False
        marker = can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False)
        reached = threading.Event()
        self._markers[id(marker)] = reached
        queue.put(marker)
        done = reached.wait(timeout)
        self._markers.pop(id(marker), None)
        return done

    def _serve(self) -> None:
        import can

        while not self._stop.is_set():
            try:
                message = self.bus.recv(timeout=POLL)
            except can.CanOperationError as err:  # one datagram it could not unpack: the bus goes on
                log.warning("canopen chain: a frame could not be received: %s", err)
                continue
            except Exception as err:  # the bus went away
                log.warning("canopen chain: receive failed: %s", err)
                return
            marker = self._markers.get(id(message)) if message is not None else None
            if marker is not None:
                marker.set()
                continue
            with self._lock:
                if message is not None and self.meter is not None:
                    # the sender did not wait for the wire: its frame holds it from now, and the
                    # drives' answers queue up behind it
                    try:
                        seconds = self.meter.add(message)
                    except ValueError:  # a frame the timing model cannot size (an 11-bit ID past 0x7FF)
                        seconds = 0.0
                    self._answering_since = self._arrival(message)
                    self._wire_free = max(self._wire_free, self._answering_since) + seconds
                if (message is not None and not message.is_error_frame and not message.is_remote_frame
                        and not message.is_extended_id):  # CANopen's COB-IDs are 11-bit
                    self.frames_in += 1
                    data = bytes(message.data)
                    for drive in self._takers(message.arbitration_id):
                        if not self._cut_off(drive.config.node_id):
                            drive.receive(message.arbitration_id, data)
                self._answering_since = None
                now = self.clock.now()
                if self.tick_in_thread and (message is None or now - self._last_tick >= TICK):
                    if self._last_tick >= 0:
                        self.longest_tick_gap = max(self.longest_tick_gap, now - self._last_tick)
                    self._last_tick = now
                    for drive in self.drives.values():
                        drive.tick(now)

    def tick(self, now: float) -> None:
        """Advance the drives' time to ``now`` (with ``tick_in_thread=False``: lockstep, where the
        drives' own transitions happen at the virtual clock's ticks, not at wall-clock polls)."""
        with self._lock:
            for drive in self.drives.values():
                drive.tick(now)

    def _takers(self, cob_id: int) -> Iterable[EmulatedDrive]:
        """The drives a frame is for: every drive for NMT and heartbeats, else those that listen to it
        (routes rebuilt when a drive's SYNC or RPDO COB-IDs may have changed)."""
        if cob_id == NMT_COB_ID or HEARTBEAT_BASE < cob_id <= HEARTBEAT_BASE + 127:
            return self.drives.values()
        version = sum(drive.routing_version for drive in self.drives.values())
        if version != self._routes_version:
            routes: dict[int, list[EmulatedDrive]] = {}
            for drive in self.drives.values():
                for listened in drive.listens_to():
                    routes.setdefault(listened, []).append(drive)
            self._routes, self._routes_version = routes, version
        return self._routes.get(cob_id, [])

    # --- handle for tests and fault injection ---------------------------------------------------
    def drive(self, node_id: int) -> EmulatedDrive:
        try:
            return self.drives[node_id]
        except KeyError:
            raise KeyError(f"no emulated drive with node ID {node_id} (nodes: {sorted(self.drives)})") from None

    def set_silent(self, node_id: int, silent: bool = True) -> None:
        """Fault: the node neither answers nor sends heartbeats."""
        with self._lock:
            self.drive(node_id).silent = silent

    def set_off_bus(self, node_ids: Iterable[int], off: bool = True) -> None:
        """Fault: the nodes are off the bus (bus-off): they neither hear nor send; their time runs on.
        Back (``off=False``, the bus-off recovery), a node starts with its error counter at 0 and
        reports EMCY 0x8140 (recovered from bus-off)."""
        with self._lock:
            for node_id in node_ids:
                drive = self.drive(node_id)
                if off:
                    self.off_bus.add(node_id)
                elif node_id in self.off_bus:
                    self.off_bus.discard(node_id)
                    self.transmit_errors[node_id] = 0
                    drive.report(RECOVERED_FROM_BUS_OFF)

    def raise_fault(self, node_id: int, error_code: int = 0x1000) -> None:
        """Fault: the drive reports an error (EMCY) and stops into its fault state."""
        with self._lock:
            self.drive(node_id).raise_fault(error_code)
