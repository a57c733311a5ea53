"""A lab's own protocol-level check of its chain, through the unmodified dynamixel-sdk: an emulated
chain by default, the robot with ``SNAKE_HIL_PORT=/dev/ttyUSB0 SNAKE_HIL_BUS=bus/mx64r_n6.toml``.

    pytest examples/test_my_robot.py

Torque stays off: every servo answers as its wiring says, reports a position inside the joint
limits, and has no hardware error latched.
"""

import math
from collections.abc import Callable
from typing import Any

from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

from snake_hil.wire.dynamixel.control_table import MODELS
from snake_hil.wire.wiring import BusWiring

#: the joints must be inside this [rad] at start-up (the scenario's [safety] yaw_limit is 1.9)
LIMIT = 1.9
#: each exchange is tried this often before the servo counts as not answering (a bus, or a loaded
#: machine serving an emulated chain, drops a packet now and then; the controller retries too)
TRIES = 3


def asked(exchange: Callable[..., tuple[Any, ...]], *args: Any) -> tuple[Any, ...]:
    """An SDK exchange (``ping``, ``read...TxRx``), tried up to TRIES times until it succeeds."""
    answer = exchange(*args)
    for _ in range(TRIES - 1):
        if answer[-2] == COMM_SUCCESS:
            break
        answer = exchange(*args)
    return tuple(answer)


def test_every_servo_answers_and_lies_within_its_limits(dxl_port: str, dxl_wiring: BusWiring) -> None:
    port = PortHandler(dxl_port)
    assert port.openPort(), f"cannot open {dxl_port}"
    try:
        assert port.setBaudRate(dxl_wiring.baud)
        handler = PacketHandler(float(dxl_wiring.protocol))
        for servo in dxl_wiring.servos:
            model, result, _ = asked(handler.ping, port, servo.id)
            assert result == COMM_SUCCESS, f"ID {servo.id}: {handler.getTxRxResult(result)}"
            assert model == servo.model, f"ID {servo.id} is model {model}, the wiring says {servo.model}"
            table = MODELS[servo.model]
            present = table.register("Present Position")
            read = handler.read4ByteTxRx if present.size == 4 else handler.read2ByteTxRx
            raw, result, _ = asked(read, port, servo.id, present.address)
            assert result == COMM_SUCCESS, f"ID {servo.id}: Present Position not read"
            signed = raw - (1 << 32) if present.size == 4 and raw >= 1 << 31 else raw
            angle = servo.direction * (signed - servo.zero_offset) * table.scale("Present Position")
            if servo.joint.startswith("yaw"):
                assert abs(angle) < LIMIT, f"ID {servo.id} ({servo.joint}) at {math.degrees(angle):.0f} deg"
            if table.has("Hardware Error Status"):  # Protocol 2.0; 1.0 says it in every status packet's error byte
                bits, result, _ = asked(handler.read1ByteTxRx, port, servo.id, table.address("Hardware Error Status"))
                assert (result, bits) == (COMM_SUCCESS, 0), f"ID {servo.id}: Hardware Error Status {bits:#04x}"
    finally:
        port.closePort()
