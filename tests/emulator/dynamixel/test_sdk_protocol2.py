"""Every MX-64(2.0) instruction through the unmodified dynamixel-sdk on a real pty."""

import time

import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PortHandler,
)

from snake_hil.emulator.dynamixel.device import HW_OVERLOAD
from snake_hil.wire.dynamixel.protocol import Instruction, encode_instruction2

pytestmark = pytest.mark.snake_hil_bus(n=6, protocol=2, timing=False)

TORQUE, LED, SRL, GOAL_VELOCITY, GOAL_POSITION, PRESENT_POSITION = 64, 65, 68, 104, 116, 132
OPERATING_MODE, RETURN_DELAY, ID_ADDR, BAUD, MODEL, HW_ERROR, WATCHDOG = 11, 9, 7, 8, 0, 70, 98


def test_ping_and_broadcast_ping(sdk) -> None:
    port, h, _ = sdk
    assert h.ping(port, 3) == (311, COMM_SUCCESS, 0)
    assert h.ping(port, 42)[1] == COMM_RX_TIMEOUT
    found, result = h.broadcastPing(port)
    assert result == COMM_SUCCESS
    assert found == {i: [311, 45] for i in range(1, 11)}


def test_reads_and_writes_of_every_size(sdk) -> None:
    port, h, bus = sdk
    assert h.read2ByteTxRx(port, 1, MODEL) == (311, COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 1, RETURN_DELAY) == (250, COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 2, LED, 1) == (COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 2, LED)[0] == 1
    assert h.write2ByteTxRx(port, 2, 84, 1200) == (COMM_SUCCESS, 0)  # Position P Gain
    assert h.read2ByteTxRx(port, 2, 84)[0] == 1200
    assert h.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 2, GOAL_POSITION, 3000) == (COMM_SUCCESS, 0)
    assert h.read4ByteTxRx(port, 2, PRESENT_POSITION)[0] == 3000  # ideal servo: at the goal
    assert bus.read_register(2, "Goal Position") == 3000
    assert h.write1ByteTxOnly(port, 3, LED, 1) == COMM_SUCCESS
    assert h.write2ByteTxOnly(port, 3, 84, 900) == COMM_SUCCESS
    assert h.write4ByteTxOnly(port, 3, 24, 20) == COMM_SUCCESS  # Moving Threshold (EEPROM, torque off)
    time.sleep(0.05)
    assert (bus.read_register(3, "LED"), bus.read_register(3, "Position P Gain"),
            bus.read_register(3, "Moving Threshold")) == (1, 900, 20)
    data, result, _error = h.readTxRx(port, 1, 0, 7)
    assert result == COMM_SUCCESS
    assert data[:2] == [311 & 0xFF, 311 >> 8]
    assert data[6] == 45


def test_error_statuses(sdk) -> None:
    port, h, _ = sdk
    assert h.write2ByteTxRx(port, 1, MODEL, 5)[1] == 7  # read-only: Access Error
    assert h.write1ByteTxRx(port, 1, SRL, 3)[1] == 4  # out of range: Data Range Error
    assert h.write1ByteTxRx(port, 1, PRESENT_POSITION, 0)[1] == 7
    assert h.write1ByteTxRx(port, 1, GOAL_POSITION, 0)[1] == 5  # 1 of 4 bytes: Data Length Error
    assert h.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 1, OPERATING_MODE, 1)[1] == 7  # EEPROM locked while torque on
    assert h.write4ByteTxRx(port, 1, GOAL_POSITION, 5000)[1] == 6  # beyond Max Position Limit
    _, result, error = h.readTxRx(port, 1, 650, 20)  # past the end of the table (661): no parameters
    assert (result, error) == (COMM_SUCCESS, 7)


def test_velocity_mode_drives_the_backend(sdk) -> None:
    port, h, bus = sdk
    assert h.write1ByteTxRx(port, 4, OPERATING_MODE, 1) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 4, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 4, GOAL_VELOCITY, 100) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 4, GOAL_VELOCITY, 2000)[1] == 4  # beyond the register range
    assert bus.ideal[4].goal_velocity == pytest.approx(100 * 0.229 * 2 * 3.141592653589793 / 60)
    start = h.read4ByteTxRx(port, 4, PRESENT_POSITION)[0]
    time.sleep(0.2)
    later, result, _ = h.read4ByteTxRx(port, 4, PRESENT_POSITION)
    assert result == COMM_SUCCESS
    assert later > start
    assert h.read1ByteTxRx(port, 4, 122)[0] == 1  # Moving


def test_reg_write_and_action(sdk) -> None:
    port, h, bus = sdk
    assert h.regWriteTxRx(port, 5, LED, 1, [1]) == (COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 5, 69)[0] == 1  # Registered Instruction
    assert bus.read_register(5, "LED") == 0
    assert h.action(port, 5) == COMM_SUCCESS
    time.sleep(0.05)
    assert bus.read_register(5, "LED") == 1
    assert h.read1ByteTxRx(port, 5, 69)[0] == 0


def test_factory_reset_reboot_and_clear(sdk) -> None:
    port, h, bus = sdk
    assert h.write1ByteTxRx(port, 6, RETURN_DELAY, 10) == (COMM_SUCCESS, 0)
    assert h.factoryReset(port, 6, 0x02) == (COMM_SUCCESS, 0)  # keep ID and baud
    assert h.read1ByteTxRx(port, 6, RETURN_DELAY)[0] == 250
    assert h.write1ByteTxRx(port, 7, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 7, LED, 1) == (COMM_SUCCESS, 0)
    assert h.reboot(port, 7) == (COMM_SUCCESS, 0)
    assert (h.read1ByteTxRx(port, 7, TORQUE)[0], h.read1ByteTxRx(port, 7, LED)[0]) == (0, 0)
    assert h.clearMultiTurn(port, 7) == (COMM_SUCCESS, 0)
    assert h.factoryReset(port, 8, 0xFF) == (COMM_SUCCESS, 0)  # everything: ID back to 1
    assert h.ping(port, 8)[1] == COMM_RX_TIMEOUT
    assert len(bus.chain.by_id(1)) == 2


def test_group_sync_and_bulk(sdk) -> None:
    port, h, _bus = sdk
    ids = list(range(1, 11))
    sync_write = GroupSyncWrite(port, h, LED, 1)
    for i in ids:
        assert sync_write.addParam(i, [i % 2])
    assert sync_write.txPacket() == COMM_SUCCESS
    sync_read = GroupSyncRead(port, h, LED, 1)
    for i in ids:
        assert sync_read.addParam(i)
    assert sync_read.txRxPacket() == COMM_SUCCESS
    assert [sync_read.getData(i, LED, 1) for i in ids] == [i % 2 for i in ids]
    bulk_write = GroupBulkWrite(port, h)
    assert bulk_write.addParam(1, 84, 2, [0x10, 0x02])
    assert bulk_write.addParam(2, RETURN_DELAY, 1, [7])
    assert bulk_write.txPacket() == COMM_SUCCESS
    bulk_read = GroupBulkRead(port, h)
    assert bulk_read.addParam(1, 84, 2)
    assert bulk_read.addParam(2, RETURN_DELAY, 1)
    assert bulk_read.addParam(3, MODEL, 2)
    assert bulk_read.txRxPacket() == COMM_SUCCESS
    assert (bulk_read.getData(1, 84, 2), bulk_read.getData(2, RETURN_DELAY, 1), bulk_read.getData(3, MODEL, 2)) == (
        0x0210, 7, 311)


def test_silent_servo_silences_the_rest_of_a_sync_read(sdk) -> None:
    port, h, bus = sdk
    bus.set_silent(3)
    sync_read = GroupSyncRead(port, h, MODEL, 2)
    for i in (1, 2, 3, 4):
        sync_read.addParam(i)
    assert sync_read.txRxPacket() == COMM_RX_TIMEOUT
    assert h.ping(port, 4) == (311, COMM_SUCCESS, 0)  # not silent by itself
    # on the wire: 1 and 2 answer, 3 is silent, and 4 never gets its turn
    request = encode_instruction2(0xFE, Instruction.SYNC_READ, bytes([MODEL, 0, 2, 0, 1, 2, 3, 4]))
    assert [r.ids for r in bus.chain.receive(request, 0.0)] == [(1,), (2,)]


def test_status_return_level_and_duplicate_ids(sdk) -> None:
    port, h, bus = sdk
    # the status of this write is already governed by the new level 0: none comes
    assert h.write1ByteTxRx(port, 9, SRL, 0)[0] == COMM_RX_TIMEOUT
    assert h.write1ByteTxRx(port, 9, LED, 1)[0] == COMM_RX_TIMEOUT  # level 0: no status for writes
    assert h.read1ByteTxRx(port, 9, LED)[1] == COMM_RX_TIMEOUT
    assert h.ping(port, 9)[1] == COMM_SUCCESS  # PING is always answered
    assert bus.read_register(9, "LED") == 1
    assert h.write1ByteTxRx(port, 10, ID_ADDR, 2) == (COMM_SUCCESS, 0)
    assert h.ping(port, 2)[1] in (COMM_RX_CORRUPT, COMM_RX_TIMEOUT)  # two servos answer at once


def test_hardware_error_alert_until_reboot(sdk) -> None:
    port, h, bus = sdk
    assert h.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    bus.raise_hardware_error(1, HW_OVERLOAD)
    value, result, error = h.read1ByteTxRx(port, 1, HW_ERROR)
    assert (value, result) == (HW_OVERLOAD, COMM_SUCCESS)
    assert error & 0x80  # Alert bit in every status
    assert h.read1ByteTxRx(port, 1, TORQUE)[0] == 0  # Shutdown turned torque off
    assert h.write1ByteTxRx(port, 1, TORQUE, 1)[0] == COMM_SUCCESS
    assert h.read1ByteTxRx(port, 1, TORQUE)[0] == 0  # stays off until REBOOT
    assert h.reboot(port, 1)[0] == COMM_SUCCESS
    assert h.read1ByteTxRx(port, 1, HW_ERROR) == (0, COMM_SUCCESS, 0)


def test_bus_watchdog_stops_the_servo(sdk) -> None:
    port, h, bus = sdk
    assert h.write1ByteTxRx(port, 2, OPERATING_MODE, 1) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 2, WATCHDOG, 5) == (COMM_SUCCESS, 0)  # 100 ms
    assert h.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 2, GOAL_VELOCITY, 50) == (COMM_SUCCESS, 0)
    time.sleep(0.3)
    assert bus.ideal[2].goal_velocity == 0.0
    assert h.read1ByteTxRx(port, 2, WATCHDOG)[0] == 255  # reads -1
    assert h.write4ByteTxRx(port, 2, GOAL_VELOCITY, 50)[1] == 4  # refused until cleared
    assert h.write1ByteTxRx(port, 2, WATCHDOG, 0) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 2, GOAL_VELOCITY, 50) == (COMM_SUCCESS, 0)


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_servos_after_a_silent_one_still_hear_the_sync_read(sdk) -> None:
    """Their replies never come (each waits for its predecessor), but the instruction reached them."""
    port, h, bus = sdk
    # a 500 ms watchdog (the register counts 20 ms): a loaded machine may leave 100 ms between two
    # of this loop's packets, which a 100 ms one took for silence
    for i in (2, 4):
        assert h.write1ByteTxRx(port, i, WATCHDOG, 25) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, i, TORQUE, 1) == (COMM_SUCCESS, 0)
    bus.device(3).silent = True
    group = GroupSyncRead(port, h, PRESENT_POSITION, 4)
    for i in (1, 2, 3, 4):
        group.addParam(i)
    began = time.monotonic()
    while time.monotonic() - began < 1.0:  # twice the watchdog of sync reads only, each timing out at servo 3
        assert group.txRxPacket() == COMM_RX_TIMEOUT
        time.sleep(0.05)
    assert not bus.device(2).watchdog_expired
    assert not bus.device(4).watchdog_expired  # after the silent servo, yet addressed
    deadline = time.monotonic() + 5.0  # a bound, not a timing: with no traffic at all it does expire
    while not bus.device(4).watchdog_expired and time.monotonic() < deadline:
        time.sleep(0.05)
    assert bus.device(4).watchdog_expired


def test_wrong_baud_is_silent(dxl_bus) -> None:
    port = PortHandler(dxl_bus.port)
    assert port.openPort()
    assert port.setBaudRate(57600)
    try:
        from dynamixel_sdk import PacketHandler

        assert PacketHandler(2.0).ping(port, 1)[1] == COMM_RX_TIMEOUT
    finally:
        port.closePort()


def test_fast_sync_and_bulk_read_silent_by_default(sdk) -> None:
    port, h, _ = sdk
    group = GroupSyncRead(port, h, MODEL, 2)
    for i in (1, 2, 3):
        group.addParam(i)
    assert group.fastSyncRead() == COMM_RX_TIMEOUT  # MX(2.0) does not answer 0x8A


def test_fast_sync_and_bulk_read_when_enabled() -> None:
    from dynamixel_sdk import PacketHandler

    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.dynamixel.chain import TimingModel
    from snake_hil.wire.wiring import default_wiring

    with EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False), fast_read=True) as bus:
        port = PortHandler(bus.port)
        assert port.openPort()
        assert port.setBaudRate(1_000_000)
        try:
            h = PacketHandler(2.0)
            assert h.write1ByteTxRx(port, 2, RETURN_DELAY, 17) == (COMM_SUCCESS, 0)
            group = GroupSyncRead(port, h, MODEL, 2)
            for i in (1, 2, 3):
                group.addParam(i)
            assert group.fastSyncRead() == COMM_SUCCESS
            assert [group.getData(i, MODEL, 2) for i in (1, 2, 3)] == [311, 311, 311]
            bulk = GroupBulkRead(port, h)
            bulk.addParam(1, MODEL, 2)
            bulk.addParam(2, RETURN_DELAY, 1)
            assert bulk.fastBulkRead() == COMM_SUCCESS
            assert (bulk.getData(1, MODEL, 2), bulk.getData(2, RETURN_DELAY, 1)) == (311, 17)
        finally:
            port.closePort()
