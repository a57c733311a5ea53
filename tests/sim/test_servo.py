"""The MX-64 model: limits, torque-speed line, quantised readings."""

import math

import numpy as np
import pytest

from snake_hil.sim.servo import ActuatorMode, Mx64Params, ServoBank

P = Mx64Params()


def bank_with(velocity: float, goal: float, mode: ActuatorMode = ActuatorMode.VELOCITY) -> ServoBank:
    bank = ServoBank(["j"])
    bank.set_mode(0, mode)
    bank.set_torque(0, True)
    bank.observe(np.array([0.0]), np.array([velocity]), np.array([0.0]))
    if mode == ActuatorMode.VELOCITY:
        bank.set_goal_velocity(0, goal)
    else:
        bank.set_goal_position(0, goal)
    return bank


def test_goal_velocity_is_quantised_and_clipped_to_no_load() -> None:
    bank = bank_with(0.0, 20.0)
    target, force = bank.motor_commands(0.004)
    assert target[0] == pytest.approx(P.no_load_speed)
    assert force[0] == pytest.approx(P.stall_torque)  # at standstill the full stall torque is available
    assert bank.goal_velocity[0] / P.velocity_unit == pytest.approx(round(20.0 / P.velocity_unit))
    bank.set_goal_velocity(0, 0.05)
    assert bank.goal_velocity[0] == pytest.approx(2 * 0.229 * 2 * math.pi / 60)  # 0.05 rad/s -> 2 units


def test_torque_speed_line_while_driving_and_full_torque_while_braking() -> None:
    half = P.no_load_speed / 2
    _, force = bank_with(half, 10.0).motor_commands(0.004)
    assert force[0] == pytest.approx(P.stall_torque / 2)
    _, force = bank_with(half, -10.0).motor_commands(0.004)
    assert force[0] == pytest.approx(P.stall_torque)
    _, force = bank_with(P.no_load_speed, 10.0).motor_commands(0.004)
    assert force[0] == pytest.approx(0.0)


def test_position_mode_and_profiles() -> None:
    bank = bank_with(0.0, 0.01, ActuatorMode.POSITION)
    goal = round(0.01 / P.position_unit) * P.position_unit  # Goal Position holds whole ticks
    assert bank.goal_position[0] == pytest.approx(goal)
    target, _ = bank.motor_commands(0.004)
    assert target[0] == pytest.approx(850 / 128 * 4.0 * goal)
    bank.profile_velocity[0] = 0.02
    target, _ = bank.motor_commands(0.004)
    assert target[0] == pytest.approx(0.02)
    ramp = bank_with(0.0, 1.0)
    ramp.profile_acceleration[0] = 2.0
    target, _ = ramp.motor_commands(0.01)
    assert target[0] == pytest.approx(0.02)


def test_torque_off_holds_with_friction_only() -> None:
    bank = bank_with(0.0, 3.0)
    bank.set_torque(0, False)
    target, force = bank.motor_commands(0.004)
    assert target[0] == 0.0
    assert force[0] == pytest.approx(P.holding_friction)
    assert bank.present_current[0] == 0.0


def test_readings_are_quantised() -> None:
    bank = ServoBank(["a", "b"])
    bank.observe(np.array([0.12345, -1.0]), np.array([0.0333, -0.5]), np.array([1.0, -2.0]))
    ticks = bank.present_position / P.position_unit
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
    units = bank.present_velocity / P.velocity_unit
    np.testing.assert_allclose(units, np.round(units), atol=1e-9)
    assert abs(bank.present_position[0] - 0.12345) <= P.position_unit / 2
    with pytest.raises(KeyError, match="no servo named"):
        bank.index("c")


def test_each_servo_handle_reads_exactly_what_the_bank_arrays_hold() -> None:
    """The emulator reads servo by servo: the same values, bit for bit, as the bank's arrays."""
    rng = np.random.default_rng(7)
    names = [f"j{i}" for i in range(9)]
    bank = ServoBank(names)
    for i in range(0, 9, 2):
        bank.set_torque(i, True)
    for _ in range(20):
        bank.observe(rng.uniform(-3, 3, 9), rng.uniform(-6, 6, 9) * rng.choice([0.0, 0.001, 1.0], 9),
                     rng.uniform(-6, 6, 9))
        handles = [bank.handle(name) for name in names]
        for array, attribute in ((bank.present_position, "present_position"),
                                 (bank.present_velocity, "present_velocity"),
                                 (bank.present_current, "present_current"), (bank.moving, "moving")):
            values = [getattr(handle, attribute) for handle in handles]
            assert values == array.tolist(), attribute  # exact equality, not a tolerance


def test_each_servo_has_its_own_motor_and_supply() -> None:
    bank = ServoBank(["a", "b"])
    bank.set_motor(1, stall_torque=4.1, no_load_speed=4.8, stall_current=2.3, rated_voltage=12.0)
    bank.set_mode(slice(None), ActuatorMode.VELOCITY)
    bank.set_torque(slice(None), True)
    bank.set_goal_velocity(slice(None), 20.0)
    target, force = bank.motor_commands(0.001)
    assert target.tolist() == pytest.approx([P.no_load_speed, 4.8])  # each at its own top speed
    assert force.tolist() == pytest.approx([P.stall_torque, 4.1])
    bank.set_supply(1, 9.0)  # a low supply: a lower line
    target, force = bank.motor_commands(0.001)
    assert target[1] == pytest.approx(4.8 * 9.0 / 12.0)
    with pytest.raises(ValueError, match="motor envelope must be positive"):
        bank.set_motor(0, 0.0, 1.0, 1.0, 12.0)


def test_current_mode_drives_the_goal_currents_torque_within_the_line() -> None:
    bank = bank_with(0.0, 0.0, ActuatorMode.CURRENT)
    bank.set_goal_current(0, -0.41)  # a tenth of the stall current
    target, force = bank.motor_commands(0.001)
    assert target[0] == pytest.approx(-P.no_load_speed)  # towards the top speed of its direction
    assert force[0] == pytest.approx(0.6)  # a tenth of the stall torque
    bank.observe(np.array([0.0]), np.array([-0.95 * P.no_load_speed]), np.array([0.0]))
    _, force = bank.motor_commands(0.001)
    assert force[0] == pytest.approx(0.05 * P.stall_torque)  # the line leaves less near the top speed
    bank.set_goal_current(0, 0.0)
    assert bank.motor_commands(0.001)[1][0] == 0.0  # no current: no torque


def test_current_based_position_caps_the_position_loops_torque_at_goal_current() -> None:
    bank = bank_with(0.0, 1.0, ActuatorMode.CURRENT_BASED_POSITION)
    bank.set_goal_current(0, 1.025)  # a quarter of the stall current
    target, force = bank.motor_commands(0.001)
    assert target[0] > 0
    assert force[0] == pytest.approx(P.stall_torque / 4)


def test_pwm_mode_is_the_line_at_its_duty_and_present_pwm_reads_it() -> None:
    bank = bank_with(0.0, 0.0, ActuatorMode.PWM)
    bank.set_goal_pwm(0, 0.5)
    target, force = bank.motor_commands(0.001)
    assert target[0] == pytest.approx(0.5 * P.no_load_speed)
    assert force[0] == pytest.approx(0.5 * P.stall_torque)
    bank.observe(np.array([0.0]), np.array([0.75 * P.no_load_speed]), np.array([0.0]))
    _, force = bank.motor_commands(0.001)
    assert force[0] == pytest.approx(0.25 * P.stall_torque)  # faster than its duty's speed: it brakes
    assert bank.present_pwm[0] == pytest.approx(0.5)
    velocity = bank_with(0.3 * P.no_load_speed, 10.0)  # velocity mode: the duty its torque and speed take
    velocity.observe(np.array([0.0]), np.array([0.3 * P.no_load_speed]), np.array([0.2 * P.stall_torque]))
    assert velocity.present_pwm[0] == pytest.approx(0.5)
    velocity.set_goal_pwm(0, 0.4)  # Goal PWM limits the duty in every mode
    assert velocity.present_pwm[0] == pytest.approx(0.4)
    assert velocity.handle("j").present_pwm == pytest.approx(0.4)
