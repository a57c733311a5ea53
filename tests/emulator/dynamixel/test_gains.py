"""Position P / I / D Gain written through the unmodified dynamixel-sdk tune the simulated servo's
position loop (a PyBullet servo bench: each servo turns a free rotor).

Facts (ROBOTIS e-Manual, MX-64(2.0) control table): Position D Gain (80), I Gain (82), P Gain (84),
two bytes each, RAM, initial 0 / 0 / 850, range 0-16383; KPP = P / 128, KPI = I / 65536, KPD = D /
16. MX-64 (1.0) control table: D Gain (26), I Gain (27), P Gain (28), one byte each, initial
0 / 0 / 32 -- a loop whose scaling onto 2.0's is not published: the emulator stores them only.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite, PacketHandler, PortHandler

from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.sim.bench import ServoBench
from snake_hil.sim.servo import POSITION_LOOP_PERIOD, Mx64Params
from snake_hil.wire.dynamixel.control_table import MODELS, MX64_P2
from snake_hil.wire.wiring import load_wiring
from tests.emulator.dynamixel.conftest import sdk_on
from tests.paths import ROOT

D_GAIN, I_GAIN, P_GAIN = 80, 82, 84
TORQUE, GOAL_POSITION, PRESENT_POSITION = 64, 116, 132
P1_D_GAIN, P1_I_GAIN, P1_P_GAIN = 26, 27, 28
SCALE = Mx64Params().position_gain_scale
DEFAULT_GAIN = 850 / 128 * SCALE  # velocity command per rad of error [1/s]

WIRING = load_wiring(ROOT / "bus" / "sim6.toml")  # ten MX-64(2.0), IDs 1-10
JOINTS = [servo.joint for servo in WIRING.servos]
INDEX_OF = {servo.id: JOINTS.index(servo.joint) for servo in WIRING.servos}


@pytest.fixture
def chain() -> Iterator[tuple[ServoBench, EmulatedBus, PortHandler, PacketHandler]]:
    with ServoBench(JOINTS, inertia=0.002) as bench, \
            EmulatedBus(WIRING, backends={j: bench.handle(j) for j in JOINTS},
                        timing=TimingModel(enabled=False)) as bus, sdk_on(bus) as (port, h):
        yield bench, bus, port, h


def signed(value: int, bits: int) -> int:
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def test_the_addresses_are_the_control_tables() -> None:
    assert [MX64_P2.address(f"Position {term} Gain") for term in "DIP"] == [D_GAIN, I_GAIN, P_GAIN]
    assert [MODELS[310].address(f"{term} Gain") for term in "DIP"] == [P1_D_GAIN, P1_I_GAIN, P1_P_GAIN]


def test_the_register_defaults_apply_at_boot(chain) -> None:
    bench, _, port, h = chain
    for servo_id in INDEX_OF:
        assert [h.read2ByteTxRx(port, servo_id, a)[:2] for a in (P_GAIN, I_GAIN, D_GAIN)] == [
            (850, COMM_SUCCESS), (0, COMM_SUCCESS), (0, COMM_SUCCESS)]
    bank = bench.servos
    assert bank.position_gain.tolist() == [DEFAULT_GAIN] * len(JOINTS)
    assert not bank.position_integral_gain.any()
    assert not bank.position_derivative_gain.any()


def test_p_gain_1700_doubles_the_loops_velocity_command_for_the_same_error(chain) -> None:
    bench, _, port, h = chain
    bank = bench.servos
    servo_id, other = 1, 2
    index = INDEX_OF[servo_id]
    for sid in (servo_id, other):
        assert h.write1ByteTxRx(port, sid, TORQUE, 1) == (COMM_SUCCESS, 0)
        present = signed(h.read4ByteTxRx(port, sid, PRESENT_POSITION)[0], 32)
        assert h.write4ByteTxRx(port, sid, GOAL_POSITION, present + 20) == (COMM_SUCCESS, 0)  # 1.76 deg ahead
    before, _ = bank.motor_commands(bench.time_step)
    assert before[index] == pytest.approx(DEFAULT_GAIN * 20 * MX64_P2.scale("Goal Position"))
    assert h.write2ByteTxRx(port, servo_id, P_GAIN, 1700) == (COMM_SUCCESS, 0)
    after, _ = bank.motor_commands(bench.time_step)  # the joints have not moved: the same error
    assert after[index] == 2 * before[index]
    assert after[INDEX_OF[other]] == before[INDEX_OF[other]]
    assert bank.position_gain[index] == 2 * DEFAULT_GAIN
    assert h.read2ByteTxRx(port, servo_id, P_GAIN) == (1700, COMM_SUCCESS, 0)
    # and the rotor follows: below the top speed, the error decays at twice the rate
    start = {sid: signed(h.read4ByteTxRx(port, sid, PRESENT_POSITION)[0], 32) for sid in (servo_id, other)}
    for sid in (servo_id, other):
        assert h.write4ByteTxRx(port, sid, GOAL_POSITION, start[sid] + 60) == (COMM_SUCCESS, 0)  # 5.3 deg
    elapsed = bench.advance(1 / DEFAULT_GAIN) * bench.time_step  # the default loop's time constant
    left = {sid: start[sid] + 60 - signed(h.read4ByteTxRx(port, sid, PRESENT_POSITION)[0], 32)
            for sid in (servo_id, other)}
    assert left[other] == pytest.approx(60 * math.exp(-DEFAULT_GAIN * elapsed), abs=1.5)  # 22 ticks
    assert left[servo_id] == pytest.approx(60 * math.exp(-2 * DEFAULT_GAIN * elapsed), abs=1.5)  # 8 ticks


def test_sync_written_i_and_d_gains_reach_every_servo_and_reboot_restores_the_defaults(chain) -> None:
    bench, _, port, h = chain
    bank = bench.servos
    writer = GroupSyncWrite(port, h, D_GAIN, 4)  # D Gain and I Gain in one span
    for servo_id in INDEX_OF:
        d, i = 10 * servo_id, 1000 * servo_id
        assert writer.addParam(servo_id, bytes([d & 0xFF, d >> 8, i & 0xFF, i >> 8]))
    assert writer.txPacket() == COMM_SUCCESS
    for servo_id, index in INDEX_OF.items():
        assert h.read2ByteTxRx(port, servo_id, I_GAIN)[0] == 1000 * servo_id
        assert bank.position_integral_gain[index] == pytest.approx(1000 * servo_id / 65536 * SCALE)
        assert bank.position_derivative_gain[index] == pytest.approx(10 * servo_id / 16 * POSITION_LOOP_PERIOD * SCALE)
        assert bank.position_gain[index] == DEFAULT_GAIN
    assert h.write2ByteTxRx(port, 3, P_GAIN, 16384) == (COMM_SUCCESS, 4)  # beyond the range: Data Range Error
    assert bank.position_gain[INDEX_OF[3]] == DEFAULT_GAIN
    assert h.write2ByteTxRx(port, 3, P_GAIN, 1700) == (COMM_SUCCESS, 0)
    assert h.reboot(port, 3) == (COMM_SUCCESS, 0)
    assert [h.read2ByteTxRx(port, 3, a)[0] for a in (P_GAIN, I_GAIN, D_GAIN)] == [850, 0, 0]
    index = INDEX_OF[3]
    assert (bank.position_gain[index], bank.position_integral_gain[index], bank.position_derivative_gain[index]) \
        == (DEFAULT_GAIN, 0.0, 0.0)
    assert bank.position_integral_gain[INDEX_OF[4]] > 0  # the others keep theirs


def test_protocol_1_gains_are_stored_but_leave_the_servo_model_alone() -> None:
    wiring = load_wiring(ROOT / "bus" / "mixed_models_p1.toml")
    mx64 = next(servo for servo in wiring.servos if servo.model == 310)
    with ServoBench([mx64.joint], inertia=0.002) as bench, \
            EmulatedBus(wiring, backends={mx64.joint: bench.handle(mx64.joint)},
                        timing=TimingModel(enabled=False)) as bus, sdk_on(bus) as (port, h):
        assert h.read1ByteTxRx(port, mx64.id, P1_P_GAIN)[:2] == (32, COMM_SUCCESS)
        assert h.write1ByteTxRx(port, mx64.id, P1_P_GAIN, 64) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, mx64.id, P1_I_GAIN, 10) == (COMM_SUCCESS, 0)
        assert h.read1ByteTxRx(port, mx64.id, P1_P_GAIN)[:2] == (64, COMM_SUCCESS)
        assert bench.servos.position_gain.tolist() == [DEFAULT_GAIN]
        assert not bench.servos.position_integral_gain.any()


def test_an_ideal_servo_without_a_loop_keeps_the_registers() -> None:
    with EmulatedBus(WIRING, timing=TimingModel(enabled=False)) as bus, sdk_on(bus) as (port, h):
        assert h.write2ByteTxRx(port, 5, P_GAIN, 1200) == (COMM_SUCCESS, 0)
        assert h.read2ByteTxRx(port, 5, P_GAIN)[0] == 1200
        assert np.isclose(bus.ideal[5].present_position, 0.0)
