"""The fidelity parameters of the plant: rolling and bearing resistance, compliant tyres, the head's
pose history (a motion capture's latency), and refusals of what the plant cannot be."""

import math

import numpy as np
import pytest

from snake_hil.scenario import Scenario, ScenarioError
from snake_hil.scenario.sections import PhysicsConfig
from snake_hil.sim.urdf import SnakeUrdfParams
from snake_hil.sim.world import SnakePlant, plant_for, stiffest_tyre

RIGID = {"rolling_resistance": 0.0, "bearing_friction": 0.0, "spinning_friction": 0.0,
         "tyre_lateral_compliance": 0.0, "backlash": 0.0}


def _straight_and_holding(physics: PhysicsConfig) -> SnakePlant:
    """A straight 6-link robot put down, every servo holding its joint at 0."""
    from snake_hil.sim.servo import ActuatorMode

    plant = SnakePlant(SnakeUrdfParams(6), physics)
    plant.put_down(np.zeros(8), np.zeros(5))
    bank = plant.servos
    bank.set_mode(slice(None), ActuatorMode.POSITION)
    bank.set_torque(slice(None), True)
    bank.goal_position[:] = 0.0
    return plant


def _coast(physics: PhysicsConfig, speed: float = 0.02, seconds: float = 1.5) -> np.ndarray:
    """The head's speed along x after pushing a straight robot forward (servos holding), per step."""
    plant = _straight_and_holding(physics)
    try:
        pb, cid = plant._pb, plant.client
        pb.resetBaseVelocity(plant.body, [speed, 0, 0], [0, 0, 0], physicsClientId=cid)  # the chain follows
        for wheel in plant._wheels:
            pb.resetJointState(plant.body, wheel, 0.0, speed / plant.robot.wheel_radius, physicsClientId=cid)
        x = []
        for _ in range(round(seconds / physics.time_step)):
            plant.step()
            x.append(plant.head_pose()[0])
        return np.diff(np.array(x)) / physics.time_step
    finally:
        plant.close()


def test_rolling_resistance_stops_a_coasting_robot_at_its_deceleration() -> None:
    """The issue's measurement: without any resistance a pushed robot coasts on; with the default
    rolling resistance it stops, decelerating at about c_rr g (the head carries no wheels, so a
    little less of the weight rolls)."""
    rolling = PhysicsConfig(**(RIGID | {"rolling_resistance": 0.02}))
    free = _coast(PhysicsConfig(**RIGID))
    braked = _coast(rolling)
    assert free[-1] > 0.005  # still coasting after 1.5 s
    assert abs(braked[-1]) < 1e-4  # stopped
    moving = np.flatnonzero(braked > 0.004)
    deceleration = (braked[moving[10]] - braked[moving[-1]]) / ((moving[-1] - moving[10]) * rolling.time_step)
    assert deceleration == pytest.approx(0.02 * 9.81, rel=0.35)


def test_a_compliant_tyre_deflects_by_force_times_compliance_and_recovers() -> None:
    """A sideways push on a standing robot: each loaded tyre's deflection, against its share of the
    push, is the compliance; the push gone, the springs take the robot back."""
    compliance = 6e-4
    plant = _straight_and_holding(PhysicsConfig(**(RIGID | {"tyre_lateral_compliance": compliance})))
    try:
        pb, cid = plant._pb, plant.client
        push, links = 0.5, [plant._yaw[i] for i in range(5)]
        start = plant.head_pose()[1]
        for _ in range(400):
            for link in links:  # push every wheeled link sideways (+y) at its joint frame
                pb.applyExternalForce(plant.body, link, [0, push / 5, 0], [0, 0, 0], pb.LINK_FRAME,
                                      physicsClientId=cid)
            plant.step()
        tyres = plant._tyres
        assert tyres is not None
        loaded = np.abs(tyres.deflection) > 0
        share = push / loaded.sum()
        assert np.median(np.abs(tyres.deflection[loaded])) == pytest.approx(share * compliance, rel=0.35)
        assert plant.head_pose()[1] - start > 0.5 * share * compliance  # the body gave way sideways
        for _ in range(400):
            plant.step()
        assert abs(plant.head_pose()[1] - start) < 0.3 * share * compliance
    finally:
        plant.close()


def test_the_head_pose_of_a_moment_ago_is_the_one_recorded_then() -> None:
    plant = SnakePlant(SnakeUrdfParams(6), PhysicsConfig(**RIGID))
    try:
        plant.put_down(np.zeros(8), np.zeros(5))
        plant.keep_pose_history(0.05)
        pb, cid = plant._pb, plant.client
        pb.resetBaseVelocity(plant.body, [0.05, 0, 0], [0, 0, 0.3], physicsClientId=cid)
        poses = {}
        for _ in range(20):
            plant.step()
            poses[round(plant.time, 9)] = plant.head_pose_3d()
        t = round(plant.time - 0.02, 9)
        tip, quaternion = plant.head_pose_3d_at(t)
        np.testing.assert_allclose(tip, poses[t][0], atol=1e-12)
        np.testing.assert_allclose(quaternion, poses[t][1], atol=1e-12)
        between = plant.head_pose_3d_at(t + 0.0025)[0]  # half-way between two steps
        np.testing.assert_allclose(between, (poses[t][0] + poses[round(t + 0.005, 9)][0]) / 2, atol=1e-12)
        np.testing.assert_array_equal(plant.head_pose_3d_at(plant.time + 1)[0], plant.head_pose_3d()[0])
    finally:
        plant.close()


def test_the_plant_refuses_a_tyre_its_step_cannot_keep_stable() -> None:
    scenario = Scenario.load("scenarios/paper_n6_case1.toml")
    least = stiffest_tyre(scenario.run.control_period / 4, 0.35)
    too_stiff = scenario.replace(plant={"tyre_lateral_compliance": least / 2}, randomize={"enabled": False})
    with pytest.raises(ScenarioError, match=r"\[plant\] tyre_lateral_compliance = .* stable from"):
        plant_for(too_stiff)


@pytest.mark.parametrize(("key", "value"), [("rolling_resistance", -0.01), ("rolling_resistance", 0.9),
                                            ("mocap_latency", 0.5), ("backlash", 0.2), ("mass_scale", 0.0),
                                            ("com_offset", 0.1), ("latency_timer", -1.0)])
def test_an_implausible_fidelity_value_is_refused_naming_its_key(key: str, value: float) -> None:
    with pytest.raises(ScenarioError, match=key):
        Scenario.load("scenarios/paper_n6_case1.toml").replace(plant={key: value})


def test_the_spinning_and_bearing_resistances_reach_bullet() -> None:
    """The configured values are what the engine holds (rolling friction over the floor's mu, the
    bearing's torque as the wheel motor's limit)."""
    physics = PhysicsConfig(floor_friction=0.8, rolling_resistance=0.03, spinning_friction=2e-3, bearing_friction=3e-4)
    plant = SnakePlant(SnakeUrdfParams(6), physics)
    try:
        pb, cid = plant._pb, plant.client
        info = pb.getDynamicsInfo(plant.body, plant._wheels[0], physicsClientId=cid)
        assert info[6] * 0.8 == pytest.approx(0.03 * plant.robot.wheel_radius)  # rolling friction
        assert info[7] * 0.8 == pytest.approx(2e-3)  # spinning friction
        wheel = plant._wheels[0]
        pb.resetJointState(plant.body, wheel, 0.0, 5.0, physicsClientId=cid)
        plant.step()
        assert math.isfinite(pb.getJointState(plant.body, wheel, physicsClientId=cid)[1])
    finally:
        plant.close()
