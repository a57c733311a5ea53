"""No-sideslip constraints of the grounded wheeled links: A_sigma(q) w_dot = B_sigma(q) phi_dot.

Derivation (0-based link index i = 0..n-1 here, link 0 the head). With
``theta_j = theta_h + sum_{m<j} phi_m`` and ``C_ij = cos(theta_i - theta_j)`` the axle midpoint
is ``P_i = p_h - L sum_{j<i} e_j - l_f e_i``, hence::

    n_i . dP_i/dt = n_i . p_h_dot - L sum_{j<i} C_ij theta_j_dot - l_f theta_i_dot

Requiring zero sideways velocity and collecting the coefficients of ``w_dot`` and ``phi_dot``::

    a_i = [-sin theta_i, cos theta_i, -(L sum_{j<i} C_ij + l_f)]
    b_im = L sum_{m<j<i} C_ij + l_f    for m < i,   0 otherwise

so every wheeled link i >= 1 contributes the row ``a_i . w_dot = b_i . phi_dot``. A mode stacks
the rows of its grounded links. All functions accept a leading batch shape.
"""

from __future__ import annotations

from collections.abc import Iterable
from functools import lru_cache

import numpy as np

from snake_hil.model.geometry import ChainGeometry, FloatArray, headings


@lru_cache(maxsize=64)
def _strictly_lower(n: int) -> FloatArray:
    out: FloatArray = np.tril(np.ones((n, n)), k=-1)
    out.setflags(write=False)
    return out


def constraint_rows(geom: ChainGeometry, q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Constraint rows of all wheeled links 2..n.

    Returns ``(A, B)`` of shapes (..., n - 1, 3) and (..., n - 1, n - 1); row r belongs to link
    r + 2 (1-based), so a mode's A_sigma, B_sigma are the rows of its grounded links.
    """
    return constraint_rows_from_headings(geom, headings(geom.check_q(q)))


def constraint_rows_from_headings(geom: ChainGeometry, theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """:func:`constraint_rows` from the link headings theta_1..theta_n (..., n)."""
    n = geom.n
    length = geom.link_length
    lower = _strictly_lower(n)
    c, s = np.cos(theta), np.sin(theta)
    # C[..., i, j] = cos(theta_i - theta_j), kept for j < i only
    cos_lower = (c[..., :, None] * c[..., None, :] + s[..., :, None] * s[..., None, :]) * lower
    # cum[..., i, m] = sum_{j <= m, j < i} C_ij
    cum = np.cumsum(cos_lower, axis=-1)
    row_sum = cum[..., :, -1]  # sum_{j<i} C_ij
    a = np.empty(theta.shape[:-1] + (n - 1, 3))
    a[..., 0] = -s[..., 1:]
    a[..., 1] = c[..., 1:]
    a[..., 2] = -(length * row_sum[..., 1:] + geom.l_f)
    # b_im = L (sum_{j<i} C_ij - sum_{j<=m} C_ij) + l_f for m < i
    b = (length * (row_sum[..., 1:, None] - cum[..., 1:, : n - 1]) + geom.l_f) * lower[1:, : n - 1]
    return a, b


def _row_indices(geom: ChainGeometry, grounded: Iterable[int]) -> list[int]:
    rows = sorted(set(int(g) for g in grounded))
    if any(g < 2 or g > geom.n for g in rows):
        raise ValueError(f"grounded links must be in 2..{geom.n}, got {rows}")
    return [g - 2 for g in rows]


def a_sigma(geom: ChainGeometry, q: FloatArray, grounded: Iterable[int]) -> FloatArray:
    """A_sigma(q): rows of the grounded links (1-based numbers in 2..n), shape (..., |G|, 3)."""
    a, _ = constraint_rows(geom, q)
    return a[..., _row_indices(geom, grounded), :]


def b_sigma(geom: ChainGeometry, q: FloatArray, grounded: Iterable[int]) -> FloatArray:
    """B_sigma(q): rows of the grounded links, shape (..., |G|, n - 1)."""
    _, b = constraint_rows(geom, q)
    return b[..., _row_indices(geom, grounded), :]


def singularity_measure(a: FloatArray) -> FloatArray:
    """k = det(A^T A) for A of shape (..., rows, 3); zero rows (masked links) contribute nothing."""
    return np.linalg.det(np.swapaxes(a, -1, -2) @ a)


def masked_k(a_full: FloatArray, mask: FloatArray) -> FloatArray:
    """k = det(A_sigma^T A_sigma) from the full rows and a grounded mask (..., n - 1)."""
    return singularity_measure(a_full * mask[..., :, None])


def head_velocity(
    a_full: FloatArray, b_full: FloatArray, mask: FloatArray, phi_dot: FloatArray
) -> FloatArray:
    """The model as a plant: w_dot solving A_sigma w_dot = B_sigma phi_dot in least squares.

    ``mask`` (..., n - 1) selects the grounded rows. Exact when the rows are consistent (as the
    controller's input makes them); the least-squares solution otherwise.
    """
    am = a_full * mask[..., :, None]
    am_t = np.swapaxes(am, -1, -2)
    rhs = am_t @ (b_full @ phi_dot[..., None])
    out: FloatArray = np.linalg.solve(am_t @ am, rhs)[..., 0]
    return out
