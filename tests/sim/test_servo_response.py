"""The MX-64 model's position loop from its PID registers, and its gear backlash.

Facts: ROBOTIS e-Manual (X and MX(2.0) series): KPP = Position P Gain / 128, KPI = Position I Gain /
65536, KPD = Position D Gain / 16; MX-64(2.0) control table: P 850, I 0, D 0 at boot; MX-64
datasheet: backlash 20 arcmin (0.33 deg). The loop's velocity command per unit of those gains is
``position_gain_scale`` (default 4.0, a documented fit). Backlash runs on a PyBullet servo bench:
each servo turns a free rotor of known inertia, with a load torque the test sets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from snake_hil.config import ConfigError
from snake_hil.sim.bench import ServoBench
from snake_hil.sim.servo import POSITION_LOOP_PERIOD, ActuatorMode, Mx64Params, ServoBank
from snake_hil.wire.dynamixel.control_table import MX64_P2

P = Mx64Params()
SCALE = 4.0  # position_gain_scale's documented default
BACKLASH = math.radians(0.33)  # the MX-64's datasheet figure [rad]


def old_position_loop(bank: ServoBank) -> tuple[np.ndarray, np.ndarray]:
    """The proportional position loop as it was before the gains' registers, from first principles:
    a velocity command 850 / 128 x 4 per rad of error, clipped to the top speed the supply and the
    duty limit leave (or Profile Velocity), and the torque line's limit while driving the motion."""
    stall, top = bank.stall_torque, bank.no_load_speed
    headroom = np.abs(bank.goal_pwm) * bank.supply_voltage / bank.rated_voltage
    fastest = headroom * top
    cap = np.where(bank.profile_velocity > 0, bank.profile_velocity, fastest)
    wanted = np.clip(850 / 128.0 * 4.0 * (bank.goal_position - bank.position), -cap, cap)
    driving = (wanted - bank.velocity) * bank.velocity >= 0
    line = stall * np.maximum(0.0, headroom - np.abs(bank.velocity) / top)
    limit = np.where(driving, line, stall)
    return np.where(bank.torque_enabled, wanted, 0.0), np.where(bank.torque_enabled, limit, P.holding_friction)


def position_bank(names: list[str], params: Mx64Params | None = None) -> ServoBank:
    bank = ServoBank(names, params)
    bank.set_mode(slice(None), ActuatorMode.POSITION)
    bank.set_torque(slice(None), True)
    return bank


def test_the_defaults_are_the_control_tables_gains() -> None:
    assert (P.position_p_gain, P.position_i_gain, P.position_d_gain) == (850, 0, 0)
    assert (P.position_p_gain, P.position_i_gain, P.position_d_gain) == tuple(
        MX64_P2.register(f"Position {term} Gain").default for term in "PID")
    assert P.position_gain_scale == SCALE
    assert P.backlash == 0.0
    with pytest.raises(ConfigError, match="backlash"):
        Mx64Params(backlash=-1e-3)
    with pytest.raises(ConfigError, match="position_i_gain"):
        Mx64Params(position_i_gain=-1)


def test_default_registers_give_the_proportional_loops_commands_to_the_last_bit() -> None:
    rng = np.random.default_rng(11)
    names = [f"j{i}" for i in range(10)]
    bank = position_bank(names, Mx64Params(backlash=0.0))
    for _ in range(200):
        bank.set_goal_position(slice(None), rng.uniform(-3, 3, 10))
        bank.set_torque(slice(None), False)
        bank.set_torque(rng.random(10) < 0.8, True)
        bank.profile_velocity[:] = np.where(rng.random(10) < 0.3, rng.uniform(0.1, 3.0, 10), 0.0)
        bank.set_goal_pwm(slice(None), np.where(rng.random(10) < 0.3, rng.uniform(-1, 1, 10), 1.0))
        bank.observe(rng.uniform(-3, 3, 10), rng.normal(0.0, 3.0, 10) * rng.choice([0.0, 1.0], 10),
                     rng.normal(0.0, 2.0, 10))
        target, force = bank.motor_commands(rng.choice([1e-3, 1 / 240]))
        expected_target, expected_force = old_position_loop(bank)
        assert target.tobytes() == expected_target.tobytes()  # bit for bit, signed zeros too
        assert force.tobytes() == expected_force.tobytes()


def test_default_registers_and_no_backlash_drive_a_rotor_exactly_as_the_proportional_loop() -> None:
    """Along a real trajectory (a rotor under a load that reverses): every step's command is the
    proportional loop's, bit for bit."""
    with ServoBench(["a", "b"], inertia=0.002, params=Mx64Params(backlash=0.0)) as bench:
        bank = bench.servos
        bank.set_mode(slice(None), ActuatorMode.POSITION)
        bank.set_torque(slice(None), True)
        bank.set_goal_position(slice(None), [0.4, -0.2])
        for k in range(600):
            bench.load_torque[:] = [0.5, -0.3] if k < 300 else [-0.5, 0.3]
            commands = bank.motor_commands(bench.time_step)  # what the step itself will ask (idempotent here)
            expected = old_position_loop(bank)
            assert commands[0].tobytes() == expected[0].tobytes()
            assert commands[1].tobytes() == expected[1].tobytes()
            bench.step()
        assert np.all(bank.motor_side == 0.0)
        assert np.all(bank.gear_contact == 0)


def test_each_servos_gains_come_from_its_register_values() -> None:
    bank = position_bank(["a", "b", "c"])
    bank.set_position_gains(1, 1700, 0, 0)
    bank.handle("c").set_position_gains(425, 0, 0)
    np.testing.assert_array_equal(bank.position_gain, [850 / 128 * SCALE, 1700 / 128 * SCALE, 425 / 128 * SCALE])
    bank.set_goal_position(slice(None), 0.05)
    target, _ = bank.motor_commands(0.001)
    error = bank.goal_position[0]
    assert target.tolist() == [850 / 128 * SCALE * error, 2 * 850 / 128 * SCALE * error, 425 / 128 * SCALE * error]
    bank.set_position_gains(0, 850, 6553, 32)
    assert bank.position_integral_gain[0] == pytest.approx(6553 / 65536 * SCALE)
    assert bank.position_derivative_gain[0] == pytest.approx(32 / 16 * POSITION_LOOP_PERIOD * SCALE)
    with pytest.raises(ValueError, match="register values >= 0"):
        bank.set_position_gains(0, -1, 0, 0)


def test_the_integral_term_sums_the_error_over_each_step_and_clears_with_the_torque_or_the_mode() -> None:
    bank = position_bank(["a"])
    i_register = 65536  # KPI = 1 x scale [1/s^2]
    bank.set_position_gains(0, 0, i_register, 0)  # no P term: the command is the integral's alone
    bank.set_goal_position(0, 0.1)
    error, dt = bank.goal_position[0], 0.002
    ki = i_register / 65536 * SCALE
    for n in range(1, 6):
        target, _ = bank.motor_commands(dt)
        assert target[0] == pytest.approx(ki * n * error * dt, rel=1e-12)
    bank.set_torque(0, False)
    bank.set_torque(0, True)
    assert bank.motor_commands(dt)[0][0] == pytest.approx(ki * error * dt, rel=1e-12)  # from zero again
    bank.set_mode(0, ActuatorMode.EXTENDED_POSITION)
    assert bank.motor_commands(dt)[0][0] == pytest.approx(ki * error * dt, rel=1e-12)
    bank.set_mode(0, ActuatorMode.VELOCITY)  # no position loop: nothing integrates
    bank.motor_commands(dt)
    bank.set_mode(0, ActuatorMode.POSITION)
    assert bank.motor_commands(dt)[0][0] == pytest.approx(ki * error * dt, rel=1e-12)


def test_the_integral_cannot_wind_up_beyond_the_top_speed() -> None:
    bank = position_bank(["a"])
    bank.set_position_gains(0, 0, 65536, 0)
    bank.set_goal_position(0, 0.5)
    error, dt = bank.goal_position[0], 0.001
    top = P.no_load_speed
    for _ in range(20_000):  # 20 s: unbounded, KPI x integral would be 40 rad/s, six times the top speed
        target, _ = bank.motor_commands(dt)
    assert target[0] == pytest.approx(top)
    bank.set_goal_position(0, -0.5)  # the error reverses: the integral unwinds from the top speed at once
    ki = 65536 / 65536 * SCALE
    steps = 0
    while bank.motor_commands(dt)[0][0] > 0:
        steps += 1
    assert steps == pytest.approx(top / (ki * abs(error) * dt), abs=2)  # 3.3 s, not 20 s


def test_the_derivative_term_slows_the_loop_without_making_it_oscillate() -> None:
    """The D term on the joint's rate, taken at the step's end (the rate the command itself sets):
    v = KPP e / (1 + KPD T); a large D gives a slow, monotone approach."""
    bank = position_bank(["a", "b"])
    bank.set_position_gains(1, 850, 0, 4000)  # the XL430-W250's factory D
    bank.set_goal_position(slice(None), 0.05)
    target, _ = bank.motor_commands(0.001)
    assert target[1] == pytest.approx(target[0] / (1 + 4000 / 16 * POSITION_LOOP_PERIOD * SCALE), rel=1e-12)
    with ServoBench(["plain", "damped"], inertia=0.01) as bench:
        bank = bench.servos
        bank.set_mode(slice(None), ActuatorMode.POSITION)
        bank.set_torque(slice(None), True)
        bank.set_position_gains(1, 850, 0, 16000)  # KPD x T x scale = 4: 5 times slower
        bank.set_goal_position(slice(None), 0.3)
        goal = bank.goal_position[0]
        trace = []
        for _ in range(3000):
            bench.step()
            trace.append(bank.position.copy())
        path = np.array(trace)
        assert np.all(np.diff(path[:, 1]) >= -1e-12)  # monotone: no overshoot, no oscillation
        time_constant = (1 + 4) / (850 / 128 * SCALE)  # 0.19 s
        reached = np.argmax(path[:, 1] >= goal * (1 - math.exp(-1))) * bench.time_step
        assert reached == pytest.approx(time_constant, rel=0.1)
        assert abs(path[-1, 0] - goal) < P.position_unit  # the plain loop is long there


def hold_against(bench: ServoBench, load: float, duration: float) -> np.ndarray:
    """Apply ``load`` [N m] on the rotor and return the output's angle at every step of ``duration``."""
    bench.load_torque[0] = load
    trace = []
    for _ in range(round(duration / bench.time_step)):
        bench.step()
        trace.append(bench.servos.position[0])
    return np.array(trace)


def test_a_holding_servo_lets_its_output_move_by_the_backlash_when_the_load_reverses() -> None:
    load = 0.5  # N m, a twelfth of the stall torque
    with ServoBench(["a"], inertia=0.001, params=Mx64Params(backlash=BACKLASH)) as bench:
        bank = bench.servos
        bank.set_mode(0, ActuatorMode.POSITION)
        bank.set_torque(0, True)
        bank.set_goal_position(0, 0.0)
        pushed = hold_against(bench, load, 0.5)
        assert abs(pushed[-1]) < P.position_unit  # the loop on the output encoder: back at the goal
        assert bank.gear_contact[0] == -1  # resting on the flank that pushes against the load
        assert bank.motor_side[0] == pytest.approx(pushed[-1] - BACKLASH / 2)
        reversed_ = hold_against(bench, -load, 0.5)
        travel = pushed[-1] - reversed_.min()  # free across the gap until the other flank catches it
        assert travel == pytest.approx(BACKLASH, rel=0.2)
        assert abs(reversed_[-1]) < P.position_unit  # and the loop brings it back
        assert bank.gear_contact[0] == 1
        contacts = []
        for _ in range(500):  # held: the flank stays in contact, no chattering
            bench.step()
            contacts.append(int(bank.gear_contact[0]))
        assert set(contacts) == {1}
    with ServoBench(["a"], inertia=0.001, params=Mx64Params(backlash=0.0)) as stiff:
        stiff.servos.set_mode(0, ActuatorMode.POSITION)
        stiff.servos.set_torque(0, True)
        hold_against(stiff, load, 0.5)
        assert np.ptp(hold_against(stiff, -load, 0.5)) < 0.05 * BACKLASH  # no free play without backlash


def test_a_step_in_goal_position_settles_within_two_ticks_with_backlash() -> None:
    with ServoBench(["up", "down", "loaded"], inertia=0.005, params=Mx64Params(backlash=BACKLASH)) as bench:
        bank = bench.servos
        bank.set_mode(slice(None), ActuatorMode.POSITION)
        bank.set_torque(slice(None), True)
        bench.load_torque[2] = -0.3
        bench.advance(0.3)
        bank.set_goal_position(slice(None), [0.5, -1.0, 0.5])
        goal = bank.goal_position.copy()
        trace, contacts = [], []
        for _ in range(2000):  # 2 s
            bench.step()
            trace.append(bank.present_position - goal)
            contacts.append(bank.gear_contact.copy())
        ticks = np.abs(np.array(trace)) / P.position_unit
        settled = np.all(ticks[1000:] <= 2, axis=0)  # the last second within 2 encoder ticks
        assert settled.all(), ticks[1000:].max(axis=0)
        late = np.array(trace)[1000:]
        assert np.all(np.ptp(late, axis=0) < BACKLASH)  # no limit cycle, let alone one of the backlash
        switches = np.count_nonzero(np.diff(np.array(contacts), axis=0), axis=0)
        # on the way: engaging, letting go as the loop slows down, braking on the other flank (and the
        # load taking over the braking); then no flank changes at all
        assert np.all(switches <= 6), switches
        assert not np.diff(np.array(contacts[1000:]), axis=0).any()


def test_with_the_torque_off_the_output_swings_across_the_gap_then_the_gearbox_holds() -> None:
    with ServoBench(["a"], inertia=0.001, params=Mx64Params(backlash=BACKLASH)) as bench:
        bank = bench.servos
        swing = hold_against(bench, 0.05, 0.3)  # well below the unpowered gearbox's holding friction
        assert swing[-1] == pytest.approx(BACKLASH / 2, rel=0.05)  # the gap was centred: half of it
        assert bank.gear_contact[0] == -1
        assert bank.motor_side[0] == pytest.approx(0.0, abs=1e-9)
        assert np.ptp(swing[-100:]) < 1e-6  # held there by the gearbox's friction
        bank.reset_internal_state()
        assert bank.gear_contact[0] == 0
        assert bank.motor_side[0] == bank.position[0]
