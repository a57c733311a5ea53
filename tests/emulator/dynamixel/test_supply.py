"""Supply voltage, internal temperature and Realtime Tick of the emulated servos, through the SDK.

Facts (ROBOTIS e-Manual, MX-64(2.0)): Present Input Voltage (144, 0.1 V), Present Temperature
(146, 1 C), Realtime Tick (120, ms, 0..32767); Hardware Error Status bit 0 Input Voltage Error
(outside Min/Max Voltage Limit, 9.5..16 V by default), bit 2 Overheating (above Temperature Limit,
80 C); the default Shutdown (52) lists overheating, not the input voltage; the Alert bit (0x80) of
every status while any hardware error is set; only REBOOT clears it.
"""

from __future__ import annotations

import time

import pytest
from dynamixel_sdk import COMM_SUCCESS

pytestmark = pytest.mark.snake_hil_bus(n=6, protocol=2, timing=False)

TORQUE, HW_ERROR, REALTIME_TICK, INPUT_VOLTAGE, TEMPERATURE = 64, 70, 120, 144, 146
ALERT = 0x80


def test_voltage_and_temperature_read_as_set(sdk) -> None:
    port, h, bus = sdk
    assert h.read2ByteTxRx(port, 3, INPUT_VOLTAGE) == (120, COMM_SUCCESS, 0)  # the rated 12 V
    assert h.read1ByteTxRx(port, 3, TEMPERATURE) == (30, COMM_SUCCESS, 0)
    bus.set_supply(3, voltage=11.1, temperature=47.4)
    assert h.read2ByteTxRx(port, 3, INPUT_VOLTAGE) == (111, COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 3, TEMPERATURE) == (47, COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 3, HW_ERROR) == (0, COMM_SUCCESS, 0)  # within the limits


def test_a_brown_out_raises_the_voltage_error_but_keeps_the_torque(sdk) -> None:
    port, h, bus = sdk
    assert h.write1ByteTxRx(port, 2, TORQUE, 1) == (COMM_SUCCESS, 0)
    bus.set_supply(2, voltage=8.0)  # below Min Voltage Limit (9.5 V)
    value, result, error = h.read1ByteTxRx(port, 2, HW_ERROR)
    assert (value & 0x01, result, error & ALERT) == (0x01, COMM_SUCCESS, ALERT)
    assert h.read1ByteTxRx(port, 2, TORQUE)[0] == 1  # not in the default Shutdown: the torque stays on


def test_overheating_turns_the_torque_off_until_a_reboot_with_a_cool_servo(sdk) -> None:
    port, h, bus = sdk
    assert h.write1ByteTxRx(port, 4, TORQUE, 1) == (COMM_SUCCESS, 0)
    bus.set_supply(4, temperature=85.0)  # above the Temperature Limit (80 C)
    value, _, error = h.read1ByteTxRx(port, 4, HW_ERROR)
    assert value & 0x04
    assert error & ALERT
    assert h.read1ByteTxRx(port, 4, TORQUE)[0] == 0
    assert h.reboot(port, 4)[0] == COMM_SUCCESS
    time.sleep(0.05)
    assert h.read1ByteTxRx(port, 4, HW_ERROR)[0] & 0x04  # still hot: the error is back at boot
    bus.set_supply(4, temperature=40.0)
    assert h.reboot(port, 4)[0] == COMM_SUCCESS
    time.sleep(0.05)
    assert h.read1ByteTxRx(port, 4, HW_ERROR) == (0, COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, 4, TORQUE, 1) == (COMM_SUCCESS, 0)


def test_realtime_tick_counts_milliseconds(sdk) -> None:
    port, h, _ = sdk
    first, result, _ = h.read2ByteTxRx(port, 1, REALTIME_TICK)
    assert result == COMM_SUCCESS
    time.sleep(0.2)
    second = h.read2ByteTxRx(port, 1, REALTIME_TICK)[0]
    elapsed = (second - first) % 32768
    assert 150 <= elapsed <= 1000  # 200 ms of the bus clock (a loaded machine answers late, never early)


def test_protocol_1_servos_report_their_own_error_bits_and_clear_them() -> None:
    """Protocol 1.0 (AX-12A, no REBOOT): the status error byte carries Input Voltage (0x01) while the
    supply is out of its limits, and loses it when the supply is back."""
    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.dynamixel.chain import TimingModel
    from snake_hil.wire.wiring import load_wiring
    from tests.emulator.dynamixel.conftest import sdk_on
    from tests.paths import ROOT

    with EmulatedBus(load_wiring(ROOT / "bus" / "mixed_models_p1.toml"), timing=TimingModel(enabled=False)) as bus, \
            sdk_on(bus) as (port, h):
        assert h.read1ByteTxRx(port, 1, 42) == (120, COMM_SUCCESS, 0)  # AX-12A Present Voltage, 12 V
        bus.set_supply(1, voltage=4.0)  # below its Min Voltage Limit
        assert h.read1ByteTxRx(port, 1, 42) == (40, COMM_SUCCESS, 0x01)
        bus.set_supply(1, voltage=11.0)
        assert h.read1ByteTxRx(port, 1, 42) == (110, COMM_SUCCESS, 0)


MOVING_STATUS, PROFILE_ACCELERATION, PROFILE_VELOCITY, GOAL_POSITION = 123, 108, 112, 116


@pytest.mark.slow
def test_moving_status_reports_the_profile_and_the_arrival(sdk) -> None:
    """Facts (e-Manual, Moving Status(123)): bits 4-5 the profile type (0x00 none, 0x10 rectangular,
    0x20 triangular, 0x30 trapezoidal), bit 1 Profile Ongoing, bit 0 In-Position."""
    port, h, _ = sdk
    assert h.write1ByteTxRx(port, 6, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, 6, GOAL_POSITION, 2100) == (COMM_SUCCESS, 0)
    assert h.read1ByteTxRx(port, 6, MOVING_STATUS) == (0x01, COMM_SUCCESS, 0)  # no profile: there at once
    assert h.write4ByteTxRx(port, 6, PROFILE_VELOCITY, 20) == (COMM_SUCCESS, 0)  # 4.6 rpm, no acceleration
    assert h.write4ByteTxRx(port, 6, GOAL_POSITION, 3100) == (COMM_SUCCESS, 0)  # 88 degrees away: ~3 s
    seen = set()
    deadline = time.monotonic() + 8.0
    while time.monotonic() < deadline:
        status = h.read1ByteTxRx(port, 6, MOVING_STATUS)[0]
        seen.add(status)
        if status & 0x01:
            break
        time.sleep(0.05)
    assert 0x12 in seen  # rectangular, on its way
    assert status == 0x11  # rectangular, arrived
    assert h.write4ByteTxRx(port, 6, PROFILE_ACCELERATION, 10) == (COMM_SUCCESS, 0)
    # with an acceleration and no distance left to go: a triangular profile
    assert h.read1ByteTxRx(port, 6, MOVING_STATUS)[0] == 0x21
