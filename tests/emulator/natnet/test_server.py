"""The emulator through the unmodified natnet client on loopback, and against malformed input."""

import math
import socket
import struct
import time

import numpy as np
import pytest

from snake_hil.emulator.natnet.server import MocapConfig
from snake_hil.emulator.natnet.sources import ScriptedPose
from snake_hil.model.frames import from_stream, yaw_of
from snake_hil.wire import natnet
from tests.emulator.natnet.conftest import wait_for


@pytest.mark.parametrize("version", ["3.1", "4.0", "4.1"])
@pytest.mark.parametrize("multicast", [False, True])
def test_handshake_model_definitions_and_frame_rate(mocap_pair, version: str, multicast: bool) -> None:
    pose = ScriptedPose("static")
    pose.set_pose([0.3, -0.2, 0.4])
    _server, client, _ = mocap_pair(pose, version=version, multicast=multicast, rate=100.0, position_noise=0.0,
                                   yaw_noise=0.0)
    assert client.server_info.nat_net_protocol_version.major == int(version[0])
    assert wait_for(lambda: client.descriptions is not None)
    assert client.descriptions.rigid_bodies[0].name == "snake_head"
    assert wait_for(lambda: client.latest().frames > 5)
    first, t_first = client.latest().frames, time.monotonic()
    time.sleep(1.0)
    sample, t_last = client.latest(), time.monotonic()
    # paced to 100 Hz: never more frames than the wall clock allows (a loaded machine delivers fewer,
    # or a burst of at most ten it fell behind by); each frame stamped on the capture schedule
    assert 0 < sample.frames - first <= 100 * (t_last - t_first) + 11
    assert sample.frame_timestamp == pytest.approx(sample.frame_number / 100.0, abs=1e-9)
    assert not sample.stale
    np.testing.assert_allclose(sample.w, [0.3, -0.2, 0.4], atol=1e-6)


def test_dropouts_arrive_as_tracking_invalid_and_hold_the_pose(mocap_pair) -> None:
    pose = ScriptedPose("circle", speed=0.2)
    server, client, _ = mocap_pair(pose, rate=120.0)
    assert wait_for(lambda: client.latest().frames > 10)
    server.set_tracking(False)
    time.sleep(0.3)
    lost = client.latest()
    assert lost.stale  # no valid frame within 0.1 s
    assert lost.invalid_frames >= 20
    held = lost.w.copy()
    server.set_tracking(True)
    assert wait_for(lambda: not client.latest().stale)
    assert np.linalg.norm(client.latest().w[:2] - held[:2]) > 0.01  # moving again
    before = client.latest().invalid_frames
    server.drop_frames(12)
    assert wait_for(lambda: client.latest().invalid_frames >= before + 12)


@pytest.mark.slow
def test_noise_statistics_match_the_configuration(mocap_pair) -> None:
    pose = ScriptedPose("static")
    pose.set_pose([0.1, 0.2, 0.3])
    sigma_p, sigma_yaw = 0.002, math.radians(0.5)
    _server, client, _ = mocap_pair(pose, rate=240.0, position_noise=sigma_p, yaw_noise=sigma_yaw, up_axis="z", seed=7)
    samples = []
    last = -1
    deadline = time.monotonic() + 4.0
    while len(samples) < 400 and time.monotonic() < deadline:
        s = client.latest()
        if s.frame_number != last and s.w is not None:
            samples.append(s.w)
            last = s.frame_number
        time.sleep(0.001)
    w = np.array(samples)
    assert len(w) >= 300
    assert np.std(w[:, 0]) == pytest.approx(sigma_p, rel=0.2)
    assert np.std(w[:, 1]) == pytest.approx(sigma_p, rel=0.2)
    assert np.std(w[:, 2]) == pytest.approx(sigma_yaw, rel=0.2)
    assert np.mean(w[:, 0]) == pytest.approx(0.1, abs=3 * sigma_p / math.sqrt(len(w)) + 1e-4)


@pytest.mark.parametrize("up", ["y", "z"])
def test_planar_conversion_round_trips_with_offset(mocap_pair, up: str) -> None:
    pose = ScriptedPose("static")
    pose.set_pose([-0.4, 0.25, -2.5])
    offset = (-0.05, 0.01, 0.04)
    _server, client, _ = mocap_pair(pose, up_axis=up, offset=offset, position_noise=0.0, yaw_noise=0.0)
    assert wait_for(lambda: client.latest().w is not None)
    np.testing.assert_allclose(client.latest().w, [-0.4, 0.25, -2.5], atol=1e-6)
    # a client configured with the wrong up axis sees a different pose: the setting matters
    other = "z" if up == "y" else "y"
    _, wrong, _ = mocap_pair(pose, client_up=other, up_axis=up, offset=offset, position_noise=0.0, yaw_noise=0.0)
    assert wait_for(lambda: wrong.latest().w is not None)
    assert np.linalg.norm(wrong.latest().w - [-0.4, 0.25, -2.5]) > 0.01


def test_y_up_stream_of_a_yaw_is_a_rotation_about_y() -> None:
    from snake_hil.model.frames import to_stream, yaw_quaternion

    position, q = to_stream(np.array([1.0, 2.0, 0.0]), yaw_quaternion(0.8), "y")
    np.testing.assert_allclose(position, [1.0, 0.0, -2.0])
    np.testing.assert_allclose(q, [0.0, math.sin(0.4), 0.0, math.cos(0.4)], atol=1e-12)
    _back_p, back_q = from_stream(position, q, "y")
    assert yaw_of(back_q) == pytest.approx(0.8)


def test_no_frames_before_handshake_and_requests(mocap_pair) -> None:
    server, _client, _ = mocap_pair(rate=100.0)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    raw.settimeout(0.3)
    try:
        with pytest.raises(TimeoutError):
            raw.recvfrom(4096)  # no handshake: nothing
        target = ("127.0.0.1", server.command_port)
        raw.sendto(natnet.datagram(natnet.Message.REQUEST, b"FrameRate\x00"), target)
        message, payload = natnet.parse_header(raw.recvfrom(4096)[0])
        assert message == natnet.Message.RESPONSE
        assert struct.unpack("<f", payload)[0] == pytest.approx(100.0)
        raw.sendto(natnet.datagram(natnet.Message.REQUEST, b"NoSuchCommand\x00"), target)
        assert natnet.parse_header(raw.recvfrom(4096)[0])[0] == natnet.Message.UNRECOGNIZED_REQUEST
        raw.sendto(natnet.datagram(natnet.Message.ECHOREQUEST, struct.pack("<Q", 123456)), target)
        message, payload = natnet.parse_header(raw.recvfrom(4096)[0])
        assert message == natnet.Message.ECHORESPONSE
        assert struct.unpack("<QQ", payload)[0] == 123456
        raw.sendto(natnet.datagram(natnet.Message.KEEPALIVE, b"\x00"), target)
        with pytest.raises(TimeoutError):
            raw.recvfrom(4096)  # keepalives get no answer
    finally:
        raw.close()


def test_malformed_datagrams_never_stop_the_server(mocap_pair) -> None:
    server, client, _ = mocap_pair(rate=120.0)
    assert wait_for(lambda: client.latest().frames > 5)
    rng = np.random.default_rng(3)
    junk = [b"", b"\x00", b"\xff\xff", struct.pack("<HH", 2, 60000) + b"x", struct.pack("<HH", 0xFFFF, 0),
            struct.pack("<HH", 4, 3) + b"\x01", struct.pack("<HH", 2, 5) + b"\xff\xfe\x00\x80\x00"]
    junk += [bytes(rng.integers(0, 256, rng.integers(1, 300)).astype(np.uint8)) for _ in range(300)]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for datagram in junk:
            for port in (server.command_port, server.data.getsockname()[1]):
                sender.sendto(datagram, ("127.0.0.1", port))
    finally:
        sender.close()
    before = client.latest().frames
    time.sleep(0.5)
    assert client.latest().frames > before + 30  # still streaming to the connected client
    assert server.stats.malformed > 100
    assert server._thread is not None
    assert server._thread.is_alive()


def test_config_rejects_bad_values() -> None:
    from snake_hil.config import ConfigError

    with pytest.raises(ConfigError, match="version"):
        MocapConfig(version="2.0")
    with pytest.raises(ConfigError, match="up_axis"):
        MocapConfig(up_axis="x")
    with pytest.raises(ConfigError, match="dropout_probability"):
        MocapConfig(dropout_probability=1.5)


def test_a_host_that_does_not_answer_raises_a_clear_timeout() -> None:
    from snake_hil.robot.mocap import MocapClientConfig, MocapSource
    from tests.emulator.natnet.conftest import free_udp_port

    source = MocapSource(MocapClientConfig(command_port=free_udp_port(), connect_timeout=0.3))
    with pytest.raises(TimeoutError, match="no NatNet server answered"):
        source.connect()


@pytest.mark.parametrize("version", ["3.1", "4.0", "4.1"])
@pytest.mark.parametrize("multicast", [False, True])
def test_the_unmodified_natnet_client_decodes_the_stream(version: str, multicast: bool) -> None:
    """The emulator against natnet's own NatNetClient (threads, sockets and parsers as shipped)."""
    from natnet import NatNetClient

    from snake_hil.emulator.natnet.server import NatNetServer
    from tests.emulator.natnet.conftest import free_udp_port

    pose = ScriptedPose("static")
    pose.set_pose([0.25, -0.5, 0.75])
    data_port = free_udp_port() if multicast else 0
    config = MocapConfig(command_port=0, data_port=data_port, version=version, multicast=multicast, rate=100.0,
                         position_noise=0.0, yaw_noise=0.0)
    frames: list = []
    with NatNetServer(config, pose) as server:
        client = NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                              command_port=server.command_port, data_port=server.data_port, use_multicast=multicast)
        client.on_data_frame_received_event.handlers.append(frames.append)
        try:
            client.connect(timeout=3.0)
            client.run_async()
            assert client.server_info.nat_net_protocol_version.major == int(version[0])
            assert wait_for(lambda: len(frames) > 20)
        finally:
            client.shutdown()  # joins its (non-daemon) threads
    body = frames[-1].rigid_bodies[0]
    assert body.id_num == 1
    assert body.tracking_valid
    w = from_stream(np.array(body.pos), np.array(body.rot), "y")
    np.testing.assert_allclose(w[0][[0, 1]], [0.25, -0.5], atol=1e-6)
    assert yaw_of(w[1]) == pytest.approx(0.75, abs=1e-6)
    numbers = [f.prefix.frame_number for f in frames]
    assert numbers == sorted(numbers)


@pytest.mark.parametrize("up", ["z", "y"])
def test_a_scripted_pointer_streams_as_a_second_rigid_body(mocap_pair, up: str) -> None:
    """The pointer is in every frame and in the model definitions; the controller's client decodes
    it beside the head, and the live path's natnet source turns its new frames into targets."""
    from snake_hil.emulator.natnet.sources import ScriptedPointer
    from snake_hil.robot.live import NatNetPointerSource

    pointer = ScriptedPointer(np.array([[0.4, 0.1], [0.5, 0.1], [0.6, 0.15]]), speed=1e-6, rigid_body_id=7)
    pose = ScriptedPose("static")
    pose.set_pose([0.3, -0.2, 0.4])
    _server, client, _ = mocap_pair(pose, pointer=pointer, up_axis=up, rate=100.0, position_noise=0.0, yaw_noise=0.0)
    assert wait_for(lambda: client.descriptions is not None)
    assert [b.name for b in client.descriptions.rigid_bodies] == ["snake_head", "pointer"]
    assert wait_for(lambda: client.body(7) is not None)
    seen = client.body(7)
    assert seen is not None
    assert (seen.x, seen.y) == pytest.approx((0.4, 0.1), abs=1e-5)
    np.testing.assert_allclose(client.latest().w, [0.3, -0.2, 0.4], atol=1e-6)  # the head, as before
    assert client.body(2) is None
    source = NatNetPointerSource(client, 7)
    before = client.body(7)
    first = source.read(0.0)[0]
    assert len(first) == 1
    assert first[0].t is None
    assert (first[0].x, first[0].y) == pytest.approx((0.4, 0.1), abs=1e-5)
    # nothing new until the next frame: never more targets than frames (at 100 Hz one may come
    # between two reads on a loaded machine, so the count is checked, not an empty read)
    targets = sum(len(source.read(0.0)[0]) for _ in range(20))
    after = client.body(7)
    assert before is not None
    assert after is not None
    assert targets <= after.frame - before.frame
    assert wait_for(lambda: source.read(0.0)[0] != [])
