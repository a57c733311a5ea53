"""A partial packet on the bus is dropped after the inter-byte timeout, as real servos do.

A client killed in the middle of a write (or line noise that looks like a header) leaves the
start of a packet whose LEN promises more bytes than will ever come. Without a timeout the chain
would wait for them and swallow the next requests as the rest of that packet.
"""

import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.link import InProcessPort
from snake_hil.wire.dynamixel.protocol import Instruction, encode_instruction2
from snake_hil.wire.wiring import default_wiring

#: Protocol 2.0 header of a packet to ID 1 declaring LEN = 1024 (the longest the decoder accepts)
PARTIAL_HEADER2 = bytes([0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x00, 0x04])
#: Protocol 1.0 header of a packet to ID 1 declaring LEN = 32
PARTIAL_HEADER1 = bytes([0xFF, 0xFF, 0x01, 0x20])
#: the host is silent for this long after the partial bytes: far longer than the packet timeout,
#: so the pty link's thread sees the idle line even on a loaded machine
GAP = 0.2


@pytest.mark.slow
def test_partial_header_does_not_block_the_next_scan(sdk) -> None:
    port, h, bus = sdk
    assert len(bus.devices) == 10
    assert port.writePort(PARTIAL_HEADER2) == len(PARTIAL_HEADER2)  # raw bytes through pyserial
    time.sleep(GAP)
    found, result = h.broadcastPing(port)
    assert result == COMM_SUCCESS
    assert sorted(found) == [d.id for d in bus.devices]  # all 10 on the first scan after it
    assert bus.chain.dropped_partial == 1
    found, result = h.broadcastPing(port)  # and nothing is left over for the scan after
    assert sorted(found) == [d.id for d in bus.devices]
    assert bus.chain.dropped_partial == 1


@pytest.mark.snake_hil_bus(n=6, protocol=1)
def test_partial_protocol1_header_does_not_block_the_next_ping(sdk) -> None:
    port, h, bus = sdk
    assert port.writePort(PARTIAL_HEADER1) == len(PARTIAL_HEADER1)
    time.sleep(GAP)
    assert h.ping(port, 1) == (310, COMM_SUCCESS, 0)
    assert bus.chain.dropped_partial == 1
    for device in bus.devices:
        assert h.ping(port, device.id)[1] == COMM_SUCCESS


def test_in_process_port_drops_a_partial_packet_on_virtual_time() -> None:
    bus = EmulatedBus(default_wiring(6))
    clock = VirtualClock()
    port = InProcessPort(bus.chain, clock)
    assert port.openPort()
    h = PacketHandler(2.0)
    # whole requests (what the SDK writes) never count as partial
    assert h.ping(port, 3)[1] == COMM_SUCCESS
    assert bus.chain.dropped_partial == 0
    port.writePort(PARTIAL_HEADER2)
    clock.advance(GAP)
    found, result = h.broadcastPing(port)
    assert result == COMM_SUCCESS
    assert sorted(found) == [d.id for d in bus.devices]
    assert bus.chain.dropped_partial == 1
    assert clock.now() >= GAP + 0.8  # the SDK's scan wait ran on the virtual clock (no wall-clock wait)


def test_a_packet_split_with_a_short_gap_is_still_one_packet() -> None:
    """Bytes that keep coming within the timeout belong to the same packet."""
    bus = EmulatedBus(default_wiring(6))
    clock = VirtualClock()
    port = InProcessPort(bus.chain, clock)
    assert port.openPort()
    timeout = bus.chain.timing.packet_timeout
    assert timeout is not None
    assert 1e-3 <= timeout <= 20e-3
    ping = encode_instruction2(4, Instruction.PING)
    port.writePort(ping[:5])
    clock.advance(timeout / 2)
    port.writePort(ping[5:])
    assert bus.chain.requests == 1
    assert bus.chain.dropped_partial == 0
    # the same split with a gap longer than the timeout: the first part is discarded
    port.writePort(ping[:5])
    clock.advance(timeout * 2)
    port.writePort(ping[5:])
    assert bus.chain.requests == 1
    assert bus.chain.dropped_partial == 1
    assert PacketHandler(2.0).ping(port, 4)[1] == COMM_SUCCESS  # and the bus is usable at once
