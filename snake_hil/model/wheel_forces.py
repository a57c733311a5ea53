"""Quasi-static lateral wheel forces: how much of the friction cone a mode's motion needs.

The no-sideslip constraint of a grounded link holds only while the sideways force it takes stays
inside mu N of its wheels. Which force? The body moves slowly (the paper's reference: 7.5 mm/s)
and the links are light, so the inertial forces are negligible (a probe of the n = 8 runs found
~0.2 uN); what the wheels must balance is the rolling resistance of the grounded wheels. The
joints are actuated, so the servos take the joint rows of the balance; the head's three
coordinates w are not, so there the lateral forces lambda_g of the grounded links must hold the
rolling resistance alone:

    A_g^T lambda = c_rr sum_g N_g sgn(s_g) F_g

with ``a_g`` the w-part of the lateral-velocity row (``model.constraints``), ``F_g`` the w-part of
the forward-velocity row of link g's axle, ``s_g`` its forward speed under the predicted motion and
``N_g`` its share of the weight (``model.support.elastic_link_loads``). With more than three
grounded links the balance is statically indeterminate; the least-norm lambda is taken (the least
lateral force that balances). The *friction use* of link g is ``|lambda_g| / (mu N_g)``: 1 means it
is on the edge of its friction cone, and an unloaded link (N_g = 0) that needs any force has
infinite use. Near-singular modes (small k of (9)) need large lambda for any load: this is the
physical scale of condition (9).

Forces are in shares of the robot's weight. Does not model: inertia, the drag of lifted links that
touch the floor, tyre compliance, the joints' friction.
"""

from __future__ import annotations

import numpy as np

from snake_hil.model.geometry import ChainGeometry, FloatArray

#: below this forward speed [m/s] rolling resistance is taken proportional to the speed (static
#: rolling friction takes any value up to c_rr N; the ramp keeps the estimate continuous)
ROLLING_SPEED_SCALE = 1e-3


def forward_rows_from_headings(geom: ChainGeometry, theta: FloatArray) -> FloatArray:
    """w-part of the forward-velocity rows of the axles of links 2..n, (..., n - 1, 3).

    The axle of link j moves forward at ``F_j . w_dot + (joint terms)`` with
    ``F_j = (cos theta_j, sin theta_j, -L sum_{m<j} sin(theta_j - theta_m))``.
    """
    c, s = np.cos(theta), np.sin(theta)
    pc = np.cumsum(c, axis=-1)[..., :-1]
    ps = np.cumsum(s, axis=-1)[..., :-1]
    cj, sj = c[..., 1:], s[..., 1:]
    out = np.empty((*theta.shape[:-1], geom.n - 1, 3))
    out[..., 0] = cj
    out[..., 1] = sj
    out[..., 2] = -geom.link_length * (sj * pc - cj * ps)
    return out


def axle_velocities(geom: ChainGeometry, theta: FloatArray, v: FloatArray,
                    u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(forward, sideways) speed of the axles of links 2..n, each (..., n - 1), for head velocity
    ``v`` (..., 3) and joint rates ``u`` (..., n - 1); headings ``theta`` (..., n)."""
    rates = np.concatenate([v[..., 2:3], v[..., 2:3] + np.cumsum(u, axis=-1)], axis=-1)  # theta_dot
    c, s = np.cos(theta), np.sin(theta)
    # velocity of the anterior end of link j: v_xy - L sum_{m<j} theta_dot_m e_m^perp
    ex = np.cumsum(-rates * s, axis=-1)[..., :-1]  # sum of theta_dot_m e_m^perp, x (e^perp = (-s, c))
    ey = np.cumsum(rates * c, axis=-1)[..., :-1]
    length, l_f = geom.link_length, geom.l_f
    vx = v[..., 0:1] - length * ex - l_f * rates[..., 1:] * -s[..., 1:]
    vy = v[..., 1:2] - length * ey - l_f * rates[..., 1:] * c[..., 1:]
    cj, sj = c[..., 1:], s[..., 1:]
    forward = cj * vx + sj * vy
    sideways = -sj * vx + cj * vy
    return forward, sideways


def lateral_forces(a_rows: FloatArray, forward_rows: FloatArray, forward_speed: FloatArray, loads: FloatArray,
                   grounded: FloatArray, rolling_resistance: float) -> FloatArray:
    """Least-norm lateral forces lambda (..., n - 1) [weight shares] that balance the rolling
    resistance on w; zero on the rows ``grounded`` (..., n - 1) does not mark. ``loads`` (..., n - 1)
    is each link's weight share, ``a_rows``/``forward_rows`` (..., n - 1, 3)."""
    ramp = forward_speed / np.maximum(np.abs(forward_speed), ROLLING_SPEED_SCALE)
    push = rolling_resistance * loads * ramp * grounded  # rolling resistance, against the motion
    rhs = np.einsum("...r,...rk->...k", push, forward_rows)
    a_g = a_rows * grounded[..., None]
    gram = np.swapaxes(a_g, -1, -2) @ a_g
    coefficients = np.linalg.pinv(gram) @ rhs[..., None]  # a singular gram: the least-norm answer
    out: FloatArray = (a_g @ coefficients)[..., 0]
    return out


def friction_use(lateral: FloatArray, loads: FloatArray, grounded: FloatArray, friction: float) -> FloatArray:
    """max over grounded links of |lambda_g| / (mu N_g), (...); inf when an unloaded grounded link
    needs force, 0 when no grounded link needs any."""
    need = np.abs(lateral)
    cone = friction * np.maximum(loads, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        use = np.where(need > 0, need / cone, 0.0)
    use = np.where(grounded > 0, use, 0.0)
    out: FloatArray = use.max(axis=-1)
    return out
