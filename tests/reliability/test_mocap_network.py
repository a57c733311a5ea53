"""Probe items 5 and 6: the mocap client reaches a host that is not on loopback, and only that host."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest

from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
from snake_hil.emulator.natnet.sources import ScriptedPose
from snake_hil.robot.mocap import FrameSequence, MocapClientConfig, MocapConnectError, MocapSource, local_address_for
from snake_hil.wire import natnet
from tests.reliability.conftest import wait_until

UNROUTED = "203.0.113.1"  # TEST-NET-3: only used for route lookups (a UDP connect sends nothing)


def non_loopback_address() -> str | None:
    """An IPv4 address of this machine that is not 127.x (its default interface's), if any."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((UNROUTED, 9))
        except OSError:
            return None
        address = str(probe.getsockname()[0])
    return None if address.startswith("127.") else address


def forged_frame(number: int, x: float = 5.0) -> bytes:
    body = natnet.RigidBodySample(1, (x, 0.025, 0.0), (0.0, 0.0, 0.0, 1.0))
    return natnet.frame_of_data((4, 0), number, (body,), natnet.FrameStamps(number / 120, 0, 0, 0))


@pytest.fixture
def streaming() -> Iterator[tuple[NatNetServer, MocapSource]]:
    pose = ScriptedPose("static")
    pose.set_pose([0.1, 0.2, 0.3])
    server = NatNetServer(MocapConfig(command_port=0, data_port=0, position_noise=0.0, yaw_noise=0.0), pose).start()
    source = MocapSource(MocapClientConfig(command_port=server.command_port)).connect()
    try:
        wait_until(lambda: source.latest().w is not None, "the first frame")
        yield server, source
    finally:
        source.close()
        server.stop()


def test_the_client_binds_the_interface_that_routes_to_the_host() -> None:
    address = non_loopback_address()
    if address is None:
        pytest.skip("this machine has no non-loopback IPv4 address")
    pose = ScriptedPose("static")
    pose.set_pose([0.4, -0.1, 0.2])
    server = NatNetServer(MocapConfig(host=address, command_port=0, data_port=0, position_noise=0.0,
                                      yaw_noise=0.0), pose).start()
    try:
        with MocapSource(MocapClientConfig(server=address, command_port=server.command_port)) as source:
            wait_until(lambda: source.latest().w is not None, f"frames from {address}")
            assert source.local_address == address  # today: bound to 127.0.0.1 whatever the host
            assert [client[0] for client in server.stats.clients] == [address]
            np.testing.assert_allclose(source.latest().w, [0.4, -0.1, 0.2], atol=1e-6)
    finally:
        server.stop()


def test_the_route_to_a_lab_host_chooses_a_real_interface_without_sending_anything() -> None:
    address = non_loopback_address()
    if address is None:
        with pytest.raises(MocapConnectError, match="no route to the mocap host"):
            local_address_for(UNROUTED)
    else:
        assert local_address_for(UNROUTED) == address
    assert local_address_for("127.0.0.1") == "127.0.0.1"
    with pytest.raises(MocapConnectError, match="unknown host"):
        local_address_for("no-such-host.invalid")


def test_an_explicit_interface_is_used() -> None:
    pose = ScriptedPose("static")
    with NatNetServer(MocapConfig(command_port=0, data_port=0), pose) as server, \
            MocapSource(MocapClientConfig(command_port=server.command_port, local="127.0.0.1")) as source:
        assert source.endpoint is not None
        assert source.endpoint[0] == "127.0.0.1"


def test_a_forged_frame_from_another_sender_is_ignored(streaming: tuple[NatNetServer, MocapSource]) -> None:
    _, source = streaming
    assert source.endpoint is not None
    before = source.latest().rejected
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger:  # same host, another port
        forger.bind(("127.0.0.1", 0))
        forger.sendto(forged_frame(2**31 - 1), source.endpoint)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger:  # another address
        forger.bind(("127.0.0.2", 0))
        forger.sendto(forged_frame(2**31 - 1), source.endpoint)
    wait_until(lambda: source.latest().rejected >= before + 2, "both forged frames refused")
    time.sleep(0.3)
    sample = source.latest()
    assert not sample.stale  # today: every genuine frame looked repeated -> mocap_stale -> safe stop
    np.testing.assert_allclose(sample.w, [0.1, 0.2, 0.3], atol=1e-6)  # not the forged x = 5 m


def test_a_restarted_server_is_followed(streaming: tuple[NatNetServer, MocapSource]) -> None:
    server, source = streaming
    port = server.command_port
    wait_until(lambda: source.latest().frame_number > 30, "some frames")
    numbers_before = source.latest().frame_number
    server.stop()
    pose = ScriptedPose("static")
    pose.set_pose([0.5, 0.5, 0.5])
    restarted = NatNetServer(MocapConfig(command_port=port, data_port=0, position_noise=0.0, yaw_noise=0.0),
                             pose).start()
    try:
        wait_until(lambda: np.allclose(source.latest().w, [0.5, 0.5, 0.5], atol=1e-6),
                   "frames of the restarted server (numbered from 0 again)")
        assert not source.latest().stale
        assert source.latest().frame_number < numbers_before
    finally:
        restarted.stop()


def test_frame_numbers_wrap_restart_and_ignore_a_single_outlier() -> None:
    sequence = FrameSequence(max_gap=1000, confirm=3)
    assert [sequence.accept(n) for n in (10, 11, 11, 9, 12)] == [True, True, False, False, True]
    assert sequence.accept(2**31 - 1) is False  # a single jump far ahead is an outlier
    assert [sequence.accept(n) for n in (13, 14)] == [True, True]  # ... and changes nothing
    wrap = FrameSequence()
    assert [wrap.accept(n) for n in (2**31 - 2, 2**31 - 1, -(2**31), -(2**31) + 1)] == [True] * 4
    restart = FrameSequence(confirm=3)
    assert all(restart.accept(n) for n in range(50_000, 50_010))
    assert [restart.accept(n) for n in (0, 1, 2, 3)] == [False, False, True, True]  # followed after 3 agree
    assert restart.restarts == 1
    frozen = FrameSequence()
    assert frozen.accept(7)
    assert not any(frozen.accept(7) for _ in range(10))  # a frozen stream is never news
