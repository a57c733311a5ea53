"""The lab's Dynamixel chain, checked through the unmodified dynamixel-sdk only.

Runs against an emulated chain by default, and against the robot with
``SNAKE_HIL_PORT=/dev/ttyUSB0 SNAKE_HIL_BUS=bus/mx64r_n6.toml pytest tests/robot_check`` (torque
stays off; only the LED is written, and put back). Nothing here looks inside the emulator.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler

from snake_hil.wire.dynamixel.control_table import MODELS
from snake_hil.wire.wiring import BusWiring


@pytest.fixture
def sdk(dxl_port: str, dxl_wiring: BusWiring) -> Iterator[tuple[PortHandler, PacketHandler, BusWiring]]:
    port = PortHandler(dxl_port)
    assert port.openPort(), f"cannot open {dxl_port}"
    try:
        assert port.setBaudRate(dxl_wiring.baud)
        yield port, PacketHandler(float(dxl_wiring.protocol)), dxl_wiring
    finally:
        port.closePort()


def test_every_wired_servo_answers_with_its_model(sdk: tuple[PortHandler, PacketHandler, BusWiring]) -> None:
    port, handler, wiring = sdk
    for servo in wiring.servos:
        model, result, _error = handler.ping(port, servo.id)
        assert result == COMM_SUCCESS, f"ID {servo.id} ({servo.joint}): {handler.getTxRxResult(result)}"
        assert model == servo.model, f"ID {servo.id} ({servo.joint}) is model {model}, the wiring says {servo.model}"


def test_no_servo_answers_that_the_wiring_does_not_name(sdk: tuple[PortHandler, PacketHandler, BusWiring]) -> None:
    port, handler, wiring = sdk
    if wiring.protocol != 2:
        pytest.skip("broadcast ping is Protocol 2.0")
    found, result = handler.broadcastPing(port)
    assert result == COMM_SUCCESS
    assert sorted(found) == sorted(s.id for s in wiring.servos)  # duplicates would collide into garbage


def test_one_sync_read_gets_every_position_fast(sdk: tuple[PortHandler, PacketHandler, BusWiring]) -> None:
    port, handler, wiring = sdk
    if wiring.protocol != 2:
        pytest.skip("the SDK has no sync read in Protocol 1.0")
    table = MODELS[wiring.servos[0].model]
    present = table.register("Present Position")
    reader = GroupSyncRead(port, handler, present.address, present.size)
    for servo in wiring.servos:
        assert reader.addParam(servo.id)
    times = []
    for _ in range(20):
        started = time.perf_counter()
        assert reader.txRxPacket() == COMM_SUCCESS
        times.append(time.perf_counter() - started)
        for servo in wiring.servos:
            assert reader.isAvailable(servo.id, present.address, present.size)
    # a control tick of 20 ms has room for this exchange; a 16 ms USB latency timer does not leave it.
    # A property of the lab's adapter, checked on the robot; an emulated chain on a shared machine
    # answers when it is scheduled (its timing is benchmarks/bus.py's)
    # (the docs' tests point SNAKE_HIL_PORT at an emulated robot and say so: SNAKE_HIL_PORT_EMULATED)
    if os.environ.get("SNAKE_HIL_PORT") and not os.environ.get("SNAKE_HIL_PORT_EMULATED"):
        assert sorted(times)[len(times) // 2] < 0.010, f"median sync read {1e3 * sorted(times)[10]:.1f} ms"


def test_writes_are_confirmed_and_read_back(sdk: tuple[PortHandler, PacketHandler, BusWiring]) -> None:
    """The controller counts a servo as stopped only when its status confirms the write: every
    servo must answer writes (Status Return Level 2). Checked on the LED, which moves nothing."""
    port, handler, wiring = sdk
    for servo in wiring.servos:
        table = MODELS[servo.model]
        level, result, _ = handler.read1ByteTxRx(port, servo.id, table.address("Status Return Level"))
        assert result == COMM_SUCCESS
        assert level == 2, f"ID {servo.id}: Status Return Level {level}; the safe stop needs 2"
        led = table.address("LED")
        for value in (1, 0):
            result, error = handler.write1ByteTxRx(port, servo.id, led, value)
            assert (result, error & 0x7F) == (COMM_SUCCESS, 0), f"ID {servo.id}: LED write {value}"
            read, result, _ = handler.read1ByteTxRx(port, servo.id, led)
            assert (result, read) == (COMM_SUCCESS, value)


@pytest.mark.hardware
def test_the_usb_adapter_answers_at_once(dxl_port: str) -> None:
    """FTDI adapters wait 16 ms before passing bytes on unless told 1 ms (README, swap to the robot)."""
    if not os.environ.get("SNAKE_HIL_PORT"):
        pytest.skip("needs the lab's chain (SNAKE_HIL_PORT)")
    device = Path(os.path.realpath(dxl_port)).name
    timer = Path(f"/sys/bus/usb-serial/devices/{device}/latency_timer")
    if not timer.exists():
        pytest.skip(f"{dxl_port} is not a USB serial adapter with a latency timer")
    assert int(timer.read_text()) == 1, f"echo 1 > {timer}"
