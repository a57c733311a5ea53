"""The compiled per-tick kernels agree with the NumPy reference implementations."""

import numpy as np
import pytest

from snake_hil.control.joint_input import joint_input_from_rows
from snake_hil.model import kernels
from snake_hil.model.constraints import a_rows_from_headings, constraint_rows_from_headings, masked_k
from snake_hil.model.geometry import ChainGeometry, ChainPose, headings
from snake_hil.model.kinematics import step_zoh
from snake_hil.model.support import margin_of_pose, signed_distance_to_hull


def _random_case(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A configuration and a grounded mask whose constraint rows are well conditioned (k > 1e-3):
    near-singular modes amplify rounding, and there the two summation orders may differ more."""
    geom = ChainGeometry(n)
    while True:
        q = np.concatenate([rng.normal(size=2), rng.uniform(-np.pi, np.pi, 1), rng.uniform(-1.2, 1.2, n - 1)])
        mask = (rng.random(n - 1) < 0.6).astype(float)
        if mask.sum() >= 3 and float(masked_k(a_rows_from_headings(geom, headings(q)), mask)) > 1e-3:
            return q, mask


@pytest.mark.parametrize("n", [4, 6, 8, 12, 16])
def test_plant_step_matches_reference(n: int) -> None:
    geom = ChainGeometry(n, link_masses=tuple(np.linspace(1.0, 2.0, n)))
    tick = kernels.TickKernels(geom)
    rng = np.random.default_rng(n)
    for _ in range(100):
        q, mask = _random_case(rng, n)
        u = rng.normal(size=n - 1)
        expected = step_zoh(geom, q, u, mask, 0.02)
        np.testing.assert_allclose(tick.step_zoh(q, u, mask, 0.02), expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", [4, 6, 8, 12, 16])
def test_controller_outputs_match_reference(n: int) -> None:
    geom = ChainGeometry(n, l_g=0.05, link_masses=tuple(np.linspace(2.0, 1.0, n)))
    tick = kernels.TickKernels(geom)
    rng = np.random.default_rng(100 + n)
    for _ in range(100):
        q, mask = _random_case(rng, n)
        v, phi_r_dot, points_d = rng.normal(size=3), rng.normal(size=n - 1), rng.normal(size=(n, 2))
        u, f, d, k = tick.controller_outputs(q, mask, v, phi_r_dot, points_d)
        pose = ChainPose(geom, q)
        a_full, b_full = constraint_rows_from_headings(geom, pose.theta)
        expected_u = joint_input_from_rows(a_full, b_full, mask, v, phi_r_dot)
        # B_G B_G^T grows ill-conditioned with n: compare against the size of u, not entry by entry
        np.testing.assert_allclose(u, expected_u, rtol=0, atol=1e-10 * max(1.0, float(np.abs(expected_u).max())))
        np.testing.assert_allclose(f, np.linalg.norm(pose.anterior - points_d, axis=-1), rtol=0, atol=1e-13)
        grounded = tuple(int(r) + 2 for r in np.flatnonzero(mask))
        assert d == pytest.approx(margin_of_pose(pose, grounded), abs=1e-13)
        assert k == pytest.approx(float(masked_k(a_full, mask)), rel=1e-12)


def test_joint_input_meets_the_constraints() -> None:
    """The kernel's u makes the grounded rows consistent with the commanded head velocity."""
    geom = ChainGeometry(8)
    tick = kernels.TickKernels(geom)
    rng = np.random.default_rng(7)
    q, mask = _random_case(rng, 8)
    v, phi_r_dot = rng.normal(size=3), rng.normal(size=7)
    u, *_ = tick.controller_outputs(q, mask, v, phi_r_dot, np.zeros((8, 2)))
    a_full, b_full = constraint_rows_from_headings(geom, headings(q))
    grounded = mask > 0
    np.testing.assert_allclose(a_full[grounded] @ v, b_full[grounded] @ u, atol=1e-12)


@pytest.mark.parametrize(
    "points",
    [
        np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]),  # collinear: no interior
        np.array([[0.5, 0.5], [0.5, 0.5]]),  # one point twice
        np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 0.0]]),  # a repeated vertex
        np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
    ],
)
@pytest.mark.parametrize("point", [np.array([0.25, 0.25]), np.array([0.5, 0.5]), np.array([3.0, -1.0])])
def test_signed_distance_degenerate_sets(points: np.ndarray, point: np.ndarray) -> None:
    value = kernels._signed_distance(float(point[0]), float(point[1]), points, len(points))
    assert value == pytest.approx(signed_distance_to_hull(point, points), abs=1e-15)


def test_no_grounded_link_has_no_margin() -> None:
    geom = ChainGeometry(6)
    tick = kernels.TickKernels(geom)
    *_, d, k = tick.controller_outputs(np.zeros(8), np.zeros(5), np.zeros(3), np.zeros(5), np.zeros((6, 2)))
    assert d == -np.inf
    assert k == 0.0
