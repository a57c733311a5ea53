"""The PyBullet plant: ground truth, determinism, servo limits in physics, lift-off, sideslip."""

import dataclasses

import numpy as np
import pytest

from snake_hil.control.pitch import geometric_setpoints, table1_setpoints
from snake_hil.model.geometry import ChainGeometry, ChainPose
from snake_hil.model.modes import enumerate_modes
from snake_hil.model.support import support_margin
from snake_hil.run_modes.direct import run_direct
from snake_hil.run_setup import prepare
from snake_hil.scenario import load_scenario
from snake_hil.scenario.sections import PhysicsConfig
from snake_hil.sim.servo import ActuatorMode, Mx64Params
from snake_hil.sim.urdf import SnakeUrdfParams
from snake_hil.sim.world import SnakePlant
from tests.paths import SCENARIOS


@pytest.fixture(scope="module")
def plant6():
    with SnakePlant(SnakeUrdfParams(6)) as plant:
        yield plant


@pytest.fixture(scope="module")
def serpenoid_q():
    setup = prepare(load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(12.0))
    return setup.reference.sample(10.0).q_d


def test_ground_truth_matches_the_planar_model_after_reset(plant6, serpenoid_q) -> None:
    plant6.reset(serpenoid_q)
    np.testing.assert_allclose(plant6.head_pose(), serpenoid_q[:3], atol=1e-9)
    pose = ChainPose(ChainGeometry(6), serpenoid_q)
    np.testing.assert_allclose(plant6.tracked_points(), pose.anterior, atol=1e-9)
    np.testing.assert_allclose(plant6.body_cog()[:2], pose.body_cog, atol=1e-6)
    np.testing.assert_allclose(plant6.joint_angles(), serpenoid_q[3:], atol=1e-12)


def test_same_commands_give_the_same_state(plant6, serpenoid_q) -> None:
    hashes = []
    for _ in range(2):
        plant6.reset(serpenoid_q)
        bank = plant6.servos
        bank.set_mode(slice(None), ActuatorMode.VELOCITY)
        bank.set_torque(slice(None), True)
        bank.set_goal_velocity(slice(0, 5), [0.2, -0.1, 0.05, 0.3, -0.2])
        plant6.advance(0.5)
        hashes.append(plant6.state_hash())
    assert hashes[0] == hashes[1]
    plant6.reset(serpenoid_q)
    plant6.servos.set_torque(slice(None), True)
    plant6.advance(0.5)
    assert plant6.state_hash() != hashes[0]  # different commands, different state


def test_speed_is_clipped_and_a_stalled_joint_gives_at_most_stall_torque() -> None:
    """The servo model's envelope (rigid tyres: a compliant tyre's explicit spring may push a joint
    past its no-load speed for a step, which is the body's doing, not the motor's)."""
    with SnakePlant(SnakeUrdfParams(6), PhysicsConfig(tyre_lateral_compliance=0.0)) as plant6:
        _clipped_and_stalled(plant6)


def _clipped_and_stalled(plant6: SnakePlant) -> None:
    plant6.reset(np.zeros(8))
    bank = plant6.servos
    bank.set_mode(slice(None), ActuatorMode.POSITION)
    bank.set_torque(slice(None), True)
    bank.set_mode(0, ActuatorMode.VELOCITY)
    bank.set_goal_velocity(0, 50.0)  # far above the no-load speed
    peak_speed, peak_torque = 0.0, 0.0
    for _ in range(400):  # 1.7 s: the joint reaches its 2 rad limit and stalls against it
        plant6.step()
        peak_speed = max(peak_speed, abs(bank.velocity[0]))
        peak_torque = max(peak_torque, abs(bank.torque[0]))
    params = Mx64Params()
    assert peak_speed <= params.no_load_speed * 1.01
    assert peak_torque <= params.stall_torque + 1e-6
    assert bank.position[0] == pytest.approx(2.0, abs=0.02)
    assert abs(bank.torque[0]) > 0.5 * params.stall_torque  # pushing against the limit


@pytest.mark.parametrize("number", [1, 2, 3, 4, 5, 8])
def test_table1_lifts_exactly_on_a_straight_chain(plant6, number: int) -> None:
    mode = enumerate_modes(6)[number - 1]
    q = np.zeros(8)
    plant6.hold_posture(q, table1_setpoints(6, mode.grounded))
    assert plant6.grounded_links() == mode.grounded
    assert plant6.body_floor_contacts() == 0


def test_geometric_pattern_lifts_every_stable_mode_in_a_serpenoid_posture(plant6, serpenoid_q) -> None:
    geom = ChainGeometry(6)
    stable = [m for m in enumerate_modes(6) if support_margin(geom, serpenoid_q, m.grounded) > 0.005]
    assert len(stable) >= 8
    for mode in stable:
        plant6.hold_posture(serpenoid_q, geometric_setpoints(geom, serpenoid_q, mode.grounded)[0])
        assert plant6.grounded_links() == mode.grounded, mode.number
        loads = plant6.wheel_normal_forces().sum(axis=1)
        assert loads.sum() == pytest.approx(6 * 0.35 * 9.81, rel=0.02)  # the floor carries the robot


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_short_direct_run_keeps_sideslip_small(tmp_path) -> None:
    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").with_duration(6.0)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, yaw_command="position"))
    summary = run_direct(scenario, tmp_path).summary
    # sideways / forward speed of the grounded wheels: about 10 % on the default compliant tyres, which
    # creep sideways under a sideways force (4 % on rigid tyres, half of it from Goal Position's
    # 4096-tick resolution, which moves the slow yaw joints in steps)
    assert summary["sideslip_mean"] < 0.15
    assert summary["lift_mismatch_fraction"] == 0.0  # mode 1: every link grounded, and each carries load
    assert summary["head_slip_events"] == 0
    assert max(summary["max_f"]) < 0.03
    assert summary["ticks_with_body_on_floor"] == 0
    assert summary["completed"]


def test_sideslip_is_measured_at_the_contact_points_not_the_wheel_centres(plant6) -> None:
    # the whole robot rolling about a floor line along its (straight) chain: every contact point
    # stays on that line, so nothing slips, while each wheel centre moves sideways at omega * r
    plant6.reset(np.zeros(8))
    pb, cid = plant6._pb, plant6.client
    com, _ = pb.getBasePositionAndOrientation(plant6.body, physicsClientId=cid)
    omega = 0.2
    pb.resetBaseVelocity(plant6.body, linearVelocity=[0.0, -omega * com[2], 0.0], angularVelocity=[omega, 0.0, 0.0],
                         physicsClientId=cid)
    sideways, forward = plant6.wheel_velocities()
    np.testing.assert_allclose(sideways, 0.0, atol=1e-9)
    np.testing.assert_allclose(forward, 0.0, atol=1e-9)
    states = pb.getLinkStates(plant6.body, plant6._wheels, computeLinkVelocity=1, physicsClientId=cid)
    centre_sideways = np.array([s[6][1] for s in states])  # the axles point along y here
    np.testing.assert_allclose(np.abs(centre_sideways), omega * plant6.robot.wheel_radius, rtol=1e-6)
