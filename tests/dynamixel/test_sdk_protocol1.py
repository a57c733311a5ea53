"""MX-64 with Protocol 1.0 firmware (model 310) through the unmodified dynamixel-sdk on a pty."""

import time

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncWrite

from snake_hil.dynamixel.protocol import Decoder, Instruction, Packet, encode_instruction1

pytestmark = pytest.mark.snake_hil_bus(n=4, protocol=1, timing=False)

CW_LIMIT, CCW_LIMIT, TORQUE, LED, GOAL, SPEED, PRESENT, PRESENT_SPEED = 6, 8, 24, 25, 30, 32, 36, 38


def test_ping_read_write(sdk) -> None:
    port, h, bus = sdk
    assert h.ping(port, 2) == (310, COMM_SUCCESS, 0)
    assert h.ping(port, 9)[1] == COMM_RX_TIMEOUT
    assert h.read1ByteTxRx(port, 1, 2) == (39, COMM_SUCCESS, 0)  # firmware
    assert h.write1ByteTxRx(port, 1, LED, 1) == (COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 1, LED)[0] == 1
    assert h.write1ByteTxRx(port, 1, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, 1, GOAL, 1000) == (COMM_SUCCESS, 0)
    assert h.read2ByteTxRx(port, 1, PRESENT)[0] == 1000
    assert h.write2ByteTxOnly(port, 3, GOAL, 100) == COMM_SUCCESS
    time.sleep(0.05)
    assert bus.read_register(3, "Goal Position") == 100


def test_error_bits(sdk) -> None:
    port, h, _ = sdk
    assert h.write2ByteTxRx(port, 1, GOAL, 5000)[1] & 0x08  # range error bit
    assert h.write2ByteTxRx(port, 1, PRESENT, 5)[1] & 0x08
    assert h.write1ByteTxRx(port, 1, GOAL, 5)[1] & 0x08  # half a register


def test_wheel_mode_and_speed_encoding(sdk) -> None:
    port, h, bus = sdk
    assert h.write2ByteTxRx(port, 2, CW_LIMIT, 0) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, 2, CCW_LIMIT, 0) == (COMM_SUCCESS, 0)  # both 0: wheel mode
    assert h.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, 2, SPEED, 1024 + 100) == (COMM_SUCCESS, 0)  # CW at 100 units
    assert bus.ideal[2].goal_velocity == pytest.approx(-100 * 0.114 * 2 * 3.141592653589793 / 60)
    time.sleep(0.1)
    speed = h.read2ByteTxRx(port, 2, PRESENT_SPEED)[0]
    assert speed & 0x400
    assert (speed & 0x3FF) == 100


def test_reg_write_action_reset_and_sync_write(sdk) -> None:
    port, h, bus = sdk
    assert h.regWriteTxRx(port, 4, LED, 1, [1]) == (COMM_SUCCESS, 0)
    assert bus.read_register(4, "LED") == 0
    h.action(port, 4)
    time.sleep(0.05)
    assert bus.read_register(4, "LED") == 1
    group = GroupSyncWrite(port, h, GOAL, 2)
    for i in (1, 2, 3):
        group.addParam(i, [i * 10, 0])
    assert group.txPacket() == COMM_SUCCESS
    time.sleep(0.05)
    assert [bus.read_register(i, "Goal Position") for i in (1, 2, 3)] == [10, 20, 30]
    assert h.write1ByteTxRx(port, 3, 5, 20) == (COMM_SUCCESS, 0)  # Return Delay Time
    assert h.factoryReset(port, 3)[0] == COMM_SUCCESS
    time.sleep(0.05)
    assert h.ping(port, 3)[1] == COMM_RX_TIMEOUT  # reset to ID 1
    assert bus.devices[2].memory.get("Return Delay Time") == 250


def test_bulk_read_hand_built(sdk) -> None:
    """dynamixel-sdk 4.1.0's Protocol 1.0 bulk read raises TypeError, so the packet is built here."""
    port, _, _ = sdk
    params = bytes([0x00, 2, 1, 0, 1, 2, 2])  # [len, id, addr]: ID 1 model number, ID 2 firmware
    port.clearPort()
    port.writePort(encode_instruction1(0xFE, Instruction.BULK_READ, params))
    decoder, packets = Decoder(1), []
    deadline = time.monotonic() + 0.5
    while len(packets) < 2 and time.monotonic() < deadline:
        packets += [p for p in decoder.feed(port.readPort(64)) if isinstance(p, Packet)]
    assert [(p.id, p.params) for p in packets] == [(1, bytes([310 & 0xFF, 310 >> 8])), (2, bytes([39]))]
