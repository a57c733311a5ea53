import socket
import time
from collections.abc import Callable, Iterator

import pytest

from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
from snake_hil.emulator.natnet.sources import ScriptedPointer, ScriptedPose
from snake_hil.robot.mocap import MocapClientConfig, MocapSource


def wait_for(predicate: Callable[[], object], timeout: float = 3.0) -> bool:
    """Poll ``predicate`` every 10 ms until it holds or ``timeout`` passes; whether it held."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return bool(predicate())


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


@pytest.fixture
def mocap_pair() -> Iterator[Callable[..., tuple[NatNetServer, MocapSource, ScriptedPose]]]:
    """Start an emulator and the real natnet client against it; everything is stopped afterwards."""
    started: list[object] = []

    def start(pose: ScriptedPose | None = None, client_up: str | None = None,
              client_offset: tuple[float, float, float] | None = None, pointer: ScriptedPointer | None = None,
              **config: object):
        pose = pose or ScriptedPose("static")
        multicast = bool(config.get("multicast", False))
        cfg = MocapConfig(command_port=0, data_port=free_udp_port() if multicast else 0, **config)  # type: ignore[arg-type]
        server = NatNetServer(cfg, pose, pointer=pointer).start()
        started.append(server)
        client = MocapSource(MocapClientConfig(
            command_port=server.command_port, data_port=server.data_port, multicast=multicast,
            up_axis=client_up or cfg.up_axis, offset=client_offset if client_offset is not None else cfg.offset,
        )).connect()
        started.append(client)
        return server, client, pose

    yield start
    for item in reversed(started):
        item.close() if isinstance(item, MocapSource) else item.stop()  # type: ignore[attr-defined]
