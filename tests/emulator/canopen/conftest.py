"""An emulated chain of CiA 402 drives on a python-can virtual bus, and the canopen package's own
client on the same bus: the tests talk to the drives only through canopen and python-can."""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import resources

import pytest

from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.canopen.chain import CanDriveChain
from snake_hil.emulator.canopen.drive import DriveConfig

EDS = str(resources.files("snake_hil.wire.canopen").joinpath("drive.eds"))
NODES = (1, 2, 3)


def reset_and_wait(node: object, command: str = "RESET", timeout: float = 2.0) -> None:
    """An NMT reset and its boot-up, heard by a callback registered before the command (canopen's
    wait_for_bootup forgets a boot-up that arrives before it is called)."""
    booted = threading.Event()
    node.nmt.add_heartbeat_callback(lambda state: booted.set() if state == 0 else None)  # type: ignore[attr-defined]
    node.nmt.state = command  # type: ignore[attr-defined]
    assert booted.wait(timeout), f"no boot-up after NMT {command}"


@dataclass
class CanRig:
    network: object  # canopen.Network
    chain: CanDriveChain
    servos: dict[int, IdealServo]
    nodes: dict[int, object]  # node ID -> canopen.RemoteNode
    channel: str  # the virtual bus's channel


@pytest.fixture
def can_rig() -> Iterator[CanRig]:
    """Three drives (nodes 1-3) on ideal servos, booted (reset node) and pre-operational."""
    import can
    import canopen

    channel = f"snake-{uuid.uuid4().hex[:8]}"
    device_bus = can.Bus(interface="virtual", channel=channel)
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # its disconnect waits this long for the reader, not 1 s
    network.connect(interface="virtual", channel=channel)
    servos = {node: IdealServo() for node in NODES}
    chain = CanDriveChain(device_bus, [DriveConfig(node) for node in NODES], servos)
    try:
        nodes = {node: network.add_node(node, EDS) for node in NODES}
        chain.start()
        for node in nodes.values():
            reset_and_wait(node, "RESET")
        yield CanRig(network, chain, servos, nodes, channel)
    finally:
        chain.stop()
        network.disconnect()
        device_bus.shutdown()
    alive = [t.name for t in threading.enumerate() if t.name == "canopen-drives"]
    assert not alive, f"drive threads still running: {alive}"
