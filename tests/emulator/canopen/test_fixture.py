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


def test_canopens_own_402_profile_drives_an_emulated_drive(canopen_bus) -> None:
    """Issue 30 item 12: with the drive's default PDOs (synchronous RPDOs, synchronous TPDOs) canopen's
    BaseNode402 timed out switching a drive to Operation Enabled; the defaults are now a typical
    drive's (asynchronous RPDOs, TPDO1 event-driven with a 10 ms inhibit time)."""
    import canopen

    network = canopen.Network()
    network.connect(interface="virtual", channel=canopen_bus.channel)
    try:
        node = canopen.BaseNode402(1, canopen_bus.eds)
        network.add_node(node)
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine()
        assert node.tpdo[1].trans_type == 255
        assert node.rpdo[1].trans_type == 255
        node.nmt.state = "OPERATIONAL"
        node.state = "OPERATION ENABLED"  # through the RPDO, confirmed by the TPDO's statusword
        assert node.state == "OPERATION ENABLED"
        assert canopen_bus.drives.drive(1).state.value == "operation enabled"
        node.state = "SWITCH ON DISABLED"
        assert canopen_bus.drives.drive(1).state.value == "switch on disabled"
    finally:
        network.disconnect()
