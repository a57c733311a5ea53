"""The emulator's shortcuts (goal writes, partial refresh, watchdog deadline, per-packet ID index)
behave like the general path: driven through the unmodified dynamixel-sdk on an in-process port."""

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupBulkWrite, GroupSyncRead, GroupSyncWrite, PacketHandler

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.device import HW_OVERLOAD
from snake_hil.emulator.dynamixel.link import InProcessPort
from snake_hil.wire.wiring import default_wiring

TORQUE, GOAL_VELOCITY, GOAL_POSITION, PRESENT_VELOCITY, PRESENT_POSITION = 64, 104, 116, 128, 132
OPERATING_MODE, ID_ADDR, HW_ERROR, WATCHDOG, VELOCITY_LIMIT, MAX_POS, MIN_POS = 11, 7, 70, 98, 44, 48, 52
DATA_RANGE, DATA_LIMIT = 4, 6


@pytest.fixture
def inproc() -> tuple[InProcessPort, PacketHandler, EmulatedBus]:
    bus = EmulatedBus(default_wiring(3))  # IDs 1..4, ideal servos
    port = InProcessPort(bus.chain, VirtualClock(), baudrate=bus.wiring.baud)
    assert port.openPort()
    assert port.setBaudRate(bus.wiring.baud)
    return port, PacketHandler(2.0), bus


def _le(value: int, size: int = 4) -> list[int]:
    return list((value & (1 << 8 * size) - 1).to_bytes(size, "little"))


def _idle(port: InProcessPort, seconds: float) -> None:
    """Let virtual time pass with the bus silent (the port ticks the chain as it waits)."""
    end = port.clock.now() + seconds
    while port.clock.now() < end:
        port.readPort(1)


def test_goal_writes_refused_as_before(inproc) -> None:
    port, h, _ = inproc
    assert h.write4ByteTxRx(port, 1, GOAL_VELOCITY, 2000) == (COMM_SUCCESS, DATA_RANGE)  # off the register
    assert h.write4ByteTxRx(port, 1, VELOCITY_LIMIT, 100) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 1, GOAL_VELOCITY, 101) == (COMM_SUCCESS, DATA_LIMIT)
    assert h.write4ByteTxRx(port, 1, GOAL_VELOCITY, -100) == (COMM_SUCCESS, 0)
    assert h.read4ByteTxRx(port, 1, GOAL_VELOCITY)[0] == (-100) & 0xFFFFFFFF
    assert h.write4ByteTxRx(port, 2, MAX_POS, 3000) == (COMM_SUCCESS, 0)  # position mode (3) by default
    assert h.write4ByteTxRx(port, 2, GOAL_POSITION, 3001) == (COMM_SUCCESS, DATA_LIMIT)
    assert h.write1ByteTxRx(port, 2, OPERATING_MODE, 4) == (COMM_SUCCESS, 0)  # extended: no limits
    assert h.write4ByteTxRx(port, 2, GOAL_POSITION, 5000) == (COMM_SUCCESS, 0)
    assert h.read4ByteTxRx(port, 2, GOAL_POSITION)[0] == 5000
    # a write of Goal Position together with the next register still takes the general path
    assert h.writeTxRx(port, 3, GOAL_POSITION, 8, _le(2100) + _le(0))[0] == COMM_SUCCESS


def test_bulk_goal_writes_reach_the_backends(inproc) -> None:
    port, h, bus = inproc
    for i in (1, 2):
        assert h.write1ByteTxRx(port, i, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 3, OPERATING_MODE, 1) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 3, TORQUE, 1) == (COMM_SUCCESS, 0)
    group = GroupBulkWrite(port, h)
    group.addParam(1, GOAL_POSITION, 4, _le(2048 + 100))
    group.addParam(2, GOAL_POSITION, 4, _le(2048 - 100))
    group.addParam(3, GOAL_VELOCITY, 4, _le(-30))
    assert group.txPacket() == COMM_SUCCESS
    for i, sign in ((1, 1), (2, -1)):
        direction = bus.device(i).config.direction
        assert bus.ideal[i].goal_position == pytest.approx(direction * sign * 100 * 2 * 3.141592653589793 / 4096)
    rpm = 2 * 3.141592653589793 / 60
    assert bus.ideal[3].goal_velocity == pytest.approx(bus.device(3).config.direction * -30 * 0.229 * rpm)
    reader = GroupSyncRead(port, h, PRESENT_POSITION, 4)
    for i in (1, 2):
        reader.addParam(i)
    assert reader.txRxPacket() == COMM_SUCCESS
    assert reader.getData(1, PRESENT_POSITION, 4) == 2148
    assert reader.getData(2, PRESENT_POSITION, 4) == 1948


def test_partial_reads_refresh_what_they_cover(inproc) -> None:
    port, h, bus = inproc
    assert h.write1ByteTxRx(port, 1, OPERATING_MODE, 1) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 1, GOAL_VELOCITY, 40) == (COMM_SUCCESS, 0)
    port.readPort(1)  # let the servo move
    velocity = h.read4ByteTxRx(port, 1, PRESENT_VELOCITY)[0]
    assert velocity == 40 * bus.device(1).config.direction & 0xFFFFFFFF
    data, result, _ = h.readTxRx(port, 1, PRESENT_VELOCITY, 8)  # velocity and position in one read
    assert result == COMM_SUCCESS
    assert data[:4] == _le(velocity)


def test_id_change_in_a_sync_write_is_seen_by_the_next_packet(inproc) -> None:
    port, h, _ = inproc
    group = GroupSyncWrite(port, h, ID_ADDR, 1)
    group.addParam(4, [9])
    assert group.txPacket() == COMM_SUCCESS
    assert h.ping(port, 4)[1] != COMM_SUCCESS
    assert h.ping(port, 9)[1] == COMM_SUCCESS
    reader = GroupSyncRead(port, h, PRESENT_POSITION, 4)
    for i in (1, 9):
        reader.addParam(i)
    assert reader.txRxPacket() == COMM_SUCCESS


def test_hardware_error_alert_in_sync_read_status(inproc) -> None:
    port, h, bus = inproc
    reader = GroupSyncRead(port, h, HW_ERROR, 1)
    for i in (1, 2):
        reader.addParam(i)
    assert reader.txRxPacket() == COMM_SUCCESS
    assert reader.getData(2, HW_ERROR, 1) == 0
    bus.raise_hardware_error(2, HW_OVERLOAD)
    assert reader.txRxPacket() == COMM_SUCCESS
    assert reader.getData(1, HW_ERROR, 1) == 0
    assert reader.getData(2, HW_ERROR, 1) == HW_OVERLOAD
    assert h.read1ByteTxRx(port, 2, HW_ERROR)[2] & 0x80  # the Alert bit
    assert h.write4ByteTxRx(port, 2, GOAL_POSITION, 2048)[1] & 0x80  # in a goal write's status too


def test_watchdog_expires_on_time_with_only_group_traffic(inproc) -> None:
    port, h, bus = inproc
    assert h.write1ByteTxRx(port, 2, WATCHDOG, 5) == (COMM_SUCCESS, 0)  # 100 ms
    writer = GroupSyncWrite(port, h, TORQUE, 1)  # torque on by a group write (no single WRITE)
    writer.addParam(2, [1])
    assert writer.txPacket() == COMM_SUCCESS
    armed = port.clock.now()
    reader = GroupSyncRead(port, h, PRESENT_POSITION, 4)
    reader.addParam(1)
    reader.addParam(2)
    for _ in range(10):  # sync reads every 50 ms keep it alive
        _idle(port, 0.05)
        assert reader.txRxPacket() == COMM_SUCCESS
    assert not bus.device(2).watchdog_expired
    last = port.clock.now()
    _idle(port, 0.095)
    assert not bus.device(2).watchdog_expired
    _idle(port, 0.01)
    assert bus.device(2).watchdog_expired
    assert port.clock.now() - last < 0.106
    assert port.clock.now() - armed > 0.5
    assert h.write4ByteTxRx(port, 2, GOAL_POSITION, 2048) == (COMM_SUCCESS, DATA_RANGE)  # refused until cleared
    assert h.write1ByteTxRx(port, 2, WATCHDOG, 0) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 2, GOAL_POSITION, 2048) == (COMM_SUCCESS, 0)
