"""The paper's kinematic model used as a plant: q_dot = [w_dot, u] with A_sigma w_dot = B_sigma u.

The joint velocities are the input; the head moves as the grounded wheels' no-sideslip
constraints allow (least squares when the rows are not exactly consistent). Integration holds
u constant over a step (zero-order hold, as a servo command) and uses Heun's method, which for
the slow motions of the paper agrees with classical RK4 to well below 1e-6 m at 50 Hz while
costing half as much. Does not model: dynamics, wheel slip, servo limits (those belong to the
PyBullet plant).
"""

from __future__ import annotations

import numpy as np

from snake_hil.model.constraints import a_rows_from_headings, head_velocity_from_input_rows, input_rows
from snake_hil.model.geometry import ChainGeometry, FloatArray, headings


def chain_rate(geom: ChainGeometry, q: FloatArray, u: FloatArray, mask: FloatArray) -> FloatArray:
    """q_dot for joint velocities ``u`` in the mode given by the grounded ``mask`` (n - 1,).

    ``B u`` is formed in O(n) from prefix sums (see :func:`input_rows`), not from B itself.
    """
    theta = headings(q)
    a_full = a_rows_from_headings(geom, theta)
    out: FloatArray = np.empty(q.shape)
    out[..., :3] = head_velocity_from_input_rows(a_full, input_rows(geom, theta, u), mask)
    out[..., 3:] = u
    return out


def step_zoh(geom: ChainGeometry, q: FloatArray, u: FloatArray, mask: FloatArray, dt: float) -> FloatArray:
    """Advance q by ``dt`` with u held constant (Heun's method)."""
    k1 = chain_rate(geom, q, u, mask)
    k2 = chain_rate(geom, q + dt * k1, u, mask)
    out: FloatArray = q + 0.5 * dt * (k1 + k2)
    return out
