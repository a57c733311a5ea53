"""Joint input (3)+(6) against the pseudoinverse formula written out."""

import numpy as np
import pytest

from snake_hil.control.joint_input import joint_input
from snake_hil.model.constraints import a_sigma, b_sigma
from snake_hil.model.geometry import ChainGeometry
from snake_hil.model.modes import ModeSet


@pytest.mark.parametrize("n", [4, 6, 8])
def test_matches_pseudoinverse_formula_for_every_mode(n: int) -> None:
    rng = np.random.default_rng(n)
    geom = ChainGeometry(n)
    modes = ModeSet.for_robot(n)
    q = rng.uniform(-1, 1, n + 2)
    w_d, w_d_dot = rng.normal(size=3), rng.normal(size=3)
    phi_d, phi_d_dot = rng.normal(size=n - 1), rng.normal(size=n - 1)
    k, k_r = 2.0, 1.0
    batch = joint_input(geom, np.broadcast_to(q, (len(modes), n + 2)), modes.masks,
                        w_d, w_d_dot, phi_d, phi_d_dot, k, k_r)
    for row, mode in enumerate(modes.modes):
        a = a_sigma(geom, q, mode.grounded)
        b = b_sigma(geom, q, mode.grounded)
        b_pinv = np.linalg.pinv(b)
        phi_r_dot = phi_d_dot - k_r * (q[3:] - phi_d)
        expected = b_pinv @ a @ (w_d_dot - k * (q[:3] - w_d)) + (np.eye(n - 1) - b_pinv @ b) @ phi_r_dot
        np.testing.assert_allclose(batch[row], expected, atol=1e-10)
        # the constraint rows are met exactly: B u = A (w_d_dot - K e)
        np.testing.assert_allclose(b @ batch[row], a @ (w_d_dot - k * (q[:3] - w_d)), atol=1e-10)


def test_redundancy_moves_joints_towards_reference_in_the_null_space() -> None:
    geom = ChainGeometry(6)
    q = np.array([0.0, 0.0, 0.2, 0.3, -0.3, 0.3, -0.3, 0.3])
    phi_d = q[3:] + 0.1
    zero = np.zeros(3)
    grounded_three = ModeSet.for_robot(6).by_number(7)  # {2,3,4}: links 5, 6 free
    mask = np.zeros(5)
    mask[[g - 2 for g in grounded_three.grounded]] = 1.0
    u = joint_input(geom, q, mask, q[:3], zero, phi_d, np.zeros(5), 2.0, 1.0)
    # with no head error the last joints (unconstrained) move straight to their reference
    np.testing.assert_allclose(u[3:], 0.1, atol=1e-12)
