"""Indirect Address / Indirect Data on the emulated MX-64(2.0), through the unmodified dynamixel-sdk.

Facts (ROBOTIS e-Manual, MX-64(2.0) control table and "Indirect Address, Indirect Data"): Indirect
Address 1..28 at 168..222 (2 bytes) point Indirect Data 1..28 at 224..251 (1 byte) at any RAM
address 64..661, initially each at its own data byte; 29..56 at 578..632 / 634..661. An Indirect
Data byte inherits the target's size, range and access; a multi-byte register needs all its bytes
mapped. Indirect addresses are EEPROM: written only with the torque off.
"""

from __future__ import annotations

import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite

from snake_hil.wire.dynamixel.control_table import MX64_P2
from tests.emulator.dynamixel.conftest import sdk_on

pytestmark = pytest.mark.snake_hil_bus(n=6, protocol=2, timing=False)

TORQUE, LED, GOAL_POSITION, PRESENT_POSITION, MODEL = 64, 65, 116, 132, 0
INDIRECT_ADDRESS_1, INDIRECT_DATA_1 = 168, 224
INDIRECT_ADDRESS_29, INDIRECT_DATA_29 = 578, 634
DATA_RANGE, DATA_LENGTH, DATA_LIMIT, ACCESS = 4, 5, 6, 7  # Protocol 2.0 status error numbers


def map_bytes(port, h, servo: int, first: int, target: int, size: int) -> None:
    """Point Indirect Address first..first+size-1 at target..target+size-1 (addresses from the e-Manual:
    2 bytes each from 168 for 1..28, from 578 for 29..56)."""
    for k in range(size):
        number = first + k
        address = (INDIRECT_ADDRESS_1 + 2 * (number - 1) if number <= 28
                   else INDIRECT_ADDRESS_29 + 2 * (number - 29))
        assert h.write2ByteTxRx(port, servo, address, target + k) == (COMM_SUCCESS, 0)


def test_the_table_declares_both_banks_from_the_e_manual() -> None:
    assert MX64_P2.address("Indirect Address 1") == 168
    assert MX64_P2.address("Indirect Data 28") == 251
    assert MX64_P2.address("Indirect Address 29") == 578
    assert MX64_P2.address("Indirect Data 56") == 661
    first = MX64_P2.register("Indirect Address 1")
    assert (first.default, first.minimum, first.maximum, first.eeprom) == (224, 64, 661, True)
    assert MX64_P2.register("Indirect Address 56").default == 661


def test_present_position_mapped_into_indirect_data_sync_reads_like_the_register(sdk) -> None:
    """The user's program from the issue: it got an IndexError from GroupSyncRead.getData."""
    port, h, _ = sdk
    servos = (1, 2, 3, 4, 5)
    group = GroupSyncRead(port, h, INDIRECT_DATA_1, 4)
    for servo in servos:
        assert group.addParam(servo)
    assert group.txRxPacket() == COMM_SUCCESS  # unmapped, each Indirect Data byte is its own: 0
    assert [group.getData(servo, INDIRECT_DATA_1, 4) for servo in servos] == [0] * 5
    for servo in servos:
        map_bytes(port, h, servo, 1, PRESENT_POSITION, 4)
    assert group.txRxPacket() == COMM_SUCCESS
    direct = [h.read4ByteTxRx(port, servo, PRESENT_POSITION) for servo in servos]
    assert all(result == COMM_SUCCESS and error == 0 for _, result, error in direct)
    assert [group.getData(servo, INDIRECT_DATA_1, 4) for servo in servos] == [value for value, _, _ in direct]
    assert direct[0][0] == 2048  # the emulated servos stand at their zero offset


def test_fast_sync_read_of_indirect_data() -> None:
    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.dynamixel.chain import TimingModel
    from snake_hil.wire.wiring import default_wiring

    with EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False), fast_read=True) as bus, \
            sdk_on(bus) as (port, h):
        # Model Number is EEPROM: not a target (and the refused write leaves the pointer as it was)
        assert h.write2ByteTxRx(port, 1, INDIRECT_ADDRESS_1, MODEL) == (COMM_SUCCESS, DATA_RANGE)
        assert h.read2ByteTxRx(port, 1, INDIRECT_ADDRESS_1) == (224, COMM_SUCCESS, 0)
        for servo in (1, 2, 3):
            map_bytes(port, h, servo, 1, PRESENT_POSITION, 4)
        group = GroupSyncRead(port, h, INDIRECT_DATA_1, 4)
        for servo in (1, 2, 3):
            group.addParam(servo)
        assert group.fastSyncRead() == COMM_SUCCESS
        expected = [h.read4ByteTxRx(port, servo, PRESENT_POSITION)[0] for servo in (1, 2, 3)]
        assert [group.getData(servo, INDIRECT_DATA_1, 4) for servo in (1, 2, 3)] == expected



def test_writes_through_indirect_data_reach_the_target_register(sdk) -> None:
    port, h, _ = sdk
    map_bytes(port, h, 2, 5, GOAL_POSITION, 4)  # Indirect Data 5..8 -> Goal Position
    map_bytes(port, h, 2, 29, LED, 1)  # the second bank: Indirect Data 29 -> LED
    assert h.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 2, INDIRECT_DATA_1 + 4, 1234) == (COMM_SUCCESS, 0)
    assert h.read4ByteTxRx(port, 2, GOAL_POSITION) == (1234, COMM_SUCCESS, 0)
    assert h.read4ByteTxRx(port, 2, INDIRECT_DATA_1 + 4) == (1234, COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 2, INDIRECT_DATA_29, 1) == (COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 2, LED) == (1, COMM_SUCCESS, 0)
    # a sync write of the indirect goal to several servos, as a controller would
    for servo in (3, 4):
        map_bytes(port, h, servo, 5, GOAL_POSITION, 4)
        assert h.write1ByteTxRx(port, servo, TORQUE, 1) == (COMM_SUCCESS, 0)
    group = GroupSyncWrite(port, h, INDIRECT_DATA_1 + 4, 4)
    for servo, goal in ((3, 1000), (4, 3000)):
        group.addParam(servo, goal.to_bytes(4, "little"))
    assert group.txPacket() == COMM_SUCCESS
    assert [h.read4ByteTxRx(port, servo, GOAL_POSITION)[0] for servo in (3, 4)] == [1000, 3000]


def test_indirect_data_inherits_the_targets_rules(sdk) -> None:
    port, h, _ = sdk
    # range of an Indirect Address: RAM only (64..661)
    assert h.write2ByteTxRx(port, 1, INDIRECT_ADDRESS_1, 10) == (COMM_SUCCESS, DATA_RANGE)
    # a read-only target cannot be written through Indirect Data
    map_bytes(port, h, 1, 1, PRESENT_POSITION, 4)
    assert h.write4ByteTxRx(port, 1, INDIRECT_DATA_1, 5) == (COMM_SUCCESS, ACCESS)
    # half of a 4-byte register mapped: a write of those bytes is a Data Length error
    map_bytes(port, h, 1, 10, GOAL_POSITION, 2)
    assert h.write2ByteTxRx(port, 1, INDIRECT_DATA_1 + 9, 7) == (COMM_SUCCESS, DATA_LENGTH)
    assert h.read4ByteTxRx(port, 1, GOAL_POSITION)[2] == 0
    # the target's range: Goal Position out of the position limits (position mode) -> Data Limit
    map_bytes(port, h, 1, 12, GOAL_POSITION, 4)
    assert h.write4ByteTxRx(port, 1, INDIRECT_DATA_1 + 11, 5000) == (COMM_SUCCESS, DATA_LIMIT)


def test_indirect_addresses_are_locked_while_the_torque_is_on(sdk) -> None:
    port, h, _ = sdk
    assert h.write1ByteTxRx(port, 4, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, 4, INDIRECT_ADDRESS_1, LED) == (COMM_SUCCESS, ACCESS)
    assert h.read2ByteTxRx(port, 4, INDIRECT_ADDRESS_1) == (224, COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 4, TORQUE, 0) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, 4, INDIRECT_ADDRESS_1, LED) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 4, INDIRECT_DATA_1, 1) == (COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 4, LED) == (1, COMM_SUCCESS, 0)


def test_unmapped_indirect_data_is_a_plain_byte(sdk) -> None:
    """Each Indirect Data byte points at itself until mapped: it stores what is written (RW 0..255)."""
    port, h, _ = sdk
    assert h.write1ByteTxRx(port, 5, INDIRECT_DATA_1, 7) == (COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 5, INDIRECT_DATA_1) == (7, COMM_SUCCESS, 0)


def test_reg_write_through_indirect_data_is_checked_at_registration(sdk) -> None:
    port, h, bus = sdk
    map_bytes(port, h, 1, 1, PRESENT_POSITION, 4)  # a read-only target
    result, error = h.regWriteTxRx(port, 1, INDIRECT_DATA_1, 4, [1, 0, 0, 0])
    assert (result, error) == (COMM_SUCCESS, ACCESS)  # refused now, as a direct REG_WRITE would be
    map_bytes(port, h, 1, 5, LED, 1)
    assert h.regWriteTxRx(port, 1, INDIRECT_DATA_1 + 4, 1, [1]) == (COMM_SUCCESS, 0)
    assert bus.read_register(1, "LED") == 0  # registered, not applied
    assert h.action(port, 1) == COMM_SUCCESS  # the SDK does not read ACTION's status: look inside
    time.sleep(0.05)
    assert bus.read_register(1, "LED") == 1


def test_a_packet_that_remaps_and_writes_through_the_same_pointer_is_refused(sdk) -> None:
    """Indirect Address 28 (222..223) and Indirect Data 1 (224) in one write: which applies first is not
    documented, so the servo refuses it (Access Error) and changes nothing."""
    port, h, _ = sdk
    assert h.writeTxRx(port, 2, 222, 3, [LED, 0, 1]) == (COMM_SUCCESS, ACCESS)
    assert h.read2ByteTxRx(port, 2, 222) == (251, COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 2, LED)[0] == 0


def test_indirect_writes_count_for_the_bus_watchdog(sdk) -> None:
    """The chain re-arms a servo's watchdog on writes that may reach Bus Watchdog or Torque Enable:
    through Indirect Data they may, whatever the pointers say."""
    _, _, bus = sdk
    device = bus.device(1)
    assert device.touches_watchdog(INDIRECT_DATA_1, 4)
    assert not device.touches_watchdog(GOAL_POSITION, 4)
