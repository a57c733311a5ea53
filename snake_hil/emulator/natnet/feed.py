"""NatNet datagrams handed to a client in this process, on a virtual clock (lockstep runs).

The emulator's :class:`~snake_hil.emulator.natnet.server.FrameMaker` makes the same datagrams
the UDP server sends -- SERVERINFO first, then FRAMEOFDATA with noise, dropouts, stamps and the
frame maker's latency -- and :class:`InProcessFrameFeed` gives them to the controller's mocap
source through its one entry point for datagrams (``feed(data, sender)``), so decoding, frame
sequencing and staleness are exactly those of a run on the wire. No sockets.
"""

from __future__ import annotations

from typing import Any

from snake_hil.clock import VirtualClock
from snake_hil.emulator.natnet.server import CLOCK_FREQUENCY, FrameMaker, MocapConfig
from snake_hil.emulator.natnet.sources import ScriptedPointer
from snake_hil.wire import natnet

IN_PROCESS = natnet.IN_PROCESS_SENDER


class InProcessFrameFeed:
    """Frames of a pose source (the plant's head) for a client that receives in process."""

    def __init__(self, pose: Any, config: MocapConfig, clock: VirtualClock, client: Any,
                 pointer: ScriptedPointer | None = None) -> None:
        """``pose(t)`` -> (tip position, quaternion) as it was at time ``t`` (at most the clock's now);
        ``client`` has ``feed(data, sender)``; ``pointer``: a second rigid body in every frame (its
        time counts from the clock's zero). Each frame is captured the frame maker's latency (and
        jitter) before it is handed over, so a client sees the pose of that long ago."""
        self.pose = pose
        self.pointer = pointer
        self.clock = clock
        self.maker = FrameMaker(config, clock)
        self.client = client
        self._queue: list[tuple[float, bytes]] = []
        self._last_capture = -float("inf")
        client.feed(natnet.server_info(config.protocol_version, CLOCK_FREQUENCY, 0, False), IN_PROCESS)

    def capture(self, at: float | None = None) -> None:
        """Make the frame that arrives at this instant and deliver every frame whose latency has passed
        (a fault's extra latency holds frames back). ``at``: this instant on the pose's own time
        (a lockstep plant's, when the clock runs ahead of it); default the clock's."""
        now = self.clock.now()
        delay = self.maker.delay()
        at = now if at is None else at
        captured = max(self._last_capture, at - delay)  # frames stay in order
        self._last_capture = captured
        tip, quaternion = self.pose(captured)
        others = self.pointer.bodies(captured) if self.pointer is not None else ()
        packet, _ = self.maker.make(tip, quaternion, now - (at - captured), others)
        self._queue.append((now + self.maker.extra_latency, packet))
        arrived = [p for t, p in self._queue if t <= now + 1e-12]
        self._queue = [(t, p) for t, p in self._queue if t > now + 1e-12]
        for datagram in arrived:
            self.client.feed(datagram, IN_PROCESS)
