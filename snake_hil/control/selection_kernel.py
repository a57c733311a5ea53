"""Compiled kernel of mode selection: every mode's prediction and conditions, one mode at a time.

:func:`predict_and_check` does, for each mode it is given, what
:func:`snake_hil.control.mode_selection.predict_modes` and the condition checks of
:func:`~snake_hil.control.mode_selection.select_mode` do for all modes at once: RK4 over the
horizon with the head on the solution of (5), the half-step states from the Hermite interpolant,
conditions (8) and (9) at every sample before the last one, (7) at t_k, and the cost at the end.
The arithmetic differs only in round-off:

- the joint input (3) solves ``(B_g B_g^T) z = A_g v - B_g phi_r_dot`` on the grounded rows only,
  with a Cholesky factorisation. ``B`` is never formed: its row r is ``b_rm = u_r . g_m`` for
  ``m <= r`` with ``u_r = (L S_r + l_f, -L c_{r+1}, -L s_{r+1})`` and ``g_m = (1, pc_m, ps_m)``
  (prefix sums of cos and sin of the headings, see ``model.constraints``), so
  ``(B B^T)_{rr'} = u_r^T H_{min(r, r')} u_{r'}`` with ``H_r = sum_{m<=r} g_m g_m^T``,
  ``(B y)_r = u_r . sum_{m<=r} g_m y_m`` and ``(B^T z)_m = g_m . sum_{r>=m} z_r u_r``: O(n) per
  row instead of O(n^2);
- the inside test of (8) sorts the directions from the CoG to the contacts by a pseudo-angle
  (monotone in the angle, no ``atan2``) and tests every angular gap with a cross product, with
  the same tolerance as :func:`snake_hil.model.support.inside_support_batch` (a gap must be
  less than pi - 1e-12).

A mode's work stops at its first failing check: (7), (8) and (9) at t_k for every mode, then (8)
and (9) sample by sample in time order, and at each prediction node but the last the physical
conditions that are on, cheapest first: the lifted-wheel slip, the link load and the friction use
(what ``physical_selection.loads_and_friction`` and ``mode_selection.lifted_wheel_slip`` compute
on a numpy prediction, here on the node states the kernel already has). A stopped mode is
inadmissible whatever the rest of its prediction, so stopping changes neither the admissible set
nor the choice; its cost is NaN and its condition flags say what failed up to there (see
``mode_selection``).

Compiled with numba on first use and cached on disk (``cache=True``: ``__pycache__`` beside this
file, or numba's user cache directory when that is not writable). ``nogil`` lets two threads
work on halves of the modes at once.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from snake_hil.model.geometry import FloatArray
from snake_hil.model.wheel_forces import ROLLING_SPEED_SCALE

#: sin(1e-12) ** 2: an angular gap must be below pi - 1e-12 (as in ``inside_support_batch``)
_SIN_GAP_TOLERANCE_SQ = 1e-24
#: regularisation of the wheel-load normal equations (as in ``min_elastic_wheel_load``)
_LOAD_REGULARISATION = 1e-12

_jit = njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _trig(theta_h: float, phi: FloatArray, c: FloatArray, s: FloatArray) -> None:
    """cos and sin of the headings theta_h, theta_h + phi_1, theta_h + phi_1 + phi_2, ..."""
    c[0] = math.cos(theta_h)
    s[0] = math.sin(theta_h)
    total = 0.0
    for i in range(phi.shape[0]):
        total += phi[i]
        theta = theta_h + total
        c[i + 1] = math.cos(theta)
        s[i + 1] = math.sin(theta)


@_jit
def _prefix(c: FloatArray, s: FloatArray, pc: FloatArray, ps: FloatArray) -> None:
    acc_c = 0.0
    acc_s = 0.0
    for i in range(c.shape[0]):
        acc_c += c[i]
        acc_s += s[i]
        pc[i] = acc_c
        ps[i] = acc_s


@_jit
def _rate(
    c: FloatArray, s: FloatArray, pc: FloatArray, ps: FloatArray, phi_now: FloatArray,
    phi_d: FloatArray, phi_d_dot: FloatArray, vel: FloatArray, k_r: float, length: float, l_f: float,
    rows: np.ndarray, count: int, low: FloatArray, rhs: FloatArray, ua: FloatArray, hu: FloatArray,
    inv: FloatArray, out: FloatArray,
) -> None:
    """Joint input u of eq. (3) with (6) for one mode (grounded ``rows[:count]``, count >= 1) into ``out``."""
    joints = phi_now.shape[0]
    v0, v1, v2 = vel[0], vel[1], vel[2]
    for m in range(joints):
        out[m] = phi_d_dot[m] - k_r * (phi_now[m] - phi_d[m])  # phi_r_dot, eq. (6)
    # prefix sums of g_m y_m and g_m g_m^T up to each grounded row, and its u_r, H_r u_r, residual
    q0 = q1 = q2 = 0.0
    h00 = h01 = h02 = h11 = h12 = h22 = 0.0
    a = 0
    for m in range(rows[count - 1] + 1):
        ym, pcm, psm = out[m], pc[m], ps[m]
        q0 += ym
        q1 += pcm * ym
        q2 += psm * ym
        h00 += 1.0
        h01 += pcm
        h02 += psm
        h11 += pcm * pcm
        h12 += pcm * psm
        h22 += psm * psm
        if rows[a] == m:
            ci, si = c[m + 1], s[m + 1]
            alpha = length * (ci * pc[m] + si * ps[m]) + l_f
            u0, u1, u2 = alpha, -length * ci, -length * si
            ua[a, 0] = u0
            ua[a, 1] = u1
            ua[a, 2] = u2
            hu[a, 0] = h00 * u0 + h01 * u1 + h02 * u2
            hu[a, 1] = h01 * u0 + h11 * u1 + h12 * u2
            hu[a, 2] = h02 * u0 + h12 * u1 + h22 * u2
            rhs[a] = (-si * v0 + ci * v1 - alpha * v2) - (u0 * q0 + u1 * q1 + u2 * q2)  # (A v - B y)_r
            a += 1
    # Cholesky of B_g B_g^T row by row (its entries formed on the fly) with the forward solve
    for i in range(count):
        u0, u1, u2 = ua[i, 0], ua[i, 1], ua[i, 2]
        for j in range(i):
            x = hu[j, 0] * u0 + hu[j, 1] * u1 + hu[j, 2] * u2
            for k in range(j):
                x -= low[i, k] * low[j, k]
            low[i, j] = x * inv[j]
        d = hu[i, 0] * u0 + hu[i, 1] * u1 + hu[i, 2] * u2
        y = rhs[i]
        for k in range(i):
            lik = low[i, k]
            d -= lik * lik
            y -= lik * rhs[k]
        r = 1.0 / math.sqrt(d)
        inv[i] = r
        rhs[i] = y * r
    for i in range(count - 1, -1, -1):
        x = rhs[i]
        for k in range(i + 1, count):
            x -= low[k, i] * rhs[k]
        rhs[i] = x * inv[i]
    # u = phi_r_dot + B_g^T z
    w0 = w1 = w2 = 0.0
    a = count - 1
    for m in range(joints - 1, -1, -1):
        if a >= 0 and rows[a] == m:
            z = rhs[a]
            w0 += z * ua[a, 0]
            w1 += z * ua[a, 1]
            w2 += z * ua[a, 2]
            a -= 1
        out[m] += w0 + pc[m] * w1 + ps[m] * w2


@_jit
def _rate_at(
    theta_h: float, phi: FloatArray, c: FloatArray, s: FloatArray, pc: FloatArray, ps: FloatArray,
    phi_d: FloatArray, phi_d_dot: FloatArray, vel: FloatArray, k_r: float, length: float, l_f: float,
    rows: np.ndarray, count: int, low: FloatArray, rhs: FloatArray, ua: FloatArray, hu: FloatArray,
    inv: FloatArray, out: FloatArray,
) -> None:
    """The headings' cos, sin and prefix sums at (theta_h, phi) into c, s, pc, ps, then :func:`_rate`."""
    _trig(theta_h, phi, c, s)
    _prefix(c, s, pc, ps)
    _rate(c, s, pc, ps, phi, phi_d, phi_d_dot, vel, k_r, length, l_f, rows, count, low, rhs, ua, hu, inv, out)


@_jit
def _pose_points(
    x: float, y: float, c: FloatArray, s: FloatArray, weights: FloatArray, length: float, l_f: float,
    l_g: float, l_w: float, cpx: FloatArray, cpy: FloatArray,
) -> tuple[float, float]:
    """Body CoG and the wheel contacts of links 2..n (link r + 2: 2 r right, 2 r + 1 left)."""
    ex = ey = 0.0
    gx = gy = 0.0
    for i in range(c.shape[0]):
        ax = x - length * ex  # anterior end of link i (0-based)
        ay = y - length * ey
        ci, si = c[i], s[i]
        gx += weights[i] * (ax - l_g * ci)
        gy += weights[i] * (ay - l_g * si)
        if i >= 1:
            px, py = ax - l_f * ci, ay - l_f * si
            sx, sy = -l_w * si, l_w * ci
            cpx[2 * i - 2] = px - sx
            cpy[2 * i - 2] = py - sy
            cpx[2 * i - 1] = px + sx
            cpy[2 * i - 1] = py + sy
        ex += ci
        ey += si
    return gx, gy


@_jit
def _a_rows(c: FloatArray, s: FloatArray, pc: FloatArray, ps: FloatArray, length: float, l_f: float,
            arow: FloatArray) -> None:
    for r in range(c.shape[0] - 1):
        ci, si = c[r + 1], s[r + 1]
        arow[r, 0] = -si
        arow[r, 1] = ci
        arow[r, 2] = -(length * (ci * pc[r] + si * ps[r]) + l_f)


@_jit
def _k_of(arow: FloatArray, rows: np.ndarray, count: int) -> float:
    """k = det(A_g^T A_g) over the grounded rows."""
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for a in range(count):
        r = rows[a]
        x, y, z = arow[r, 0], arow[r, 1], arow[r, 2]
        g00 += x * x
        g01 += x * y
        g02 += x * z
        g11 += y * y
        g12 += y * z
        g22 += z * z
    return g00 * (g11 * g22 - g12 * g12) - g01 * (g01 * g22 - g12 * g02) + g02 * (g01 * g12 - g11 * g02)


@_jit
def _pseudo_angle(x: float, y: float) -> float:
    """A value in [0, 4) increasing with the angle of (x, y) in [0, 2 pi); +1 per quarter turn."""
    if y >= 0.0:
        if x >= 0.0:
            return y / (x + y)
        return 1.0 - x / (y - x)
    if x < 0.0:
        return 2.0 - y / (-x - y)
    return 3.0 + x / (x - y)


@_jit
def _inside(gx: float, gy: float, cpx: FloatArray, cpy: FloatArray, rows: np.ndarray, count: int,
            dx: FloatArray, dy: FloatArray, key: FloatArray) -> bool:
    """The CoG strictly inside the hull of the contacts of ``rows[:count]``: no angular gap >= pi."""
    points = 2 * count
    if points == 0:
        return False
    for a in range(count):
        for side in range(2):
            p = 2 * rows[a] + side
            x, y = cpx[p] - gx, cpy[p] - gy
            if x == 0.0 and y == 0.0:
                x = 1.0  # atan2(0, 0) = 0, as the batched test takes it
            angle = _pseudo_angle(x, y)
            # insertion sort by pseudo-angle, carrying the direction
            j = 2 * a + side
            while j > 0 and key[j - 1] > angle:
                key[j] = key[j - 1]
                dx[j] = dx[j - 1]
                dy[j] = dy[j - 1]
                j -= 1
            key[j] = angle
            dx[j] = x
            dy[j] = y
    for j in range(points):
        nxt = j + 1 if j + 1 < points else 0
        gap = key[nxt] - key[j] if nxt != 0 else key[0] + 4.0 - key[j]
        if gap < 1.0:  # less than a quarter turn
            continue
        if gap >= 3.0:  # three quarter turns or more
            return False
        cross = dx[j] * dy[nxt] - dy[j] * dx[nxt]
        if cross <= 0.0:
            return False
        norms = (dx[j] * dx[j] + dy[j] * dy[j]) * (dx[nxt] * dx[nxt] + dy[nxt] * dy[nxt])
        if cross * cross <= _SIN_GAP_TOLERANCE_SQ * norms:
            return False
    return True


@_jit
def _solve_symmetric3(m00: float, m01: float, m02: float, m11: float, m12: float, m22: float, b0: float, b1: float,
                      b2: float) -> tuple[float, float, float]:
    """x of the symmetric 3 x 3 system M x = b, by cofactors."""
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


@_jit
def _load_plane(gx: float, gy: float, cpx: FloatArray, cpy: FloatArray, rows: np.ndarray,
                count: int) -> tuple[float, float, float]:
    """(a, b, c) of the affine wheel loads a + b x + c y of ``elastic_wheel_loads_batch`` (no wheel lifted)."""
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    for a in range(count):
        for side in range(2):
            p = 2 * rows[a] + side
            x, y = cpx[p], cpy[p]
            m00 += 1.0
            m01 += x
            m02 += y
            m11 += x * x
            m12 += x * y
            m22 += y * y
    m00 += _LOAD_REGULARISATION
    m11 += _LOAD_REGULARISATION
    m22 += _LOAD_REGULARISATION
    return _solve_symmetric3(m00, m01, m02, m11, m12, m22, 1.0, gx, gy)


@_jit
def _min_load(gx: float, gy: float, cpx: FloatArray, cpy: FloatArray, rows: np.ndarray, count: int) -> float:
    """Smallest wheel load share of ``min_elastic_wheel_load`` (affine loads, no wheel lifted)."""
    k0, k1, k2 = _load_plane(gx, gy, cpx, cpy, rows, count)
    least = math.inf
    for a in range(count):
        for side in range(2):
            p = 2 * rows[a] + side
            load = k0 + k1 * cpx[p] + k2 * cpy[p]
            least = min(least, load)
    return least


@_jit
def _node_forces(gx: float, gy: float, cpx: FloatArray, cpy: FloatArray, arow: FloatArray, c: FloatArray,
                 s: FloatArray, pc: FloatArray, ps: FloatArray, vel: FloatArray, u: FloatArray, length: float,
                 l_f: float, rows: np.ndarray, count: int, with_use: bool, rolling_resistance: float,
                 friction: float, link_load: FloatArray) -> tuple[float, float]:
    """(least load share of a grounded link, largest friction use) at one node: what
    ``physical_selection.loads_and_friction`` gives there (the use is 0 when ``with_use`` is False).

    Loads: ``elastic_wheel_loads_batch`` summed per link, negative taken as 0. Use: the least-norm
    lateral forces of ``model.wheel_forces.lateral_forces`` that balance the rolling resistance on
    w, over mu N. The lateral rows' Gram matrix is k's of (9), which this node has passed (k > c_s),
    so it is inverted by cofactors where the reference takes the pseudo-inverse."""
    k0, k1, k2 = _load_plane(gx, gy, cpx, cpy, rows, count)
    least = math.inf
    for a in range(count):
        p = 2 * rows[a]
        load = (k0 + k1 * cpx[p] + k2 * cpy[p]) + (k0 + k1 * cpx[p + 1] + k2 * cpy[p + 1])
        load = max(load, 0.0)
        link_load[a] = load
        least = min(least, load)
    if not with_use:
        return least, 0.0
    # forward speed of each grounded axle (``axle_velocities``) and the rolling resistance it meets
    # (``lateral_forces``): r0, r1, r2 = sum_g push_g F_g; the Gram matrix of the grounded a-rows
    v0, v1, rate = vel[0], vel[1], vel[2]
    ex = -rate * s[0]
    ey = rate * c[0]
    r0 = r1 = r2 = 0.0
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    a = 0
    for j in range(1, c.shape[0]):
        rate += u[j - 1]
        cj, sj = c[j], s[j]
        if a < count and rows[a] == j - 1:
            vx = v0 - length * ex + l_f * rate * sj
            vy = v1 - length * ey - l_f * rate * cj
            forward = cj * vx + sj * vy
            push = rolling_resistance * link_load[a] * (forward / max(abs(forward), ROLLING_SPEED_SCALE))
            r0 += push * cj
            r1 += push * sj
            r2 += push * (-length * (sj * pc[j - 1] - cj * ps[j - 1]))
            x, y, z = arow[j - 1, 0], arow[j - 1, 1], arow[j - 1, 2]
            g00 += x * x
            g01 += x * y
            g02 += x * z
            g11 += y * y
            g12 += y * z
            g22 += z * z
            a += 1
        ex += -rate * sj
        ey += rate * cj
    x0, x1, x2 = _solve_symmetric3(g00, g01, g02, g11, g12, g22, r0, r1, r2)
    use = 0.0
    for a in range(count):
        r = rows[a]
        need = abs(arow[r, 0] * x0 + arow[r, 1] * x1 + arow[r, 2] * x2)
        if need > 0.0:
            cone = friction * link_load[a]
            use = max(use, need / cone if cone > 0.0 else math.inf)
    return least, use


@_jit
def _lifted_slip(c: FloatArray, s: FloatArray, pc: FloatArray, ps: FloatArray, vel: FloatArray, u: FloatArray,
                 length: float, l_f: float, grounded: np.ndarray) -> float:
    """max |a_r v - b_r u| over the lifted rows r (``grounded[r]`` False): the sideways speed their
    wheels would need on the floor (``(B u)_r = u_r . sum_{m<=r} g_m u_m``, as in :func:`_rate`)."""
    q0 = q1 = q2 = 0.0
    worst = 0.0
    for r in range(u.shape[0]):
        um = u[r]
        q0 += um
        q1 += pc[r] * um
        q2 += ps[r] * um
        if not grounded[r]:
            ci, si = c[r + 1], s[r + 1]
            alpha = length * (ci * pc[r] + si * ps[r]) + l_f
            bu = alpha * q0 - length * ci * q1 - length * si * q2
            av = -si * vel[0] + ci * vel[1] - alpha * vel[2]
            worst = max(worst, abs(av - bu))
    return worst


@_jit
def predict_and_check(
    todo: np.ndarray, grounded: np.ndarray, counts: np.ndarray, previous: np.ndarray, w_now: FloatArray,
    phi0: FloatArray, head: FloatArray, vel: FloatArray, phi_d: FloatArray, phi_d_dot: FloatArray,
    points_end: FloatArray, weights: FloatArray, length: float, l_f: float, l_g: float, l_w: float,
    k_r: float, c_s: float, h: float, use_load: bool, min_load: float, use_slip: bool, max_slip: float,
    use_link_load: bool, min_link_load: float, use_friction: bool, max_friction_use: float, with_use: bool,
    rolling_resistance: float, friction: float,
    cost: FloatArray, ok7: np.ndarray, ok8: np.ndarray, ok9: np.ndarray, min_k: FloatArray, ok_slip: np.ndarray,
    ok_link_load: np.ndarray, ok_friction: np.ndarray, most_use: FloatArray,
) -> None:
    """Predict and check the modes ``todo`` (row indices), writing their entries of the outputs.

    ``grounded`` (M, n - 1) lists each mode's grounded rows (link r + 2) ascending, ``counts`` (M,)
    how many; ``previous`` (n - 1,) the rows grounded before the switch. ``head``, ``vel``,
    ``phi_d``, ``phi_d_dot`` are the head pose on (5), its commanded velocity and the reference at
    the S = 2 N + 1 samples; ``points_end`` the desired tracked points at the last one.

    The physical conditions on the nodes but the last, after (8), (9) and the lifted slip there:
    the link load (``use_link_load``) and the friction use (``use_friction``; ``with_use`` computes
    the use for the cost term too). ``most_use`` is the largest use over the nodes of a mode
    predicted to the end (a lower bound for one the friction condition stopped), NaN otherwise.
    """
    # private copies: views of arrays shared between threads would bump the shared reference
    # counts atomically at every call below, and the threads would contend for that cache line
    head, vel, phi_d, phi_d_dot = head.copy(), vel.copy(), phi_d.copy(), phi_d_dot.copy()
    weights, points_end, previous = weights.copy(), points_end.copy(), previous.copy()
    n = weights.shape[0]
    joints = n - 1
    samples = head.shape[0]
    rows = np.empty(joints, dtype=np.int64)
    is_grounded = np.zeros(joints, dtype=np.bool_)
    steps = (samples - 1) // 2
    c = np.empty(n)
    s = np.empty(n)
    pc = np.empty(n)
    ps = np.empty(n)
    cn = np.empty(n)
    sn = np.empty(n)
    pcn = np.empty(n)
    psn = np.empty(n)
    cpx = np.empty(2 * joints)
    cpy = np.empty(2 * joints)
    dx = np.empty(2 * joints)
    dy = np.empty(2 * joints)
    key = np.empty(2 * joints)
    arow = np.empty((joints, 3))
    low = np.empty((joints, joints))
    inv = np.empty(joints)
    rhs = np.empty(joints)
    ua = np.empty((joints, 3))
    hu = np.empty((joints, 3))
    common = np.empty(joints, dtype=np.int64)
    phi_node = np.empty(joints)
    phi_next = np.empty(joints)
    stage = np.empty(joints)
    k1 = np.empty(joints)
    k2 = np.empty(joints)
    k3 = np.empty(joints)
    k4 = np.empty(joints)
    kn = np.empty(joints)
    link_load = np.empty(joints)
    need_forces = use_link_load or with_use
    # the pose at t_k as measured, for (7), and as the first sample, for (8), (9) at t_k and the first slope
    now_px = np.empty(2 * joints)
    now_py = np.empty(2 * joints)
    _trig(w_now[2], phi0, c, s)
    now_gx, now_gy = _pose_points(w_now[0], w_now[1], c, s, weights, length, l_f, l_g, l_w, now_px, now_py)
    c0 = np.empty(n)
    s0 = np.empty(n)
    pc0 = np.empty(n)
    ps0 = np.empty(n)
    first_px = np.empty(2 * joints)
    first_py = np.empty(2 * joints)
    first_arow = np.empty((joints, 3))
    _trig(head[0, 2], phi0, c0, s0)
    _prefix(c0, s0, pc0, ps0)
    first_gx, first_gy = _pose_points(head[0, 0], head[0, 1], c0, s0, weights, length, l_f, l_g, l_w,
                                      first_px, first_py)
    _a_rows(c0, s0, pc0, ps0, length, l_f, first_arow)
    half_h = 0.5 * h
    sixth_h = h / 6.0
    eighth_h = h / 8.0

    for index in range(todo.shape[0]):
        mode = todo[index]
        count = counts[mode]
        is_grounded[:] = False
        for a in range(count):
            rows[a] = grounded[mode, a]
            is_grounded[rows[a]] = True
        shared = 0
        for a in range(count):
            if previous[rows[a]]:
                common[shared] = rows[a]
                shared += 1
        cond7 = _inside(now_gx, now_gy, now_px, now_py, common, shared, dx, dy, key)
        cond8 = _inside(first_gx, first_gy, first_px, first_py, rows, count, dx, dy, key)
        if cond8 and use_load:
            cond8 = _min_load(first_gx, first_gy, first_px, first_py, rows, count) >= min_load
        k_min = _k_of(first_arow, rows, count)
        cond9 = k_min > c_s
        ok7[mode] = cond7
        ok_slip[mode] = True
        ok_link_load[mode] = True
        ok_friction[mode] = True
        most_use[mode] = math.nan
        cost[mode] = math.nan
        use = 0.0
        if not (cond7 and cond8 and cond9):
            ok8[mode] = cond8
            ok9[mode] = cond9
            min_k[mode] = k_min
            continue

        for m in range(joints):
            phi_node[m] = phi0[m]
        _rate(c0, s0, pc0, ps0, phi_node, phi_d[0], phi_d_dot[0], vel[0], k_r, length, l_f, rows, count,
              low, rhs, ua, hu, inv, k1)
        alive = True
        if use_slip and not _lifted_slip(c0, s0, pc0, ps0, vel[0], k1, length, l_f, is_grounded) < max_slip:
            ok_slip[mode] = False
            alive = False
        if alive and need_forces:
            least, node_use = _node_forces(first_gx, first_gy, first_px, first_py, first_arow, c0, s0, pc0, ps0,
                                           vel[0], k1, length, l_f, rows, count, with_use, rolling_resistance,
                                           friction, link_load)
            use = node_use
            if use_link_load and not least >= min_link_load:
                ok_link_load[mode] = False
                alive = False
            elif use_friction and not node_use <= max_friction_use:
                ok_friction[mode] = False
                most_use[mode] = use
                alive = False
        steps_done = steps if alive else 0
        for j in range(steps_done):
            mid, nxt = 2 * j + 1, 2 * j + 2
            for m in range(joints):
                stage[m] = phi_node[m] + half_h * k1[m]
            _rate_at(head[mid, 2], stage, c, s, pc, ps, phi_d[mid], phi_d_dot[mid], vel[mid], k_r, length, l_f,
                     rows, count, low, rhs, ua, hu, inv, k2)
            for m in range(joints):
                stage[m] = phi_node[m] + half_h * k2[m]
            _rate_at(head[mid, 2], stage, c, s, pc, ps, phi_d[mid], phi_d_dot[mid], vel[mid], k_r, length, l_f,
                     rows, count, low, rhs, ua, hu, inv, k3)
            for m in range(joints):
                stage[m] = phi_node[m] + h * k3[m]
            _rate_at(head[nxt, 2], stage, c, s, pc, ps, phi_d[nxt], phi_d_dot[nxt], vel[nxt], k_r, length, l_f,
                     rows, count, low, rhs, ua, hu, inv, k4)
            for m in range(joints):
                phi_next[m] = phi_node[m] + sixth_h * (k1[m] + 2 * k2[m] + 2 * k3[m] + k4[m])
            _rate_at(head[nxt, 2], phi_next, cn, sn, pcn, psn, phi_d[nxt], phi_d_dot[nxt], vel[nxt], k_r, length,
                     l_f, rows, count, low, rhs, ua, hu, inv, kn)
            # the half step from the cubic Hermite interpolant, then the next node (not the last one)
            for m in range(joints):
                stage[m] = 0.5 * (phi_node[m] + phi_next[m]) + eighth_h * (k1[m] - kn[m])
            _trig(head[mid, 2], stage, c, s)
            _prefix(c, s, pc, ps)
            for sample in range(2):
                if sample == 0:
                    gx, gy = _pose_points(head[mid, 0], head[mid, 1], c, s, weights, length, l_f, l_g, l_w,
                                          cpx, cpy)
                    _a_rows(c, s, pc, ps, length, l_f, arow)
                elif j + 1 < steps:
                    gx, gy = _pose_points(head[nxt, 0], head[nxt, 1], cn, sn, weights, length, l_f, l_g, l_w,
                                          cpx, cpy)
                    _a_rows(cn, sn, pcn, psn, length, l_f, arow)
                else:
                    break
                inside = _inside(gx, gy, cpx, cpy, rows, count, dx, dy, key)
                if inside and use_load:
                    inside = _min_load(gx, gy, cpx, cpy, rows, count) >= min_load
                k_now = _k_of(arow, rows, count)
                k_min = min(k_min, k_now)
                cond8 = cond8 and inside
                cond9 = cond9 and k_now > c_s
                if not (inside and k_now > c_s):
                    alive = False
                    break
            if not alive:
                break
            if use_slip and j + 1 < steps and not _lifted_slip(cn, sn, pcn, psn, vel[nxt], kn, length, l_f,
                                                              is_grounded) < max_slip:
                ok_slip[mode] = False
                alive = False
                break
            if need_forces and j + 1 < steps:  # gx, gy, cpx, cpy and arow are this node's (sample 1 above)
                least, node_use = _node_forces(gx, gy, cpx, cpy, arow, cn, sn, pcn, psn, vel[nxt], kn, length,
                                               l_f, rows, count, with_use, rolling_resistance, friction, link_load)
                use = max(use, node_use)
                if use_link_load and not least >= min_link_load:
                    ok_link_load[mode] = False
                    alive = False
                    break
                if use_friction and not node_use <= max_friction_use:
                    ok_friction[mode] = False
                    most_use[mode] = use
                    alive = False
                    break
            for m in range(joints):
                phi_node[m] = phi_next[m]
                k1[m] = kn[m]
        ok8[mode] = cond8
        ok9[mode] = cond9
        min_k[mode] = k_min
        if alive:
            if with_use:
                most_use[mode] = use
            # V = |f| at the end of the horizon, from the last node's headings
            ex = ey = 0.0
            total = 0.0
            x, y = head[samples - 1, 0], head[samples - 1, 1]
            for i in range(n):
                ex_i = x - length * ex - points_end[i, 0]
                ey_i = y - length * ey - points_end[i, 1]
                total += ex_i * ex_i + ey_i * ey_i
                ex += cn[i]
                ey += sn[i]
            cost[mode] = math.sqrt(total)


def compile_kernels() -> None:
    """Compile (or load from the on-disk cache) the kernel now, e.g. before a run's first decision.

    A call on no modes: it costs a few seconds the first time on a machine, well under a second
    from the cache, and nothing once loaded in this process.
    """
    if predict_and_check.signatures:
        return
    n = 4
    samples = 3
    empty = np.empty(0, dtype=np.int64)
    vec = np.zeros(n - 1)
    table = np.zeros((samples, n - 1))
    flags = np.zeros(0, dtype=np.bool_)
    predict_and_check(
        empty, np.zeros((0, n - 1), dtype=np.int64), empty, np.zeros(n - 1, dtype=np.bool_), np.zeros(3), vec,
        np.zeros((samples, 3)), np.zeros((samples, 3)), table, table, np.zeros((n, 2)), np.full(n, 1.0 / n),
        0.176, 0.088, 0.088, 0.043, 1.0, 1e-3, 0.4, False, 0.0, False, 0.0, False, 0.0, False, 0.0, False, 0.02,
        1.0, np.zeros(0), flags, flags, flags, np.zeros(0), flags, flags, flags, np.zeros(0),
    )
