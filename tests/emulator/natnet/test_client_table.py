"""The server's unicast client table: silent clients expire, the table is bounded, a closed port
(ICMP port unreachable on loopback) is dropped at once, and a client that talks is kept.

Driven with the unmodified ``natnet`` 0.3.0 client (which sends a keepalive before every receive
on its command socket) and raw UDP sockets.
"""

import contextlib
import socket
import time
from collections.abc import Callable, Iterator

import natnet as natnet_client
import pytest

from snake_hil.config import ConfigError
from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
from snake_hil.emulator.natnet.sources import ScriptedPose
from snake_hil.wire import natnet

CONNECT = natnet.datagram(natnet.Message.CONNECT, b"Ping\x00")
KEEPALIVE = natnet.datagram(natnet.Message.KEEPALIVE, b"\x00")


def wait_for(predicate: Callable[[], bool], timeout: float = 3.0, step: Callable[[], None] | None = None) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        if step is not None:
            step()
        time.sleep(0.005)
    return predicate()


@contextlib.contextmanager
def serving(**config: object) -> Iterator[NatNetServer]:
    settings: dict[str, object] = {"command_port": 0, "data_port": 0, **config}
    server = NatNetServer(MocapConfig(**settings), ScriptedPose("static"))  # type: ignore[arg-type]
    server.start()
    try:
        yield server
    finally:
        server.stop()


@contextlib.contextmanager
def sockets(count: int) -> Iterator[list[socket.socket]]:
    opened = []
    try:
        for _ in range(count):
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            opened.append(sock)
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
        yield opened
    finally:
        for sock in opened:
            sock.close()


def drain(sock: socket.socket) -> int:
    """Frames waiting on a raw client socket (read and discarded)."""
    frames = 0
    while True:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return frames
        parsed = natnet.parse_header(data)
        frames += parsed is not None and parsed[0] == natnet.Message.FRAMEOFDATA


class LiveClient:
    """The unmodified natnet client in unicast, polled with ``update_sync`` (no threads)."""

    def __init__(self, server: NatNetServer) -> None:
        self.frames = 0
        self.client = natnet_client.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                                 command_port=server.command_port, data_port=server.data_port,
                                                 use_multicast=False)
        self.client.on_data_frame_received_event.handlers.append(self._on_frame)

    def _on_frame(self, _frame: object) -> None:
        self.frames += 1

    def __enter__(self) -> "LiveClient":
        self.client.connect(timeout=3.0)
        return self

    def __exit__(self, *exc: object) -> None:
        self.client.shutdown()

    @property
    def endpoint(self) -> tuple[str, int]:
        return self.client._NatNetClient__command_socket.getsockname()  # type: ignore[attr-defined]

    def poll(self) -> None:
        self.client.update_sync()

    def run(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self.poll()
            time.sleep(0.005)


@pytest.mark.slow
def test_closed_clients_are_forgotten_and_the_live_one_keeps_streaming() -> None:
    with serving(rate=100.0, client_timeout=0.5) as server, LiveClient(server) as live:
        assert wait_for(lambda: live.frames > 3, step=live.poll)
        peak = 0
        for _ in range(30):  # 300 NAT_CONNECTs from sockets closed right after sending
            with sockets(10) as dead:
                for sock in dead:
                    sock.sendto(CONNECT, ("127.0.0.1", server.command_port))
            live.run(0.01)
            peak = max(peak, len(server.stats.clients))
        assert server.stats.requests >= 300
        assert peak <= 32  # max_clients, the default
        assert server.stats.peak_clients <= 32
        live.run(1.0)  # past client_timeout
        assert server.stats.clients == [live.endpoint]
        assert server.stats.frame_targets == 1  # each frame goes to exactly one client
        before = live.frames
        live.run(0.3)
        assert live.frames > before + 15  # 100 Hz: still streaming to the live client
        assert server.stats.clients_expired + server.stats.clients_refused + server.stats.clients_evicted >= 250


def test_silent_clients_expire_after_the_timeout() -> None:
    with serving(rate=100.0, client_timeout=0.3) as server, sockets(5) as silent:
        for sock in silent:
            sock.sendto(CONNECT, ("127.0.0.1", server.command_port))
        assert wait_for(lambda: len(server.stats.clients) == 5)
        assert wait_for(lambda: drain(silent[0]) > 0)  # they are streamed to while registered
        assert wait_for(lambda: server.stats.clients == [], timeout=2.0)
        assert server.stats.clients_expired == 5
        time.sleep(0.05)
        for sock in silent:
            drain(sock)
        time.sleep(0.2)
        assert [drain(sock) for sock in silent] == [0] * 5  # nothing is sent to a forgotten client


def test_a_closed_port_is_dropped_at_once_and_never_blamed_on_another_client() -> None:
    """The kernel reports a port-unreachable on the *next* send, here the live client's (it is
    streamed to right after the first dead one): only the dead ones may be dropped."""
    # a long timeout: only the ICMP port-unreachable can remove the dead clients this fast
    with serving(rate=100.0, client_timeout=30.0) as server, sockets(1) as (live,):
        endpoint = live.getsockname()
        with sockets(20) as dead:
            def connect(sock: socket.socket) -> None:
                sock.sendto(CONNECT, ("127.0.0.1", server.command_port))
                assert wait_for(lambda: sock.getsockname() in server.stats.clients)

            connect(dead[0])  # frames go to the clients in the order they connected
            connect(live)
            for sock in dead[1:]:
                connect(sock)
            assert len(server.stats.clients) == 21
            drain(live)
        # closed now: the next frames to them bounce
        assert wait_for(lambda: server.stats.clients == [endpoint], timeout=1.0)
        assert server.stats.clients_refused == 20
        assert server.stats.clients_expired == 0
        drain(live)
        time.sleep(0.3)
        assert drain(live) >= 20  # the live client lost nothing to the others' errors
        assert server.stats.clients == [endpoint]


@pytest.mark.slow
def test_a_client_that_keeps_talking_is_never_expired() -> None:
    with serving(rate=100.0, client_timeout=0.3) as server, LiveClient(server) as live, sockets(2) as (keeper, odd):
        keeper.sendto(CONNECT, ("127.0.0.1", server.command_port))
        odd.sendto(CONNECT, ("127.0.0.1", server.command_port))
        talkers = {live.endpoint, keeper.getsockname(), odd.getsockname()}
        assert wait_for(lambda: set(server.stats.clients) == talkers, step=live.poll)
        deadline = time.monotonic() + 1.5  # five timeouts
        next_talk = 0.0
        while time.monotonic() < deadline:
            if time.monotonic() >= next_talk:
                keeper.sendto(KEEPALIVE, ("127.0.0.1", server.command_port))
                odd.sendto(b"\x01", ("127.0.0.1", server.command_port))  # malformed, still a sign of life
                next_talk = time.monotonic() + 0.1
            live.run(0.01)
            assert set(server.stats.clients) == talkers
        assert server.stats.clients_expired == 0
        assert drain(keeper) > 100
        assert drain(odd) > 100
        before = live.frames
        live.run(0.2)
        assert live.frames > before + 10


def test_a_full_table_evicts_the_client_heard_from_least_recently() -> None:
    with serving(rate=50.0, client_timeout=30.0, max_clients=4) as server, sockets(6) as clients:
        def connect(sock: socket.socket) -> None:
            sock.sendto(CONNECT, ("127.0.0.1", server.command_port))
            assert wait_for(lambda: sock.getsockname() in server.stats.clients)

        for sock in clients[:4]:
            connect(sock)
        keepalives = server.stats.keepalives
        clients[0].sendto(KEEPALIVE, ("127.0.0.1", server.command_port))  # 0 is now more recent than 1
        assert wait_for(lambda: server.stats.keepalives > keepalives)
        connect(clients[4])  # evicts 1
        connect(clients[5])  # evicts 2
        assert set(server.stats.clients) == {clients[i].getsockname() for i in (0, 3, 4, 5)}
        assert server.stats.clients_evicted == 2
        assert server.stats.peak_clients == 4


def test_multicast_subscribers_are_not_expired() -> None:
    """In multicast the natnet client sends no keepalives; the stream must not stop."""
    from tests.emulator.natnet.conftest import free_udp_port

    with serving(rate=100.0, client_timeout=0.2, multicast=True, data_port=free_udp_port()) as server, \
            sockets(1) as (raw,):
        raw.sendto(CONNECT, ("127.0.0.1", server.command_port))
        assert wait_for(lambda: server.stats.frames_sent > 5)
        time.sleep(0.6)
        sent = server.stats.frames_sent
        time.sleep(0.2)
        assert server.stats.frames_sent > sent + 10


@pytest.mark.parametrize(("field", "value"), [("client_timeout", 0.0), ("client_timeout", -1.0),
                                          ("max_clients", 0), ("max_clients", 2.5), ("max_clients", True)])
def test_config_rejects_bad_client_table_settings(field: str, value: object) -> None:
    with pytest.raises(ConfigError, match=field):
        MocapConfig(**{field: value})  # type: ignore[arg-type]


def test_defaults() -> None:
    config = MocapConfig()
    assert config.client_timeout == 10.0
    assert config.max_clients == 32
