"""Compiled single-configuration kernels for the per-tick path: plant step and controller outputs.

The batched NumPy functions of :mod:`~snake_hil.model.constraints`, :mod:`~snake_hil.model.kinematics`
and :mod:`~snake_hil.model.support` are the reference implementations (and what mode selection
uses, over many configurations at once). At one configuration per tick their cost is the call
overhead of some hundred tiny array operations, so the closed loop uses these loops compiled by
numba instead: the same formulas, summed in the same order where it matters, agreeing with the
reference to rounding (tests compare them on random configurations). ``cache=True`` keeps the
machine code beside the source, so only the first import on a machine compiles.

Conventions as in :mod:`~snake_hil.model.constraints`: ``q`` is (n + 2,), link index 0 is the head,
``mask`` (n - 1,) is 1.0 on the grounded wheeled links 2..n and 0.0 elsewhere.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from snake_hil.model.geometry import ChainGeometry, FloatArray


@njit(cache=True)
def _headings(q: FloatArray, c: FloatArray, s: FloatArray) -> None:
    theta = 0.0
    for i in range(c.shape[0]):
        theta += q[2 + i]
        c[i] = math.cos(theta)
        s[i] = math.sin(theta)


@njit(cache=True)
def _solve3(m: FloatArray, rhs: FloatArray, out: FloatArray) -> None:
    """Cramer's rule for one 3 x 3 system, as the reference ``_solve3``; singular -> NaN."""
    det = (m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
           - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
           + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]))
    if det == 0.0:
        out[:] = np.nan
        return
    for col in range(3):
        r = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                r[i, j] = rhs[i] if j == col else m[i, j]
        out[col] = (r[0, 0] * (r[1, 1] * r[2, 2] - r[1, 2] * r[2, 1])
                    - r[0, 1] * (r[1, 0] * r[2, 2] - r[1, 2] * r[2, 0])
                    + r[0, 2] * (r[1, 0] * r[2, 1] - r[1, 1] * r[2, 0])) / det


@njit(cache=True)
def _chain_rate(q: FloatArray, u: FloatArray, mask: FloatArray, length: float, l_f: float,
                out: FloatArray) -> None:
    """q_dot of the kinematic model (see :func:`snake_hil.model.kinematics.chain_rate`)."""
    n = q.shape[0] - 2
    c = np.empty(n)
    s = np.empty(n)
    _headings(q, c, s)
    gram = np.zeros((3, 3))
    rhs = np.zeros(3)
    row = np.empty(3)
    pc = c[0]
    ps = s[0]
    total = 0.0
    weighted_c = 0.0
    weighted_s = 0.0
    for i in range(1, n):
        # prefix sums over links < i, input sums over joints m < i (joint m joins links m, m + 1)
        total += u[i - 1]
        weighted_c += pc * u[i - 1]
        weighted_s += ps * u[i - 1]
        row_sum = c[i] * pc + s[i] * ps
        b_u = length * (row_sum * total - c[i] * weighted_c - s[i] * weighted_s) + l_f * total
        pc += c[i]
        ps += s[i]
        weight = mask[i - 1]
        if weight == 0.0:
            continue
        row[0] = -s[i] * weight
        row[1] = c[i] * weight
        row[2] = -(length * row_sum + l_f) * weight
        for a in range(3):
            rhs[a] += row[a] * b_u
            for b in range(3):
                gram[a, b] += row[a] * row[b]
    head = np.empty(3)
    _solve3(gram, rhs, head)
    out[:3] = head
    out[3:] = u


@njit(cache=True)
def step_zoh(q: FloatArray, u: FloatArray, mask: FloatArray, length: float, l_f: float,
             dt: float) -> FloatArray:
    """Heun step of the kinematic model with u held, as :func:`snake_hil.model.kinematics.step_zoh`."""
    k1 = np.empty(q.shape[0])
    k2 = np.empty(q.shape[0])
    _chain_rate(q, u, mask, length, l_f, k1)
    _chain_rate(q + dt * k1, u, mask, length, l_f, k2)
    return q + 0.5 * dt * (k1 + k2)


@njit(cache=True)
def _joint_input(c: FloatArray, s: FloatArray, mask: FloatArray, v: FloatArray, phi_r_dot: FloatArray,
                 length: float, l_f: float, u: FloatArray) -> float:
    """u of eq. (3) into ``u``; returns k = det(A_sigma^T A_sigma)."""
    n = c.shape[0]
    pc = np.empty(n)
    ps = np.empty(n)
    pc[0] = c[0]
    ps[0] = s[0]
    for i in range(1, n):
        pc[i] = pc[i - 1] + c[i]
        ps[i] = ps[i - 1] + s[i]
    rows = np.empty(n - 1, dtype=np.int64)
    count = 0
    for r in range(n - 1):
        if mask[r] != 0.0:
            rows[count] = r
            count += 1
    # grounded rows of B (link i = r + 1, columns m < i) and the residual A v - B phi_r_dot
    b = np.zeros((count, n - 1))
    residual = np.empty(count)
    a_gram = np.zeros((3, 3))
    a = np.empty(3)
    for g in range(count):
        i = rows[g] + 1
        row_sum = c[i] * pc[i - 1] + s[i] * ps[i - 1]
        for m in range(i):
            b[g, m] = length * (row_sum - c[i] * pc[m] - s[i] * ps[m]) + l_f
        a[0] = -s[i]
        a[1] = c[i]
        a[2] = -(length * row_sum + l_f)
        acc = a[0] * v[0] + a[1] * v[1] + a[2] * v[2]
        for m in range(i):
            acc -= b[g, m] * phi_r_dot[m]
        residual[g] = acc
        for x in range(3):
            for y in range(3):
                a_gram[x, y] += a[x] * a[y]
    k = (a_gram[0, 0] * (a_gram[1, 1] * a_gram[2, 2] - a_gram[1, 2] * a_gram[2, 1])
         - a_gram[0, 1] * (a_gram[1, 0] * a_gram[2, 2] - a_gram[1, 2] * a_gram[2, 0])
         + a_gram[0, 2] * (a_gram[1, 0] * a_gram[2, 1] - a_gram[1, 1] * a_gram[2, 0]))
    # (B_G B_G^T) z = residual by Cholesky (B_G has full row rank: pivot l_f in column i - 1)
    chol = np.zeros((count, count))
    for x in range(count):
        for y in range(x + 1):
            acc = 0.0
            for m in range(n - 1):
                acc += b[x, m] * b[y, m]
            for p in range(y):
                acc -= chol[x, p] * chol[y, p]
            chol[x, y] = math.sqrt(acc) if x == y else acc / chol[y, y]
    z = residual.copy()
    for x in range(count):
        for p in range(x):
            z[x] -= chol[x, p] * z[p]
        z[x] /= chol[x, x]
    for x in range(count - 1, -1, -1):
        for p in range(x + 1, count):
            z[x] -= chol[p, x] * z[p]
        z[x] /= chol[x, x]
    for m in range(n - 1):
        acc = phi_r_dot[m]
        for g in range(count):
            acc += b[g, m] * z[g]
        u[m] = acc
    return float(k)


@njit(cache=True)
def _support_gap(dx: float, dy: float, rel: FloatArray, count: int) -> float:
    """h(u) - u . x for the direction (dx, dy) and points relative to x; NaN for a null direction."""
    norm = math.hypot(dx, dy)
    if not norm > 1e-15:
        return np.nan
    support = -np.inf
    for p in range(count):
        value = dx * rel[p, 0] + dy * rel[p, 1]
        if value > support:
            support = value
    return support / norm


@njit(cache=True)
def _signed_distance(x: float, y: float, points: FloatArray, count: int) -> float:
    """Signed distance of (x, y) to the hull of ``points[:count]`` (inside > 0) by the support
    function over the same directions as :func:`snake_hil.model.support.signed_distance_to_hull`:
    both normals of every pair of points and the direction from every point to (x, y)."""
    if count == 0:
        return -np.inf
    rel = np.empty((count, 2))
    for p in range(count):
        rel[p, 0] = points[p, 0] - x
        rel[p, 1] = points[p, 1] - y
    best = np.inf
    for first in range(count):
        for second in range(first + 1, count):
            ex = rel[second, 0] - rel[first, 0]
            ey = rel[second, 1] - rel[first, 1]
            for sign in (1.0, -1.0):
                gap = _support_gap(-sign * ey, sign * ex, rel, count)
                if gap < best:  # False for NaN: a null direction is skipped
                    best = gap
    for p in range(count):
        gap = _support_gap(-rel[p, 0], -rel[p, 1], rel, count)
        if gap < best:
            best = gap
    return best if best < np.inf else 0.0


@njit(cache=True)
def controller_outputs(q: FloatArray, mask: FloatArray, v: FloatArray, phi_r_dot: FloatArray,
                       points_d: FloatArray, weights: FloatArray, length: float, l_f: float, l_g: float,
                       l_w: float) -> tuple[FloatArray, FloatArray, float, float]:
    """(u, f, d, k) of one controller step: the joint input, every tracked point's error, the CoG
    margin in the support polygon of ``mask`` and det(A_sigma^T A_sigma)."""
    n = q.shape[0] - 2
    c = np.empty(n)
    s = np.empty(n)
    _headings(q, c, s)
    u = np.empty(n - 1)
    k = _joint_input(c, s, mask, v, phi_r_dot, length, l_f, u)
    f = np.empty(n)
    ax = q[0]
    ay = q[1]
    cog_x = 0.0
    cog_y = 0.0
    contacts = np.empty((2 * (n - 1), 2))
    count = 0
    for i in range(n):
        if i > 0:  # anterior end of link i: the previous link's posterior joint
            ax -= length * c[i - 1]
            ay -= length * s[i - 1]
        f[i] = math.hypot(ax - points_d[i, 0], ay - points_d[i, 1])
        cog_x += weights[i] * (ax - l_g * c[i])
        cog_y += weights[i] * (ay - l_g * s[i])
        if i > 0 and mask[i - 1] != 0.0:
            px = ax - l_f * c[i]
            py = ay - l_f * s[i]
            contacts[count, 0] = px + l_w * s[i]  # right wheel: P - l_w n, n = (-s, c)
            contacts[count, 1] = py - l_w * c[i]
            contacts[count + 1, 0] = px - l_w * s[i]
            contacts[count + 1, 1] = py + l_w * c[i]
            count += 2
    d = _signed_distance(cog_x, cog_y, contacts, count)
    return u, f, d, k


class TickKernels:
    """The kernels bound to one robot's geometry (what the controller and plant call per tick)."""

    def __init__(self, geom: ChainGeometry) -> None:
        self.geom = geom
        self._weights = np.ascontiguousarray(geom.mass_weights, dtype=np.float64)

    def warm_up(self) -> None:
        """Load both kernels now (numba's on-disk cache, ~10 ms each, or a compile) rather than in
        the first tick that calls them: a real-time loop cannot afford that tick."""
        n = self.geom.n
        q = np.zeros(n + 2)
        q[3:] = 0.3 * (-1.0) ** np.arange(n - 1)  # a bent posture: nonsingular in every mode
        mask = np.ones(n - 1)
        u, _, _, _ = self.controller_outputs(q, mask, np.zeros(3), np.zeros(n - 1), np.zeros((n, 2)))
        self.step_zoh(q, u, mask, 0.02)

    def step_zoh(self, q: FloatArray, u: FloatArray, mask: FloatArray, dt: float) -> FloatArray:
        out: FloatArray = step_zoh(q, u, mask, self.geom.link_length, self.geom.l_f, dt)
        return out

    def controller_outputs(self, q: FloatArray, mask: FloatArray, v: FloatArray, phi_r_dot: FloatArray,
                           points_d: FloatArray) -> tuple[FloatArray, FloatArray, float, float]:
        g = self.geom
        u, f, d, k = controller_outputs(q, mask, v, phi_r_dot, np.ascontiguousarray(points_d), self._weights,
                                        g.link_length, g.l_f, g.l_g, g.l_w)
        return u, f, float(d), float(k)
