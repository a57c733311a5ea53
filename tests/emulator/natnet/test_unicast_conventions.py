"""Both unicast conventions of NatNet clients against the emulator, on one host: frames to the
NAT_CONNECT endpoint (natnet 0.3.0, our MocapSource) and to the client host's data port (an
independent client that binds the announced port, written from the packet description), with
``unicast_to`` = both (the default), command or data; and the same independent client in multicast.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Iterator

import numpy as np
import pytest

from snake_hil.emulator.natnet.server import DATA_PORT_RETRY, MocapConfig, NatNetServer
from snake_hil.emulator.natnet.sources import ScriptedPose
from snake_hil.model.frames import from_stream, yaw_of
from snake_hil.robot.mocap import MocapClientConfig, MocapSource
from tests.emulator.natnet.conftest import free_udp_port, wait_for
from tests.emulator.natnet.packet_client import FRAMEOFDATA, PacketClient

POSE = [0.25, -0.5, 0.75]




@pytest.fixture
def serve() -> Iterator:
    """Start a server on a free data port (standing in for 1511); everything is closed afterwards."""
    opened: list = []

    def start(**options) -> NatNetServer:
        pose = ScriptedPose("static")
        pose.set_pose(POSE)
        config = MocapConfig(command_port=0, data_port=free_udp_port(), rate=100.0, position_noise=0.0,
                             yaw_noise=0.0, **options)
        server = NatNetServer(config, pose).start()
        opened.append(server)
        return server

    def client(server: NatNetServer) -> PacketClient:
        packet_client = PacketClient(("127.0.0.1", server.command_port))
        opened.append(packet_client)
        return packet_client

    def source(server: NatNetServer, frame_port: str = "first") -> MocapSource:
        mocap = MocapSource(MocapClientConfig(command_port=server.command_port, data_port=server.data_port,
                                              frame_port=frame_port))
        opened.append(mocap)
        return mocap.connect()

    yield start, client, source
    for item in reversed(opened):
        item.stop() if isinstance(item, NatNetServer) else item.close()


def assert_head_pose(frame) -> None:
    body = next(b for b in frame.bodies if b.id == 1)
    assert body.valid
    w = from_stream(np.array(body.position), np.array(body.quaternion), "y")
    np.testing.assert_allclose(w[0][[0, 1]], POSE[:2], atol=1e-6)
    assert yaw_of(w[1]) == pytest.approx(POSE[2], abs=1e-6)


@pytest.mark.parametrize("version", ["3.1", "4.0", "4.1"])
def test_a_data_port_client_and_endpoint_clients_stream_at_once_on_one_host(serve, version: str) -> None:
    start, client, source = serve
    server = start(version=version)  # unicast_to = both
    assert server.data_source_port != server.data_port  # the announced port is left to the client
    independent = client(server)
    info = independent.connect()
    assert (info.data_port, info.multicast, info.natnet_version[:2]) == (server.data_port, False,
                                                                          tuple(int(v) for v in version.split(".")))
    independent.bind_data()  # the "Address already in use" was here
    frames = independent.frames(10)
    assert len(frames) == 10
    assert_head_pose(frames[-1])
    numbers = [f.number for f in frames]
    assert numbers == sorted(numbers)
    mocap = source(server)  # an endpoint client beside it: frames on its command socket
    assert wait_for(lambda: mocap.latest().w is not None)
    np.testing.assert_allclose(mocap.latest().w, POSE, atol=1e-6)
    assert len(independent.frames(5)) == 5  # both keep streaming


def test_unmodified_natnet_client_and_a_data_port_client_together() -> None:
    from natnet import NatNetClient

    pose = ScriptedPose("static")
    pose.set_pose(POSE)
    config = MocapConfig(command_port=0, data_port=free_udp_port(), version="4.1", rate=100.0,
                         position_noise=0.0, yaw_noise=0.0)
    received: list = []
    with NatNetServer(config, pose) as server:
        independent = PacketClient(("127.0.0.1", server.command_port))
        natnet_client = NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                     command_port=server.command_port, data_port=server.data_port,
                                     use_multicast=False)
        natnet_client.on_data_frame_received_event.handlers.append(received.append)
        try:
            independent.connect()
            independent.bind_data()
            natnet_client.connect(timeout=3.0)
            natnet_client.run_async()
            assert wait_for(lambda: len(received) > 10)
            assert len(independent.frames(10)) == 10
        finally:
            natnet_client.shutdown()
            independent.close()
    assert received[-1].rigid_bodies[0].tracking_valid


def test_unicast_to_command_holds_the_data_port_as_motive_does(serve) -> None:
    start, client, source = serve
    server = start(unicast_to="command")
    assert server.data_source_port == server.data_port  # libNatNet takes frames only from the announced port
    independent = client(server)
    independent.connect()
    with pytest.raises(OSError, match="Address already in use") as raised:
        independent.bind_data()
    assert raised.value.errno == errno.EADDRINUSE
    time.sleep(0.1)
    assert FRAMEOFDATA in independent.pending_on_command()  # frames come to the NAT_CONNECT endpoint
    mocap = source(server, frame_port="announced")  # as against Motive: frames from the announced port
    assert wait_for(lambda: mocap.latest().w is not None)


def test_snake_hils_client_refuses_frames_from_an_unannounced_port_unless_told(serve) -> None:
    start, _, source = serve
    server = start()  # both: frames from an ephemeral port
    strict = source(server, frame_port="announced")
    assert wait_for(lambda: strict.rejected > 5)
    assert strict.latest().w is None
    lenient = source(server, frame_port="first")
    assert wait_for(lambda: lenient.latest().w is not None)


@pytest.mark.slow
def test_unicast_to_data_sends_to_the_data_port_only_and_needs_no_keepalive(serve) -> None:
    start, client, _ = serve
    server = start(unicast_to="data", client_timeout=0.5)
    independent = client(server)
    independent.connect()
    independent.bind_data()
    assert len(independent.frames(5)) == 5
    time.sleep(1.5)  # three client timeouts without a keepalive: the open data port keeps it alive
    assert len(independent.frames(5)) == 5
    assert FRAMEOFDATA not in independent.pending_on_command()
    assert server.stats.clients_expired == 0


def test_a_data_port_nobody_binds_does_not_drop_the_client_and_a_late_binder_gets_frames(serve) -> None:
    start, client, source = serve
    server = start()
    mocap = source(server)  # binds no data port: each frame to the data port is refused
    independent = client(server)
    independent.connect()
    time.sleep(0.3)
    assert wait_for(lambda: mocap.latest().w is not None)
    assert (server.stats.clients_refused, server.stats.clients_expired) == (0, 0)
    assert len(server.stats.clients) == 2
    independent.bind_data()  # bound late: tried again within DATA_PORT_RETRY
    assert len(independent.frames(5, timeout=DATA_PORT_RETRY + 2.0)) == 5


def test_mocap_source_refuses_a_forged_frame_when_frames_come_from_another_port(serve) -> None:
    import socket

    start, _, source = serve
    server = start()  # frames come from an ephemeral port, not the announced one
    mocap = source(server)
    assert wait_for(lambda: mocap.latest().w is not None)
    before = mocap.rejected
    frame = server.maker.make(np.array([5.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]), time.monotonic())[0]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger:  # same host, a third port
        forger.sendto(frame, mocap.endpoint)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as forger:  # the announced port, left free
        forger.bind(("127.0.0.1", server.data_port))
        forger.sendto(frame, mocap.endpoint)
    assert wait_for(lambda: mocap.rejected >= before + 2)
    np.testing.assert_allclose(mocap.latest().w[:2], POSE[:2], atol=1e-6)


@pytest.mark.parametrize("version", ["3.1", "4.0", "4.1"])
def test_the_independent_client_in_multicast(serve, version: str) -> None:
    start, client, _ = serve
    server = start(version=version, multicast=True)
    independent = client(server)
    info = independent.connect()
    assert info.multicast
    assert info.group == "239.255.42.99"
    independent.bind_data()
    frames = independent.frames(10)
    assert len(frames) == 10
    assert_head_pose(frames[-1])


def test_a_silent_client_that_sent_keepalives_expires_although_its_host_takes_frames(serve) -> None:
    import socket
    import struct

    start, client, _ = serve
    server = start(client_timeout=0.5)
    independent = client(server)  # holds the data port of this host: frames there are taken
    independent.connect()
    independent.bind_data()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:
        silent.bind(("127.0.0.1", 0))
        silent.sendto(struct.pack("<HH", 0, 0), ("127.0.0.1", server.command_port))  # NAT_CONNECT
        silent.sendto(struct.pack("<HH", 10, 0), ("127.0.0.1", server.command_port))  # a keepalive, then nothing
        endpoint = silent.getsockname()
        assert wait_for(lambda: tuple(endpoint) in server.stats.clients)
        assert wait_for(lambda: tuple(endpoint) not in server.stats.clients, timeout=3.0)
    assert server.stats.clients_expired >= 1
    assert len(independent.frames(5)) == 5  # the data-port client, which sends no keepalives, stays


def test_a_client_that_connects_from_a_short_lived_socket_keeps_its_data_port_stream(serve) -> None:
    """Issue 31 item 3: NAT_CONNECT from a socket closed right after SERVERINFO, then frames read
    on the announced data port (a common C++ client pattern). With unicast_to = both the ICMP
    error of the closed socket dropped the whole client: 1 frame, then nothing. Now it closes that
    endpoint only; the data port keeps its frames."""
    start, client, _source = serve
    server = start()  # unicast_to = both, the default
    independent = client(server)
    independent.connect()
    independent.command.close()  # the short-lived command socket
    independent.bind_data()
    frames = independent.frames(50)
    assert len(frames) == 50
    assert_head_pose(frames[-1])
    assert len(server.stats.clients) == 1  # still a client
    assert server.stats.clients_refused == 0


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_a_client_whose_port_and_data_port_are_both_closed_is_still_dropped(serve) -> None:
    """The other half: a closed endpoint whose host's data port also refuses (nobody reads there)
    is forgotten at the next refusal after DATA_PORT_RETRY, not left to the client timeout."""
    start, client, _source = serve
    server = start(client_timeout=60.0)
    gone = client(server)
    gone.connect()
    gone.close()  # no data socket either
    assert wait_for(lambda: server.stats.clients_refused == 1, timeout=4 * DATA_PORT_RETRY + 2)
    assert server.stats.clients == []
