"""The controller's mocap source against the emulator fed by the plant, and via the plugin fixture."""

import time

import numpy as np
import pytest

from snake_hil.robot.mocap import MocapClientConfig, MocapSource


@pytest.mark.snake_hil_mocap(rate=200.0, version="4.1")
def test_plugin_fixture_streams_a_settable_pose(natnet_server) -> None:
    natnet_server.pose.set_pose((0.5, -0.1, 1.0))
    config = MocapClientConfig(command_port=natnet_server.command_port, data_port=natnet_server.data_port)
    with MocapSource(config) as source:
        deadline = time.monotonic() + 3
        while source.latest().w is None and time.monotonic() < deadline:
            time.sleep(0.01)
        np.testing.assert_allclose(source.latest().w, [0.5, -0.1, 1.0], atol=4e-3)  # default noise


def test_head_pose_of_the_plant_reaches_the_controller() -> None:
    pytest.importorskip("pybullet")
    from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
    from snake_hil.emulator.natnet.sources import PlantHeadSource
    from snake_hil.sim.urdf import SnakeUrdfParams
    from snake_hil.sim.world import SnakePlant

    offset = (-0.04, 0.0, 0.03)
    with SnakePlant(SnakeUrdfParams(6)) as plant:
        q = np.array([0.2, -0.3, 0.7, 0.3, -0.2, 0.1, 0.0, -0.3])
        plant.reset(q)
        server = NatNetServer(MocapConfig(command_port=0, data_port=0, offset=offset, position_noise=0.0,
                                          yaw_noise=0.0), PlantHeadSource(plant)).start()
        try:
            config = MocapClientConfig(command_port=server.command_port, data_port=server.data_port, offset=offset)
            with MocapSource(config) as source:
                deadline = time.monotonic() + 3
                while source.latest().w is None and time.monotonic() < deadline:
                    time.sleep(0.01)
                sample = source.latest()
                np.testing.assert_allclose(sample.w, plant.head_pose(), atol=1e-6)
                assert sample.age < 0.1
        finally:
            server.stop()


def _frame(x: float, number: int) -> bytes:
    """A frame of rigid body 1 at (x, 0, 0), made by the emulator's frame maker (Z up, no noise)."""
    from snake_hil.clock import WallClock
    from snake_hil.emulator.natnet.server import FrameMaker, MocapConfig

    maker = FrameMaker(MocapConfig(up_axis="z", position_noise=0.0, yaw_noise=0.0), WallClock())
    maker.frame = number
    return maker.make(np.array([x, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]), time.monotonic())[0]


def _handshaken(frame_port: str, announced: int = 1511) -> MocapSource:
    """A source that has its SERVERINFO (announcing ``announced``) from the server at 127.0.0.1:1510."""
    from snake_hil.wire import natnet

    source = MocapSource(MocapClientConfig(up_axis="z", frame_port=frame_port))
    source.server_address = ("127.0.0.1", 1510)
    source.feed(natnet.server_info((4, 0), 10_000_000, announced, False), ("127.0.0.1", 1510))
    return source


def test_frames_come_only_from_the_announced_data_port_by_default(caplog) -> None:
    source = _handshaken("announced")
    source.feed(_frame(5.0, 1), ("127.0.0.1", 40000))  # a forger before any real frame
    assert source.latest().w is None
    assert source.rejected == 1
    assert "not the data port 1511 that SERVERINFO announced" in caplog.text
    source.feed(_frame(0.5, 2), ("127.0.0.1", 1511))
    np.testing.assert_allclose(source.latest().w[:2], [0.5, 0.0], atol=1e-9)
    source.feed(_frame(5.0, 3), ("127.0.0.1", 40000))
    assert source.rejected == 2


def test_frame_port_first_pins_one_port_and_refuses_even_the_announced_one_after() -> None:
    source = _handshaken("first")
    source.feed(_frame(0.5, 1), ("127.0.0.1", 36000))  # the emulator's ephemeral data socket
    np.testing.assert_allclose(source.latest().w[:2], [0.5, 0.0], atol=1e-9)
    for forged_from in (1511, 40000):  # the announced port is free in --unicast-to both: anyone may bind it
        source.feed(_frame(5.0, 10), ("127.0.0.1", forged_from))
    assert source.rejected == 2
    np.testing.assert_allclose(source.latest().w[:2], [0.5, 0.0], atol=1e-9)
    source.feed(_frame(0.6, 2), ("127.0.0.1", 36000))
    np.testing.assert_allclose(source.latest().w[:2], [0.6, 0.0], atol=1e-9)
