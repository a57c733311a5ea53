"""The USB adapter's latency timer: bytes held until a full USB packet or the timer, on both links."""

import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import Reply
from snake_hil.emulator.dynamixel.link import InProcessPort
from snake_hil.emulator.dynamixel.usb import USB_PACKET_PAYLOAD, usb_delivery
from snake_hil.wire.wiring import default_wiring

PRESENT_POSITION = 132


def test_bytes_wait_for_a_full_usb_packet_or_the_timer() -> None:
    replies = [Reply(0.001 * k, bytes(15), (k,)) for k in range(1, 6)]  # 75 bytes, a status a millisecond
    delivered = usb_delivery(replies, 0.016)
    # the first 62 bytes leave when the fifth status fills the packet; the other 13 a timer later
    assert [len(r.data) for r in delivered] == [USB_PACKET_PAYLOAD, 75 - USB_PACKET_PAYLOAD]
    assert delivered[0].time == pytest.approx(0.005)
    assert delivered[1].time == pytest.approx(0.005 + 0.016)
    assert b"".join(r.data for r in delivered) == b"".join(r.data for r in replies)
    one = usb_delivery([Reply(0.002, bytes(11))], 0.001)  # a short status: the timer after its arrival
    assert one[0].time == pytest.approx(0.003)
    spread = usb_delivery([Reply(0.0, bytes(5)), Reply(0.03, bytes(5))], 0.016)  # the timer ran out between
    assert [r.time for r in spread] == pytest.approx([0.016, 0.046])
    assert usb_delivery(replies, 0.0) == replies


def _sync_read_time(latency_timer: float) -> float:
    bus = EmulatedBus(default_wiring(6))
    clock = VirtualClock()
    port = InProcessPort(bus.chain, clock, latency_timer=latency_timer)
    assert port.openPort()
    group = GroupSyncRead(port, PacketHandler(2.0), PRESENT_POSITION, 4)
    for device in bus.devices:
        group.addParam(device.id)
    start = clock.now()
    assert group.txRxPacket() == COMM_SUCCESS
    return clock.now() - start


def test_a_sync_read_through_the_sdk_waits_one_latency_timer_in_process() -> None:
    plain, ftdi_default = _sync_read_time(0.0), _sync_read_time(0.016)
    # ten 4-byte statuses: 150 bytes, two full USB packets and 26 bytes that wait for the timer
    assert ftdi_default - plain == pytest.approx(0.016, abs=0.002)
    assert _sync_read_time(0.001) - plain == pytest.approx(0.001, abs=0.001)


def test_the_pty_link_holds_a_status_until_the_latency_timer() -> None:
    """On the pty a ping's status comes no sooner than the latency timer (a lower bound only: a
    loaded machine makes it later, never sooner)."""
    bus = EmulatedBus(default_wiring(6))
    path = bus.start(latency_timer=0.016)
    try:
        port = PortHandler(path)
        assert port.openPort()
        try:
            handler = PacketHandler(2.0)
            durations = []
            for _ in range(5):
                start = time.perf_counter()
                if handler.ping(port, 1)[1] == COMM_SUCCESS:
                    durations.append(time.perf_counter() - start)
            assert durations
            assert min(durations) >= 0.016
        finally:
            port.closePort()
    finally:
        bus.stop()
