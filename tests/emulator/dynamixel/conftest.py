from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from dynamixel_sdk import PacketHandler, PortHandler

from snake_hil.emulator.dynamixel.bus import EmulatedBus


@contextmanager
def sdk_on(bus: EmulatedBus) -> Iterator[tuple[PortHandler, PacketHandler]]:
    """The unmodified dynamixel-sdk opened on a running emulated chain, closed afterwards."""
    port = PortHandler(bus.port)
    assert port.openPort()
    assert port.setBaudRate(bus.wiring.baud)
    try:
        yield port, PacketHandler(float(bus.wiring.protocol))
    finally:
        port.closePort()


@pytest.fixture
def sdk(dxl_bus: EmulatedBus) -> Iterator[tuple[PortHandler, object, EmulatedBus]]:
    """The unmodified dynamixel-sdk opened on the emulated chain's pty."""
    port = PortHandler(dxl_bus.port)
    assert port.openPort()
    assert port.setBaudRate(dxl_bus.wiring.baud)
    handler = PacketHandler(float(dxl_bus.wiring.protocol))
    try:
        yield port, handler, dxl_bus
    finally:
        port.closePort()


@pytest.fixture(autouse=True)
def _no_leaked_links() -> Iterator[None]:
    """Every test stops the emulators it started: no serving thread and no extra fd survive it."""
    import os
    import threading

    def fds() -> int:
        return len(os.listdir("/proc/self/fd"))

    before = fds()
    yield
    alive = [t.name for t in threading.enumerate() if t.name.startswith("dxl-pty")]
    assert not alive, f"emulator threads still running: {alive}"
    assert fds() <= before, f"file descriptors leaked: {fds() - before}"
