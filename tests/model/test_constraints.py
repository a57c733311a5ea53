"""A_sigma, B_sigma against numerical derivatives of the axles' sideways velocity."""

import numpy as np
import pytest

from snake_hil.model.constraints import a_sigma, b_sigma, constraint_rows, head_velocity, masked_k
from snake_hil.model.geometry import ChainGeometry, ChainPose
from snake_hil.model.modes import enumerate_modes, grounded_mask


def sideways_velocity(geom: ChainGeometry, q: np.ndarray, q_dot: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """n_i . dP_i/dt for links 2..n by central differences of the axle positions."""
    plus = ChainPose(geom, q + h * q_dot).axles
    minus = ChainPose(geom, q - h * q_dot).axles
    velocity = (plus - minus) / (2 * h)
    normals = ChainPose(geom, q).normals
    return np.einsum("ij,ij->i", normals, velocity)[1:]


@pytest.mark.parametrize("n", range(4, 13))
def test_rows_match_finite_difference_for_random_modes(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    geom = ChainGeometry(n)
    modes = enumerate_modes(n)
    for _ in range(5):
        q = rng.uniform(-1.2, 1.2, n + 2)
        w_dot = rng.normal(size=3)
        phi_dot = rng.normal(size=n - 1)
        mode = modes[rng.integers(len(modes))]
        a = a_sigma(geom, q, mode.grounded)
        b = b_sigma(geom, q, mode.grounded)
        assert a.shape == (len(mode.grounded), 3)
        assert b.shape == (len(mode.grounded), n - 1)
        numeric = sideways_velocity(geom, q, np.concatenate([w_dot, phi_dot]))
        rows = [g - 2 for g in mode.grounded]
        np.testing.assert_allclose(a @ w_dot - b @ phi_dot, numeric[rows], atol=1e-7)


@pytest.mark.parametrize("n", [4, 6, 8, 12])
def test_all_grounded_b_is_square_and_invertible(n: int) -> None:
    rng = np.random.default_rng(n)
    geom = ChainGeometry(n)
    for _ in range(10):
        q = rng.uniform(-1.5, 1.5, n + 2)
        b = b_sigma(geom, q, tuple(range(2, n + 1)))
        assert b.shape == (n - 1, n - 1)
        singular_values = np.linalg.svd(b, compute_uv=False)
        assert singular_values.min() > 1e-3
        # independent of q: lower triangular with the axle offset l_f on the diagonal
        np.testing.assert_allclose(np.diag(b), geom.l_f)
        np.testing.assert_allclose(np.triu(b, k=1), 0.0)


def test_k_is_det_of_gram_and_masked_rows_count_once() -> None:
    rng = np.random.default_rng(7)
    geom = ChainGeometry(8)
    q = rng.uniform(-1, 1, 10)
    grounded = (2, 5, 7, 8)
    a = a_sigma(geom, q, grounded)
    singular_values = np.linalg.svd(a, compute_uv=False)
    a_full, _ = constraint_rows(geom, q)
    assert masked_k(a_full, grounded_mask(8, grounded)) == pytest.approx(np.prod(singular_values**2), rel=1e-10)


def test_head_velocity_solves_the_constraints_exactly_when_consistent() -> None:
    rng = np.random.default_rng(3)
    geom = ChainGeometry(6)
    q = rng.uniform(-1, 1, 8)
    grounded = (2, 4, 6)
    a = a_sigma(geom, q, grounded)
    b = b_sigma(geom, q, grounded)
    w_dot = rng.normal(size=3)
    phi_dot = np.linalg.pinv(b) @ (a @ w_dot)  # a consistent joint velocity
    a_full, b_full = constraint_rows(geom, q)
    np.testing.assert_allclose(head_velocity(a_full, b_full, grounded_mask(6, grounded), phi_dot), w_dot, atol=1e-10)


def test_rejects_links_outside_the_wheeled_range() -> None:
    with pytest.raises(ValueError, match="grounded links"):
        a_sigma(ChainGeometry(6), np.zeros(8), (1, 2, 3))
