"""Joint input of the paper, eqs. (3) and (6), batched over configurations and modes.

    u = B_sigma^+ A_sigma (w_d_dot - K (w - w_d)) + (I - B_sigma^+ B_sigma) phi_r_dot
    phi_r_dot = phi_d_dot - K_r (phi - phi_d)

B_sigma has full row rank for every mode (row of link i has the pivot l_f in column i - 1), so
``B^+ = B^T (B B^T)^-1`` and the input is computed as ``u = phi_r_dot + B^T z`` with
``(B B^T) z = A v - B phi_r_dot`` on the grounded rows. Working with the full n - 1 rows and a
0/1 mask keeps every mode the same shape, so all modes are solved in one batched call.
"""

from __future__ import annotations

import numpy as np

from snake_hil.model.constraints import constraint_rows
from snake_hil.model.geometry import ChainGeometry, FloatArray


def joint_input_from_rows(
    a_full: FloatArray, b_full: FloatArray, mask: FloatArray, v: FloatArray, phi_r_dot: FloatArray
) -> FloatArray:
    """u of eq. (3) from precomputed constraint rows; ``v`` is the commanded w_dot (..., 3)."""
    rows = b_full.shape[-2]
    b_grounded = b_full * mask[..., :, None]  # ungrounded rows zeroed
    gram = b_grounded @ np.swapaxes(b_grounded, -1, -2)
    gram[..., np.arange(rows), np.arange(rows)] += 1.0 - mask  # identity on ungrounded rows
    residual = (a_full @ v[..., None])[..., 0] - (b_full @ phi_r_dot[..., None])[..., 0]
    residual *= mask
    z = np.linalg.solve(gram, residual[..., None])
    out: FloatArray = phi_r_dot + (np.swapaxes(b_grounded, -1, -2) @ z)[..., 0]
    return out


def redundancy_velocity(
    phi: FloatArray, phi_d: FloatArray, phi_d_dot: FloatArray, k_r: float
) -> FloatArray:
    """phi_r_dot of eq. (6)."""
    out: FloatArray = phi_d_dot - k_r * (phi - phi_d)
    return out


def head_command(w: FloatArray, w_d: FloatArray, w_d_dot: FloatArray, k: float) -> FloatArray:
    """v = w_d_dot - K (w - w_d), the head velocity that makes e_dot = -K e (eq. (5))."""
    out: FloatArray = w_d_dot - k * (w - w_d)
    return out


def joint_input(
    geom: ChainGeometry,
    q: FloatArray,
    mask: FloatArray,
    w_d: FloatArray,
    w_d_dot: FloatArray,
    phi_d: FloatArray,
    phi_d_dot: FloatArray,
    k: float,
    k_r: float,
) -> FloatArray:
    """Joint input u (eq. (3) with (6)) for configurations ``q`` (..., n + 2) in modes ``mask``."""
    q = geom.check_q(q)
    a_full, b_full = constraint_rows(geom, q)
    v = head_command(q[..., :3], w_d, w_d_dot, k)
    phi_r_dot = redundancy_velocity(q[..., 3:], phi_d, phi_d_dot, k_r)
    return joint_input_from_rows(a_full, b_full, mask, v, phi_r_dot)
