"""Operating modes of the emulated 2.0 servos through the unmodified dynamixel-sdk, on a PyBullet
servo bench (each servo turns a free rotor of known inertia): PWM, current, current-based position,
with their limits, and each model's own motor envelope.

Facts (ROBOTIS e-Manual, X series and MX(2.0) control tables): Operating Mode (11) 0 current,
1 velocity, 3 position, 4 extended position, 5 current-based position, 16 PWM (the models without
current sensing have no 0 and 5); PWM Limit (36, 885 = 100 %), Current Limit (38); Goal PWM (100)
"cannot exceed PWM Limit", Goal Current (102) "cannot exceed Current Limit" and "sets a limit to
current in Current-based Position Control mode"; Present PWM (124), Present Current (126) or, without
current sensing, Present Load (126, 0.1 %); a write of Operating Mode resets Profile Velocity /
Acceleration to 0 and Goal PWM / Goal Current to PWM Limit / Current Limit; Goal Position in
current-based position mode spans -256..256 turns.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler

from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.model.actuator import ActuatorMode
from snake_hil.sim.bench import ServoBench
from snake_hil.wire.dynamixel.control_table import MODELS
from snake_hil.wire.wiring import load_wiring
from tests.emulator.dynamixel.conftest import sdk_on
from tests.paths import ROOT

MODE, PWM_LIMIT, CURRENT_LIMIT, TORQUE = 11, 36, 38, 64
GOAL_PWM, GOAL_CURRENT, GOAL_VELOCITY, PROFILE_VELOCITY, GOAL_POSITION = 100, 102, 104, 112, 116
PRESENT_PWM, PRESENT_CURRENT, PRESENT_VELOCITY, PRESENT_POSITION = 124, 126, 128, 132
INERTIA = 0.0005  # kg m^2 on every rotor
RPM_UNIT = 0.229 * 2 * math.pi / 60  # Present Velocity unit [rad/s]

WIRING = load_wiring(ROOT / "bus" / "mixed_models.toml")
MODEL_OF = {servo.id: MODELS[servo.model] for servo in WIRING.servos}
WITH_CURRENT = [i for i, spec in MODEL_OF.items() if spec.has("Goal Current")]
WITHOUT_CURRENT = [i for i, spec in MODEL_OF.items() if not spec.has("Goal Current")]
XM430 = next(i for i, spec in MODEL_OF.items() if spec.name == "XM430-W350")
JOINT_OF = {servo.id: servo.joint for servo in WIRING.servos}


@pytest.fixture
def chain() -> Iterator[tuple[ServoBench, EmulatedBus, PortHandler, PacketHandler]]:
    """The mixed-model chain (one servo of each 2.0 model) on a servo bench, through the SDK."""
    joints = [servo.joint for servo in WIRING.servos]
    with ServoBench(joints, inertia=INERTIA) as bench, \
            EmulatedBus(WIRING, backends={j: bench.handle(j) for j in joints},
                        timing=TimingModel(enabled=False)) as bus, sdk_on(bus) as (port, h):
        yield bench, bus, port, h


def current_mode_speed(spec, torque: float, t: float) -> float:
    """The rotor's speed after ``t`` s from rest at a constant Goal Current worth ``torque``: the full
    torque until the line leaves less, then the line's exponential approach to the no-load speed."""
    top, stall = spec.no_load_speed, spec.stall_torque
    knee = top * (1.0 - torque / stall)  # where the line gives exactly the goal's torque
    t_knee = INERTIA * knee / torque
    if t <= t_knee:
        return torque / INERTIA * t
    return top - (top - knee) * math.exp(-(t - t_knee) * stall / (INERTIA * top))


def signed(value: int, bits: int) -> int:
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def test_pwm_mode_turns_each_model_at_its_own_share_of_its_no_load_speed(chain) -> None:
    bench, _, port, h = chain
    for servo_id in MODEL_OF:
        assert h.write1ByteTxRx(port, servo_id, MODE, 16) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
        assert h.write2ByteTxRx(port, servo_id, GOAL_PWM, 443) == (COMM_SUCCESS, 0)  # 50 %
    bench.advance(1.0)
    for servo_id, spec in MODEL_OF.items():
        velocity, result, error = h.read4ByteTxRx(port, servo_id, PRESENT_VELOCITY)
        expected = 443 / 885 * spec.no_load_speed  # no load but the rotor's inertia: the line's no-load end
        assert (result, error) == (COMM_SUCCESS, 0)
        assert signed(velocity, 32) * RPM_UNIT == pytest.approx(expected, abs=RPM_UNIT), spec.name
        assert h.read2ByteTxRx(port, servo_id, PRESENT_PWM)[0] == 443, spec.name
    speeds = {MODEL_OF[i].name: signed(h.read4ByteTxRx(port, i, PRESENT_VELOCITY)[0], 32) for i in MODEL_OF}
    assert speeds["XM430-W210"] > speeds["XM430-W350"] > speeds["XH430-W350"]  # 77 > 46 > 30 rpm at 12 V


def test_goal_pwm_beyond_pwm_limit_is_a_data_limit_error_and_a_low_supply_slows_the_motor(chain) -> None:
    bench, bus, port, h = chain
    servo_id = XM430
    assert h.write2ByteTxRx(port, servo_id, PWM_LIMIT, 600) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, servo_id, MODE, 16) == (COMM_SUCCESS, 0)
    assert h.read2ByteTxRx(port, servo_id, GOAL_PWM)[0] == 600  # reset to PWM Limit by the mode write
    assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, servo_id, GOAL_PWM, 601) == (COMM_SUCCESS, 6)  # Data Limit Error
    assert h.write2ByteTxRx(port, servo_id, GOAL_PWM, (-600) & 0xFFFF) == (COMM_SUCCESS, 0)
    bench.advance(1.0)
    spec = MODEL_OF[servo_id]
    full_supply = signed(h.read4ByteTxRx(port, servo_id, PRESENT_VELOCITY)[0], 32) * RPM_UNIT
    assert full_supply == pytest.approx(-600 / 885 * spec.no_load_speed, abs=RPM_UNIT)
    bus.set_supply(servo_id, voltage=10.0)  # within the limits: no error, a lower line
    bench.advance(1.0)
    low_supply = signed(h.read4ByteTxRx(port, servo_id, PRESENT_VELOCITY)[0], 32) * RPM_UNIT
    assert low_supply == pytest.approx(full_supply * 10.0 / 12.0, abs=RPM_UNIT)
    bus.set_supply(servo_id, voltage=12.0)
    assert h.write1ByteTxRx(port, servo_id, TORQUE, 0) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, servo_id, PWM_LIMIT, 885) == (COMM_SUCCESS, 0)


def test_current_mode_gives_the_torque_of_goal_current_and_reads_it_back(chain) -> None:
    bench, _, port, h = chain
    for servo_id in WITH_CURRENT:
        spec = MODEL_OF[servo_id]
        limit = h.read2ByteTxRx(port, servo_id, CURRENT_LIMIT)[0] // 2  # within the register's range
        assert h.write2ByteTxRx(port, servo_id, CURRENT_LIMIT, limit) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, servo_id, MODE, 0) == (COMM_SUCCESS, 0)
        assert h.read2ByteTxRx(port, servo_id, GOAL_CURRENT)[0] == limit  # reset to Current Limit
        assert h.write2ByteTxRx(port, servo_id, GOAL_CURRENT, limit + 1) == (COMM_SUCCESS, 6), spec.name
        raw = round(0.1 * spec.stall_current / spec.scale("Goal Current"))  # a tenth of the stall current
        assert h.write2ByteTxRx(port, servo_id, GOAL_CURRENT, raw) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
    duration = 0.05
    bench.advance(duration)
    for servo_id in WITH_CURRENT:
        spec = MODEL_OF[servo_id]
        unit = spec.scale("Goal Current")
        raw = round(0.1 * spec.stall_current / unit)
        torque = raw * unit * spec.stall_torque / spec.stall_current
        velocity = signed(h.read4ByteTxRx(port, servo_id, PRESENT_VELOCITY)[0], 32) * RPM_UNIT
        assert velocity == pytest.approx(current_mode_speed(spec, torque, duration), rel=0.03, abs=2 * RPM_UNIT), \
            spec.name
        current = signed(h.read2ByteTxRx(port, servo_id, PRESENT_CURRENT)[0], 16)
        if velocity < 0.85 * spec.no_load_speed:  # still below the knee: the goal's current flows
            assert current == pytest.approx(raw, abs=1), spec.name
        else:  # near the top speed the line leaves less, down to none at no load
            assert 0 <= current < raw, spec.name
    below = [i for i in WITH_CURRENT if signed(h.read4ByteTxRx(port, i, PRESENT_VELOCITY)[0], 32) * RPM_UNIT
             < 0.85 * MODEL_OF[i].no_load_speed]
    assert 0 < len(below) < len(WITH_CURRENT)  # both phases are seen


def test_models_without_current_sensing_refuse_the_current_modes(chain) -> None:
    _, _, port, h = chain
    assert WITHOUT_CURRENT  # MX-28(2.0), XL430-W250
    for servo_id in WITHOUT_CURRENT:
        for mode in (0, 5, 2):  # no current sensing; 2 is no mode at all
            assert h.write1ByteTxRx(port, servo_id, MODE, mode) == (COMM_SUCCESS, 4), (MODEL_OF[servo_id].name, mode)
        assert h.read1ByteTxRx(port, servo_id, MODE)[0] == 3
    assert h.write1ByteTxRx(port, XM430, MODE, 7) == (COMM_SUCCESS, 4)  # Data Range Error


def test_current_based_position_yields_to_a_load_above_goal_current_and_holds_below(chain) -> None:
    bench, _, port, h = chain
    servo_id = XM430
    spec = MODEL_OF[servo_id]
    index = bench.servos.index(JOINT_OF[servo_id])
    assert h.write1ByteTxRx(port, servo_id, MODE, 5) == (COMM_SUCCESS, 0)
    start = signed(h.read4ByteTxRx(port, servo_id, PRESENT_POSITION)[0], 32)
    unit = spec.scale("Goal Current")
    load = 0.5  # N m, against the positive direction
    weak = round(0.5 * load / spec.stall_torque * spec.stall_current / unit)  # half the load's torque
    assert h.write2ByteTxRx(port, servo_id, GOAL_CURRENT, weak) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
    goal = start + 5 * 1024  # 1.25 turns ahead: beyond one turn, as current-based position allows
    assert h.write4ByteTxRx(port, servo_id, GOAL_POSITION, goal & 0xFFFFFFFF) == (COMM_SUCCESS, 0)
    bench.load_torque[index] = -load
    bench.advance(0.02)  # free but for the rotor's inertia: 0.1 rad back in 20 ms
    yielded = signed(h.read4ByteTxRx(port, servo_id, PRESENT_POSITION)[0], 32)
    assert yielded < start  # pushed back, away from the goal
    assert signed(h.read2ByteTxRx(port, servo_id, PRESENT_CURRENT)[0], 16) == pytest.approx(weak, abs=1)
    strong = round(2 * load / spec.stall_torque * spec.stall_current / unit)  # twice the load's torque
    assert h.write2ByteTxRx(port, servo_id, GOAL_CURRENT, strong) == (COMM_SUCCESS, 0)
    bench.advance(4.0)
    held = signed(h.read4ByteTxRx(port, servo_id, PRESENT_POSITION)[0], 32)
    assert held == pytest.approx(goal, abs=2)  # at the goal, against the load
    holding = signed(h.read2ByteTxRx(port, servo_id, PRESENT_CURRENT)[0], 16)
    assert holding == pytest.approx(load / spec.stall_torque * spec.stall_current / unit, rel=0.05)
    bench.load_torque[index] = 0.0


def test_position_mode_keeps_its_limits_where_current_based_position_does_not(chain) -> None:
    _, _, port, h = chain
    servo_id = XM430
    assert h.write4ByteTxRx(port, servo_id, GOAL_POSITION, 5000) == (COMM_SUCCESS, 6)  # beyond Max Position Limit
    assert h.write1ByteTxRx(port, servo_id, MODE, 5) == (COMM_SUCCESS, 0)
    assert h.write4ByteTxRx(port, servo_id, GOAL_POSITION, 5000) == (COMM_SUCCESS, 0)


def test_present_pwm_and_current_are_readable_through_indirect_data_by_sync_read(chain) -> None:
    bench, _, port, h = chain
    servo_id = XM430
    spec = MODEL_OF[servo_id]
    first = spec.address("Indirect Address 1")
    data = spec.address("Indirect Data 1")
    for k, target in enumerate([PRESENT_PWM, PRESENT_PWM + 1, PRESENT_CURRENT, PRESENT_CURRENT + 1]):
        assert h.write2ByteTxRx(port, servo_id, first + 2 * k, target) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, servo_id, MODE, 16) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, servo_id, GOAL_PWM, (-200) & 0xFFFF) == (COMM_SUCCESS, 0)
    load = 0.3  # N m against the motion: in steady state the motor's torque balances it
    bench.load_torque[bench.servos.index(JOINT_OF[servo_id])] = load
    bench.advance(0.2)
    reader = GroupSyncRead(port, h, data, 4)
    assert reader.addParam(servo_id)
    assert reader.txRxPacket() == COMM_SUCCESS
    pwm = signed(reader.getData(servo_id, data, 2), 16)
    current = signed(reader.getData(servo_id, data + 2, 2), 16)
    assert pwm == -200
    unit = spec.scale("Present Current")
    assert current == pytest.approx(-load / spec.stall_torque * spec.stall_current / unit, abs=1)
    assert (pwm, current) == (signed(h.read2ByteTxRx(port, servo_id, PRESENT_PWM)[0], 16),
                              signed(h.read2ByteTxRx(port, servo_id, PRESENT_CURRENT)[0], 16))


def test_the_bus_watchdog_stops_a_servo_in_pwm_and_in_current_mode(chain) -> None:
    bench, bus, port, h = chain
    pwm_id, current_id = XM430, WITH_CURRENT[0]
    assert h.write1ByteTxRx(port, pwm_id, MODE, 16) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, current_id, MODE, 0) == (COMM_SUCCESS, 0)
    for servo_id in (pwm_id, current_id):
        assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, servo_id, 98, 5) == (COMM_SUCCESS, 0)  # Bus Watchdog: 100 ms
    assert h.write2ByteTxRx(port, pwm_id, GOAL_PWM, 300) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, current_id, GOAL_CURRENT, 20) == (COMM_SUCCESS, 0)
    bench.advance(0.05)
    assert abs(signed(h.read4ByteTxRx(port, pwm_id, PRESENT_VELOCITY)[0], 32)) > 10
    for device in bus.devices:
        device.check_watchdog(device.last_contact + 0.2)  # the host silent for 200 ms
    assert h.read2ByteTxRx(port, pwm_id, GOAL_PWM)[0] == 300  # kept, read-only
    assert h.write2ByteTxRx(port, pwm_id, GOAL_PWM, 200) == (COMM_SUCCESS, 4)  # goals refused until cleared
    assert h.write2ByteTxRx(port, current_id, GOAL_CURRENT, 10) == (COMM_SUCCESS, 4)
    bench.advance(0.5)
    for servo_id in (pwm_id, current_id):
        assert h.read4ByteTxRx(port, servo_id, PRESENT_VELOCITY)[0] == 0, MODEL_OF[servo_id].name
    assert h.write1ByteTxRx(port, pwm_id, 98, 0) == (COMM_SUCCESS, 0)  # cleared: the PWM drives again
    bench.advance(0.2)
    assert signed(h.read4ByteTxRx(port, pwm_id, PRESENT_VELOCITY)[0], 32) * RPM_UNIT == pytest.approx(
        300 / 885 * MODEL_OF[pwm_id].no_load_speed, abs=RPM_UNIT)


def test_reboot_brings_goals_and_the_motor_back_to_the_boot_state(chain) -> None:
    bench, bus, port, h = chain
    servo_id = XM430
    index = bench.servos.index(JOINT_OF[servo_id])
    spec = MODEL_OF[servo_id]
    assert h.write2ByteTxRx(port, servo_id, PWM_LIMIT, 400) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, servo_id, MODE, 16) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
    assert h.write2ByteTxRx(port, servo_id, GOAL_PWM, 200) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, servo_id, 98, 5) == (COMM_SUCCESS, 0)  # Bus Watchdog 100 ms
    bus.device(servo_id).check_watchdog(bus.device(servo_id).last_contact + 0.2)  # stopped: braked to rest
    assert h.reboot(port, servo_id)[0] == COMM_SUCCESS
    assert h.read2ByteTxRx(port, servo_id, GOAL_PWM)[0] == 400  # Goal PWM at boot: PWM Limit
    assert int(bench.servos.mode[index]) == ActuatorMode.PWM  # the motor is in PWM mode again, not left braking
    assert h.write1ByteTxRx(port, servo_id, TORQUE, 1) == (COMM_SUCCESS, 0)
    bench.advance(1.0)
    velocity = signed(h.read4ByteTxRx(port, servo_id, PRESENT_VELOCITY)[0], 32) * RPM_UNIT
    assert velocity == pytest.approx(400 / 885 * spec.no_load_speed, abs=RPM_UNIT)  # the boot duty, not 200


def test_a_reversed_joint_gets_the_sign_of_goal_pwm_and_current_in_its_own_frame() -> None:
    import dataclasses

    wiring = dataclasses.replace(WIRING, servos=tuple(dataclasses.replace(s, direction=-1) if s.id == XM430 else s
                                                      for s in WIRING.servos))
    joint = JOINT_OF[XM430]
    with ServoBench([joint], inertia=INERTIA) as bench, \
            EmulatedBus(wiring, backends={joint: bench.handle(joint)}, timing=TimingModel(enabled=False)) as bus, \
            sdk_on(bus) as (port, h):
        assert h.write1ByteTxRx(port, XM430, MODE, 16) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, XM430, TORQUE, 1) == (COMM_SUCCESS, 0)
        assert h.write2ByteTxRx(port, XM430, GOAL_PWM, 300) == (COMM_SUCCESS, 0)
        bench.advance(0.5)
        assert bench.velocity[0] < 0  # the joint turns the negative way
        assert signed(h.read4ByteTxRx(port, XM430, PRESENT_VELOCITY)[0], 32) > 0  # the servo, its positive way
        assert h.read2ByteTxRx(port, XM430, PRESENT_PWM)[0] == 300


def test_a_supply_must_be_a_voltage_and_none_gives_no_torque(chain) -> None:
    bench, bus, port, h = chain
    with pytest.raises(ValueError, match=r"supply voltage -1\.0 V must be a finite number >= 0"):
        bus.set_supply(XM430, voltage=-1.0)
    with pytest.raises(ValueError, match="supply voltage nan V"):
        bus.set_supply(XM430, voltage=float("nan"))
    assert h.write1ByteTxRx(port, XM430, MODE, 16) == (COMM_SUCCESS, 0)
    assert h.write1ByteTxRx(port, XM430, TORQUE, 1) == (COMM_SUCCESS, 0)
    bus.set_supply(XM430, voltage=0.0)  # unplugged: below Min Voltage Limit, an Input Voltage error
    assert h.write2ByteTxRx(port, XM430, GOAL_PWM, 300)[0] == COMM_SUCCESS
    bench.advance(0.2)
    assert h.read4ByteTxRx(port, XM430, PRESENT_VELOCITY)[0] == 0
    assert h.read1ByteTxRx(port, XM430, 70)[0] & 0x01  # Hardware Error Status: Input Voltage


def test_ideal_servos_without_physics_turn_in_pwm_and_current_mode() -> None:
    with EmulatedBus(WIRING, timing=TimingModel(enabled=False)) as bus, sdk_on(bus) as (port, h):
        spec = MODEL_OF[XM430]
        assert h.write1ByteTxRx(port, XM430, MODE, 0) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, XM430, TORQUE, 1) == (COMM_SUCCESS, 0)
        assert h.write2ByteTxRx(port, XM430, GOAL_CURRENT, (-50) & 0xFFFF) == (COMM_SUCCESS, 0)
        ideal = bus.ideal[XM430]
        ideal.advance(0.1)
        assert ideal.present_velocity == pytest.approx(-spec.no_load_speed)  # no load: the top speed, its way
        assert h.write1ByteTxRx(port, XM430, TORQUE, 0) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, XM430, MODE, 16) == (COMM_SUCCESS, 0)
        assert h.write1ByteTxRx(port, XM430, TORQUE, 1) == (COMM_SUCCESS, 0)
        assert h.write2ByteTxRx(port, XM430, GOAL_PWM, 443) == (COMM_SUCCESS, 0)
        ideal.advance(0.1)
        assert ideal.present_velocity == pytest.approx(443 / 885 * spec.no_load_speed)
        assert h.read2ByteTxRx(port, XM430, PRESENT_PWM)[0] == 443
