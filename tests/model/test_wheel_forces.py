"""Quasi-static lateral wheel forces: velocities against finite differences, the balance on w,
and the friction use of an unloaded or a near-singular support."""

from __future__ import annotations

import numpy as np
import pytest

from snake_hil.model.constraints import constraint_rows_from_headings
from snake_hil.model.geometry import ChainGeometry, ChainPose, headings
from snake_hil.model.wheel_forces import axle_velocities, forward_rows_from_headings, friction_use, lateral_forces


def finite_difference_axle_velocity(geom: ChainGeometry, q: np.ndarray,
                                    q_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    step = 1e-7
    ahead, behind = ChainPose(geom, q + step * q_dot), ChainPose(geom, q - step * q_dot)
    velocity = ((ahead.axles - behind.axles) / (2 * step))[1:]
    pose = ChainPose(geom, q)
    return np.einsum("ij,ij->i", velocity, pose.e[1:]), np.einsum("ij,ij->i", velocity, pose.normals[1:])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_axle_velocities_match_finite_differences_and_the_constraint_rows(seed: int) -> None:
    geom = ChainGeometry(8)
    rng = np.random.default_rng(seed)
    q = np.concatenate([rng.normal(0, 0.2, 3), rng.normal(0, 0.5, 7)])
    v, u = rng.normal(0, 0.05, 3), rng.normal(0, 0.3, 7)
    theta = headings(q)
    forward, sideways = axle_velocities(geom, theta, v, u)
    fd_forward, fd_sideways = finite_difference_axle_velocity(geom, q, np.concatenate([v, u]))
    np.testing.assert_allclose(forward, fd_forward, atol=1e-7)
    np.testing.assert_allclose(sideways, fd_sideways, atol=1e-7)
    a_full, b_full = constraint_rows_from_headings(geom, theta)
    np.testing.assert_allclose(sideways, a_full @ v - b_full @ u, atol=1e-12)
    # the forward rows are the w-part of the forward speed: with the joints still, F v is it
    still, _ = axle_velocities(geom, theta, v, np.zeros(7))
    np.testing.assert_allclose(forward_rows_from_headings(geom, theta) @ v, still, atol=1e-12)


def test_lateral_forces_balance_the_rolling_resistance_on_the_head_coordinates() -> None:
    geom = ChainGeometry(8)
    rng = np.random.default_rng(4)
    q = np.concatenate([[0.0, 0.0, 0.1], rng.normal(0, 0.6, 7)])
    theta = headings(q)
    a_full, _ = constraint_rows_from_headings(geom, theta)
    forward_rows = forward_rows_from_headings(geom, theta)
    mask = np.array([1, 0, 1, 1, 0, 1, 1.0])
    loads = np.array([0.3, 0.0, 0.2, 0.1, 0.0, 0.2, 0.2])
    speed = np.array([0.01, 0.0, -0.004, 0.0002, 0.0, 0.02, 0.005])
    lateral = lateral_forces(a_full, forward_rows, speed, loads, mask, 0.02)
    assert np.all(lateral[mask == 0] == 0.0)  # lifted links carry no force
    ramp = speed / np.maximum(np.abs(speed), 1e-3)
    push = 0.02 * loads * ramp * mask
    np.testing.assert_allclose(a_full.T @ lateral, forward_rows.T @ push, atol=1e-12)  # A_g^T lambda = sum F
    # least norm among all balancing forces: orthogonal to the null space of A_g^T
    grounded = mask > 0
    null = np.linalg.svd(a_full[grounded].T)[2][3:]
    np.testing.assert_allclose(null @ lateral[grounded], 0.0, atol=1e-12)


def test_friction_use_is_infinite_for_an_unloaded_link_that_needs_force_and_grows_near_singularity() -> None:
    lateral = np.array([0.01, 0.002, 0.0])
    assert friction_use(lateral, np.array([0.5, 0.0, 0.5]), np.ones(3), 1.0) == np.inf
    assert friction_use(lateral, np.array([0.5, 0.1, 0.0]), np.array([1, 1, 0.0]), 1.0) == pytest.approx(0.02)
    assert friction_use(np.zeros(3), np.zeros(3), np.ones(3), 1.0) == 0.0
    # three grounded links whose wheels become parallel: the same resistance needs ever more force
    geom = ChainGeometry(6)
    mask = np.array([1, 1, 1, 0, 0.0])
    loads = np.array([0.3, 0.4, 0.3, 0, 0.0])
    uses = []
    for bend in (0.6, 0.2, 0.05):
        q = np.array([0, 0, 0, bend, -bend, 0, 0, 0.0])
        theta = headings(q)
        a_full, _ = constraint_rows_from_headings(geom, theta)
        speed = np.full(5, 0.01)
        lateral = lateral_forces(a_full, forward_rows_from_headings(geom, theta), speed, loads, mask, 0.02)
        uses.append(float(friction_use(lateral, loads, mask, 1.0)))
    assert uses[0] < uses[1] < uses[2]
