"""The drives' wire timing: a frame leaves when the wire would have carried it, every frame's wire
time is accounted, and the bus faults' error frames and cut-off nodes act on the wire."""

from __future__ import annotations

import time
import uuid

import pytest

from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.canopen.chain import CanDriveChain
from snake_hil.emulator.canopen.drive import DriveConfig
from snake_hil.wire.canopen.timing import frame_bits
from tests.emulator.canopen.conftest import EDS


@pytest.fixture
def slow_rig():
    """Two drives paced at 20 kbit/s on a virtual bus, and canopen's client on the same bus."""
    import can
    import canopen

    channel = f"snake-{uuid.uuid4().hex[:8]}"
    device_bus = can.Bus(interface="virtual", channel=channel)
    network = canopen.Network()
    network.NOTIFIER_CYCLE = 0.05  # its disconnect waits this long for the reader, not 1 s
    chain = None
    try:
        network.connect(interface="virtual", channel=channel)
        chain = CanDriveChain(device_bus, [DriveConfig(1), DriveConfig(2)], {1: IdealServo(), 2: IdealServo()},
                              bitrate=20_000)
        nodes = {n: network.add_node(n, EDS) for n in (1, 2)}
        for node in nodes.values():
            node.sdo.RESPONSE_TIMEOUT = 1.0
        chain.start()
        yield chain, nodes, network
    finally:
        if chain is not None:
            chain.stop()
        network.disconnect()
        device_bus.shutdown()


def test_an_answer_leaves_after_its_wire_time_and_every_frame_is_accounted(slow_rig) -> None:
    chain, nodes, _ = slow_rig
    response = frame_bits(0x581, bytes([0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00])).seconds(20_000)
    assert response > 0.005  # ~130 bits at 20 kbit/s
    busy_before, frames_before = chain.meter.busy, chain.meter.frames
    reads = 8
    started = time.perf_counter()
    for _ in range(reads):
        assert nodes[1].sdo["Device type"].raw & 0xFFFF == 402
    elapsed = time.perf_counter() - started
    assert elapsed >= reads * response * 0.9  # paced: never faster than the wire carries the answers
    # both ways: the requests (as received) and the answers (as sent), each its own stuffed length
    assert chain.meter.frames - frames_before == 2 * reads
    request = frame_bits(0x601, bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])).seconds(20_000)
    assert chain.meter.busy - busy_before == pytest.approx(reads * (request + response))


def test_bus_off_error_frames_and_a_node_cut_off_the_wire(slow_rig) -> None:
    import can
    import canopen

    chain, nodes, network = slow_rig
    heard: list[can.Message] = []
    network.notifier.add_listener(heard.append)
    chain.send_error_frames(3)
    chain.set_off_bus([2])
    try:
        nodes[2].sdo.RESPONSE_TIMEOUT = 0.3
        with pytest.raises(canopen.SdoCommunicationError, match=r"No SDO response"):
            _ = nodes[2].sdo["Device type"].raw
        assert nodes[1].sdo["Device type"].raw & 0xFFFF == 402  # the other node is still on the bus
    finally:
        chain.set_off_bus([2], False)
    assert nodes[2].sdo["Device type"].raw & 0xFFFF == 402  # back after the bus-off recovery
    recovered = [m for m in heard if m.arbitration_id == 0x082]
    assert [bytes(m.data[:3]) for m in recovered] == [b"\x40\x81\x11"]  # EMCY 0x8140, communication error
    assert sum(1 for m in heard if m.is_error_frame) == 3
    assert chain.meter.error_frames == 3
    with pytest.raises(KeyError, match="no emulated drive with node ID 9"):
        chain.set_off_bus([9])


@pytest.mark.slow
def test_a_destroyed_frame_is_sent_again_and_too_many_errors_make_the_node_bus_off(slow_rig) -> None:
    import can

    chain, nodes, network = slow_rig
    heard: list[can.Message] = []
    network.notifier.add_listener(heard.append)
    attempts = {"n": 0}

    def every_other(node: int, cob_id: int, data: bytes) -> str:  # node 1's answers: every other try destroyed
        if node != 1:
            return "send"
        attempts["n"] += 1
        return "error" if attempts["n"] % 2 else "send"

    chain.frame_filter = every_other
    assert nodes[1].sdo["Device type"].raw & 0xFFFF == 402  # through on its second try
    assert sum(1 for m in heard if m.is_error_frame) == 1
    assert chain.transmit_errors[1] == 8 - 1  # +8 for the error, -1 for the frame sent
    chain.frame_filter = lambda node, cob_id, data: "error" if node == 1 else "send"
    nodes[1].sdo.RESPONSE_TIMEOUT = 0.5
    with pytest.raises(Exception, match="No SDO response"):
        _ = nodes[1].sdo["Device type"].raw
    assert 1 in chain.off_bus  # its transmit error counter went past 255: 32 more errors from 7
    assert sum(1 for m in heard if m.is_error_frame) == 1 + 32
    assert nodes[2].sdo["Device type"].raw & 0xFFFF == 402  # the other node goes on
    chain.frame_filter = None
    chain.set_off_bus([1], False)
    assert chain.transmit_errors[1] == 0
    assert nodes[1].sdo["Device type"].raw & 0xFFFF == 402
