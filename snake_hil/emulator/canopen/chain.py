"""A chain of emulated CiA 402 drives on one python-can bus, served by a thread until stopped.

Any python-can interface carries it: ``virtual`` (in-process), ``udp_multicast`` (across processes
on this machine: loopback only, TTL 1 -- python-can's default group is link-local), or hardware.
The thread takes every frame off the bus and hands it to every drive (each keeps its own), and
ticks the drives' time (heartbeats, stops coming to rest) on the given clock.

Not modelled: bus timing (frames are delivered as fast as the interface carries them), error
frames, bus-off.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Iterable, Mapping, Sequence

from snake_hil.clock import Clock, WallClock
from snake_hil.emulator.canopen.drive import DriveBackend, DriveConfig, EmulatedDrive
from snake_hil.wire.canopen.protocol import HEARTBEAT_BASE, NMT_COB_ID

log = logging.getLogger(__name__)

__all__ = ["CanDriveChain"]

#: how long the serving thread waits for a frame before it ticks the drives [s]
POLL = 0.001
#: the drives' time advances at least this often while frames keep coming [s]
TICK = 0.001


class CanDriveChain:
    """Drives by node ID, served on ``bus`` (a python-can ``BusABC``) between start() and stop()."""

    def __init__(self, bus: object, configs: Sequence[DriveConfig], backends: Mapping[int, DriveBackend],
                 clock: Clock | None = None, tick_in_thread: bool = True) -> None:
        """``tick_in_thread``: the serving thread advances the drives' time on ``clock`` (off:
        :meth:`tick` does, e.g. in lockstep)."""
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
        self._pending_boot: list[tuple[int, bytes]] = []
        self._markers: dict[int, threading.Event] = {}
        self._routes: dict[int, list[EmulatedDrive]] = {}
        self._routes_version = -1
        self._last_tick = -1.0
        self.drives = {c.node_id: EmulatedDrive(c, backends[c.node_id], self._send) for c in configs}
        self._booting = False

    def _send(self, cob_id: int, data: bytes) -> None:
        import can

        if self._booting:  # boot-up messages of the construction go out when serving starts
            self._pending_boot.append((cob_id, data))
            return
        try:
            self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        except Exception as err:  # a full or closed bus must not stop the drives
            log.warning("canopen chain: cannot send 0x%03X: %s", cob_id, err)

    def start(self) -> CanDriveChain:
        if self._thread is None:
            self._stop.clear()
            for cob_id, data in self._pending_boot:
                self._send(cob_id, data)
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
                if (message is not None and not message.is_error_frame and not message.is_remote_frame
                        and not message.is_extended_id):  # CANopen's COB-IDs are 11-bit
                    self.frames_in += 1
                    data = bytes(message.data)
                    for drive in self._takers(message.arbitration_id):
                        drive.receive(message.arbitration_id, data)
                now = self.clock.now()
                if self.tick_in_thread and (message is None or now - self._last_tick >= TICK):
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

    def raise_fault(self, node_id: int, error_code: int = 0x1000) -> None:
        """Fault: the drive reports an error (EMCY) and stops into its fault state."""
        with self._lock:
            self.drive(node_id).raise_fault(error_code)
