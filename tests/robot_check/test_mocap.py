"""The lab's motion capture, checked through the unmodified natnet client only.

Runs against an emulated Motive by default, and against the lab's with
``SNAKE_HIL_MOCAP=<host>[:1510] pytest tests/robot_check`` (the head must be tracked as rigid
body 1, Y up, unicast).
"""

from __future__ import annotations

import itertools
import math
import os
import time

import pytest
from natnet import NatNetClient

from snake_hil.robot.mocap import local_address_for

RIGID_BODY = 1


@pytest.fixture
def frames(natnet_host: tuple[str, int]) -> list:
    host, command_port = natnet_host
    received: list = []
    client = NatNetClient(server_ip_address=host, local_ip_address=local_address_for(host, command_port),
                          command_port=command_port, use_multicast=False)
    client.on_data_frame_received_event.handlers.append(received.append)
    try:
        client.connect(timeout=5.0)
        client.run_async()
        assert client.server_info is not None
        assert client.server_info.nat_net_protocol_version.major in (3, 4)
        time.sleep(1.0)
    finally:
        client.shutdown()  # joins natnet's (non-daemon) threads
    return received


def test_the_host_streams_the_head_at_a_usable_rate(frames: list) -> None:
    # the lab's host must keep up with the 50 Hz controller; the emulated one on a shared machine
    # streams when it is scheduled (its rate is benchmarks/mocap.py's)
    least = 30 if os.environ.get("SNAKE_HIL_MOCAP") else 2
    assert len(frames) >= least, f"{len(frames)} frames in 1 s (the controller runs at 50 Hz)"
    numbers = [frame.prefix.frame_number for frame in frames]
    assert all(b > a for a, b in itertools.pairwise(numbers)), "frame numbers must increase"


def test_the_head_is_tracked_with_a_finite_pose(frames: list) -> None:
    bodies = [b for frame in frames for b in frame.rigid_bodies if b.id_num == RIGID_BODY]
    assert bodies, f"no rigid body {RIGID_BODY} in the stream"
    tracked = [b for b in bodies if b.tracking_valid]
    assert len(tracked) >= 0.9 * len(bodies), "the head is lost in more than 10 % of the frames"
    for body in tracked:
        assert all(math.isfinite(v) for v in (*body.pos, *body.rot))
        assert abs(math.hypot(*body.rot) - 1.0) < 1e-3  # a unit quaternion
