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
from typing import cast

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
    """:func:`constraint_rows` from the link headings theta_1..theta_n (..., n).

    Uses ``sum_{m<j<i} C_ij = c_i (pc_{i-1} - pc_m) + s_i (ps_{i-1} - ps_m)`` with prefix sums
    ``pc_k = sum_{j<=k} cos theta_j`` (likewise ``ps``), so no n x n cosine matrix is formed.
    """
    n = geom.n
    length = geom.link_length
    c, s = np.cos(theta), np.sin(theta)
    prefix_c = c.cumsum(axis=-1)
    prefix_s = s.cumsum(axis=-1)
    ci, si = c[..., 1:, None], s[..., 1:, None]  # rows: links 1..n-1 (0-based)
    # sum_{j<i} C_ij for rows i = 1..n-1
    row_sum = ci[..., 0] * prefix_c[..., :-1] + si[..., 0] * prefix_s[..., :-1]
    a = np.empty((*theta.shape[:-1], n - 1, 3))
    a[..., 0] = -s[..., 1:]
    a[..., 1] = c[..., 1:]
    a[..., 2] = -(length * row_sum + geom.l_f)
    # b_im = L (sum_{j<i} C_ij - c_i pc_m - s_i ps_m) + l_f  for m < i, columns m = 0..n-2
    b = row_sum[..., :, None] - ci * prefix_c[..., None, : n - 1] - si * prefix_s[..., None, : n - 1]
    b *= length
    b += geom.l_f
    b *= _strictly_lower(n)[1:, : n - 1]
    return a, b


def a_rows_from_headings(geom: ChainGeometry, theta: FloatArray) -> FloatArray:
    """Only the A rows of :func:`constraint_rows_from_headings` (O(n) per configuration)."""
    c, s = np.cos(theta), np.sin(theta)
    row_sum = c[..., 1:] * c.cumsum(axis=-1)[..., :-1] + s[..., 1:] * s.cumsum(axis=-1)[..., :-1]
    a = np.empty((*theta.shape[:-1], geom.n - 1, 3))
    a[..., 0] = -s[..., 1:]
    a[..., 1] = c[..., 1:]
    a[..., 2] = -(geom.link_length * row_sum + geom.l_f)
    return a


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


def _det3(m: list[list[float]]) -> float:
    return (
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    )


def _solve3(m: FloatArray, rhs: FloatArray) -> FloatArray:
    """Solve 3 x 3 systems (..., 3, 3) x = (..., 3); Cramer's rule in floats for a single one.

    A single system is the per-tick case, where LAPACK's call overhead exceeds the arithmetic.
    """
    if m.ndim > 2:
        return cast(FloatArray, np.linalg.solve(m, rhs[..., None])[..., 0])
    rows = m.tolist()
    b = rhs.tolist()
    det = _det3(rows)
    if det == 0.0:
        raise np.linalg.LinAlgError("singular 3 x 3 system")
    out = []
    for col in range(3):
        replaced = [[b[r] if c == col else rows[r][c] for c in range(3)] for r in range(3)]
        out.append(_det3(replaced) / det)
    return np.array(out)


def singularity_measure(a: FloatArray) -> FloatArray:
    """k = det(A^T A) for A of shape (..., rows, 3); zero rows (masked links) contribute nothing."""
    gram = np.swapaxes(a, -1, -2) @ a
    if gram.ndim == 2:
        return np.array(_det3(gram.tolist()))
    out: FloatArray = np.linalg.det(gram)
    return out


def masked_k(a_full: FloatArray, mask: FloatArray) -> FloatArray:
    """k = det(A_sigma^T A_sigma) from the full rows and a grounded mask (..., n - 1)."""
    return singularity_measure(a_full * mask[..., :, None])


def input_rows(geom: ChainGeometry, theta: FloatArray, phi_dot: FloatArray) -> FloatArray:
    """B phi_dot for all wheeled rows (..., n - 1) without forming B.

    With U_i = sum_{m<i} phi_dot_m, Pc_i = sum_{m<i} pc_m phi_dot_m and Ps_i likewise,
    ``(B phi_dot)_i = L (S_i U_i - c_i Pc_i - s_i Ps_i) + l_f U_i`` where S_i = sum_{j<i} C_ij.
    """
    c, s = np.cos(theta), np.sin(theta)
    prefix_c = c.cumsum(axis=-1)
    prefix_s = s.cumsum(axis=-1)
    ci, si = c[..., 1:], s[..., 1:]
    row_sum = ci * prefix_c[..., :-1] + si * prefix_s[..., :-1]
    total = phi_dot.cumsum(axis=-1)  # U_i for rows i = 1..n-1 (0-based links)
    weighted_c = (prefix_c[..., :-1] * phi_dot).cumsum(axis=-1)
    weighted_s = (prefix_s[..., :-1] * phi_dot).cumsum(axis=-1)
    out: FloatArray = geom.link_length * (row_sum * total - ci * weighted_c - si * weighted_s) + geom.l_f * total
    return out


def head_velocity_from_input_rows(a_full: FloatArray, b_phi_dot: FloatArray, mask: FloatArray) -> FloatArray:
    """:func:`head_velocity` given ``B phi_dot`` (..., n - 1) instead of B."""
    am = a_full * mask[..., :, None]
    am_t = np.swapaxes(am, -1, -2)
    return _solve3(am_t @ am, (am_t @ b_phi_dot[..., None])[..., 0])


def head_velocity(
    a_full: FloatArray, b_full: FloatArray, mask: FloatArray, phi_dot: FloatArray
) -> FloatArray:
    """The model as a plant: w_dot solving A_sigma w_dot = B_sigma phi_dot in least squares.

    ``mask`` (..., n - 1) selects the grounded rows. Exact when the rows are consistent (as the
    controller's input makes them); the least-squares solution otherwise.
    """
    am = a_full * mask[..., :, None]
    am_t = np.swapaxes(am, -1, -2)
    rhs = (am_t @ (b_full @ phi_dot[..., None]))[..., 0]
    return _solve3(am_t @ am, rhs)
