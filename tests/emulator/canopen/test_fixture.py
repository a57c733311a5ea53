"""The pytest plugin's CAN fixtures, as a user's own test would use them (canopen's client only)."""

from __future__ import annotations

import pytest


def test_canopen_bus_serves_the_robots_drives_to_a_canopen_client(canopen_bus, can_url) -> None:
    import canopen

    assert can_url == canopen_bus.url
    assert len(canopen_bus.wiring.servos) == 10  # the n = 6 robot by default
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # its disconnect waits this long for the reader, not 1 s
    network.connect(interface="virtual", channel=canopen_bus.channel)
    try:
        node = network.add_node(4, canopen_bus.eds)
        assert node.sdo["Device type"].raw == 0x00020192
        canopen_bus.drives.raise_fault(4, 0x3210)
        assert node.sdo["Error code"].raw == 0x3210
    finally:
        network.disconnect()


@pytest.mark.snake_hil_can(wiring="bus/sim8_canopen.toml")
def test_the_marker_chooses_the_wiring(canopen_bus) -> None:
    assert sorted(canopen_bus.drives.drives) == list(range(1, 15))
    assert canopen_bus.wiring.interface == "virtual"
