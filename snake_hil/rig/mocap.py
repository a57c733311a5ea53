"""The controller's motion-capture source: the unmodified ``natnet`` client -> planar head pose w.

Connects to a Motive host (or the emulator) by address, unicast or multicast, and keeps the
latest *valid* rigid-body pose as w = (x_h, y_h, theta_h), converted from the stream's up axis
and the rigid body's pivot offset from the head tip. A sample carries the frame's timestamp and
its age on the given clock; :meth:`MocapSource.latest` flags the source as stale when no valid
frame arrived within ``stale_after`` rather than silently reusing old data.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from snake_hil.clock import Clock, WallClock
from snake_hil.model.frames import planar_head_pose
from snake_hil.model.geometry import FloatArray


@dataclass(frozen=True)
class MocapSample:
    """The latest valid head pose and how fresh it is."""

    w: FloatArray | None  # None until a valid frame has arrived
    frame_number: int
    frame_timestamp: float  # Motive's software timestamp [s]
    received: float  # clock time of arrival [s]
    age: float  # now - received [s]
    stale: bool
    frames: int  # frames received so far (valid or not)
    invalid_frames: int


@dataclass(frozen=True)
class MocapClientConfig:
    server: str = "127.0.0.1"
    local: str = "127.0.0.1"
    command_port: int = 1510
    data_port: int = 1511
    multicast: bool = False
    multicast_group: str = "239.255.42.99"
    rigid_body_id: int = 1
    up_axis: str = "y"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    stale_after: float = 0.1
    connect_timeout: float = 5.0


class MocapSource:
    """Latest head pose from a NatNet stream (start with :meth:`connect`, end with :meth:`close`)."""

    def __init__(self, config: MocapClientConfig, clock: Clock | None = None,
                 on_frame: Callable[[int, float], None] | None = None) -> None:
        """``on_frame(frame_number, arrival time)`` is called for every frame of the body (diagnostics)."""
        from natnet import NatNetClient

        self.config = config
        self._listener = on_frame
        self.clock = clock or WallClock()
        self._client: Any = NatNetClient(server_ip_address=config.server, local_ip_address=config.local,
                                         multicast_address=config.multicast_group, command_port=config.command_port,
                                         data_port=config.data_port, use_multicast=config.multicast)
        self._lock = threading.Lock()
        self._w: FloatArray | None = None
        self._frame = -1
        self._timestamp = float("nan")
        self._received = float("-inf")
        self._frames = 0
        self._invalid = 0
        self._repeated = 0
        self._client.on_data_frame_received_event.handlers.append(self._on_frame)
        self.descriptions: Any = None
        self._client.on_data_description_received_event.handlers.append(self._on_descriptions)

    def connect(self) -> MocapSource:
        """Handshake (raises TimeoutError if the host does not answer) and start receiving."""
        try:
            self._client.connect(timeout=self.config.connect_timeout)
        except TimeoutError:
            raise TimeoutError(
                f"no NatNet server answered at {self.config.server}:{self.config.command_port} "
                f"within {self.config.connect_timeout} s"
            ) from None
        self._client.request_modeldef()
        self._client.run_async()
        return self

    def close(self) -> None:
        if self._client.running_asynchronously:
            self._client.stop_async()
        self._client.shutdown()

    def __enter__(self) -> MocapSource:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def server_info(self) -> Any:
        return self._client.server_info

    def _on_descriptions(self, descriptions: Any) -> None:
        self.descriptions = descriptions

    def _on_frame(self, frame: Any) -> None:
        now = self.clock.now()
        for body in frame.rigid_bodies:
            if body.id_num != self.config.rigid_body_id:
                continue
            if self._listener is not None:
                self._listener(frame.prefix.frame_number, now)
            with self._lock:
                self._frames += 1
                if not body.tracking_valid:
                    self._invalid += 1
                    return
                if frame.prefix.frame_number <= self._frame:
                    self._repeated += 1  # a frozen or replayed stream is no news: let the sample age
                    return
                self._w = planar_head_pose(np.array(body.pos), np.array(body.rot), self.config.up_axis,
                                           np.array(self.config.offset))
                self._frame = frame.prefix.frame_number
                self._timestamp = frame.suffix.timestamp
                self._received = now
            return

    def latest(self) -> MocapSample:
        now = self.clock.now()
        with self._lock:
            age = now - self._received
            return MocapSample(
                None if self._w is None else self._w.copy(), self._frame, self._timestamp, self._received, age,
                self._w is None or age > self.config.stale_after, self._frames, self._invalid,
            )
