"""Compiled lift condition of the physical selection: the same test as ``physical_selection.lift_ok``.

:func:`lift_check` computes, for one mode at the posture of t_k, what the numpy reference does
with ``control.pitch`` and ``model.lift``: the pitch set-points (Table I, or the geometric
pattern's bounded least squares), the least clearance of a lifted wheel above the grounded
wheels' plane less one standard deviation of the hinge errors, and the static holding torques of
the cantilevered ends. The arithmetic differs only in round-off: the geometric pattern's bounded
least squares is solved by an active-set method (free variables by LAPACK least squares, a bound
freed when its multiplier has the wrong sign) where the reference calls scipy's BVLS, and both
reach the problem's one minimiser (its matrix has full column rank for every mode with two or
more grounded links). If the active set does not settle within its iteration budget, the
result says so and the caller uses the reference.

Compiled with numba on first use and cached on disk, as ``selection_kernel``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from snake_hil.control.pitch import _HINGE_BOUND, _LIFT_WEIGHT, _TABLE1_PULL
from snake_hil.model.geometry import FloatArray
from snake_hil.model.lift import GRAVITY

_jit = njit(cache=True, nogil=True, error_model="numpy")

#: a bound's multiplier must be at least this far on the wrong side (relative) to free it
_MULTIPLIER_TOLERANCE = 1e-12


@_jit
def _table1(grounded: np.ndarray, epsilon: float, psi: FloatArray) -> None:
    """Table I set-points of links 2..n for the grounded flags of links 2..n (``control.pitch``)."""
    joints = grounded.shape[0]
    for r in range(joints):
        lifted_neighbours = 0
        if r == 0 or not grounded[r - 1]:  # link r + 1 (the head counts as lifted)
            lifted_neighbours += 1
        if r == joints - 1 or not grounded[r + 1]:  # link r + 3 (none behind the tail)
            lifted_neighbours += 1
        psi[r] = epsilon * lifted_neighbours if grounded[r] else -epsilon * (2 - lifted_neighbours)


@_jit
def _bounded_least_squares(a: FloatArray, b: FloatArray, lower: FloatArray, upper: FloatArray,
                           x: FloatArray) -> bool:
    """min |a x - b| subject to lower <= x <= upper, from the feasible ``x`` given; False if the
    active set did not settle (``x`` is then not the minimiser)."""
    variables = a.shape[1]
    state = np.zeros(variables, dtype=np.int64)  # 0 free, -1 at its lower bound, +1 at its upper
    for i in range(variables):
        if x[i] <= lower[i]:
            x[i] = lower[i]
            state[i] = -1
        elif x[i] >= upper[i]:
            x[i] = upper[i]
            state[i] = 1
    scale = 0.0
    for i in range(b.shape[0]):
        scale = max(scale, abs(b[i]))
    for _ in range(8 * variables + 8):
        free = np.flatnonzero(state == 0)
        if free.shape[0] > 0:
            rhs = b.copy()
            for i in range(variables):
                if state[i] != 0:
                    rhs -= a[:, i] * x[i]
            z = np.linalg.lstsq(np.ascontiguousarray(a[:, free]), rhs)[0]
            # the longest step from x towards z that stays inside the bounds
            step = 1.0
            blocking = -1
            for j in range(free.shape[0]):
                i = free[j]
                if z[j] < lower[i]:
                    t = (lower[i] - x[i]) / (z[j] - x[i])
                elif z[j] > upper[i]:
                    t = (upper[i] - x[i]) / (z[j] - x[i])
                else:
                    continue
                if t < step:
                    step = t
                    blocking = i
            for j in range(free.shape[0]):
                i = free[j]
                x[i] += step * (z[j] - x[i])
            if blocking >= 0:
                for j in range(free.shape[0]):  # every variable the step took to its bound
                    i = free[j]
                    if x[i] <= lower[i] or (i == blocking and z[j] < lower[i]):
                        x[i] = lower[i]
                        state[i] = -1
                    elif x[i] >= upper[i] or (i == blocking and z[j] > upper[i]):
                        x[i] = upper[i]
                        state[i] = 1
                continue
        # x minimises over the free variables: free the bound whose multiplier is on the wrong side
        residual = a @ x - b
        gradient = a.T @ residual
        worst = _MULTIPLIER_TOLERANCE * max(scale, 1e-300) * max(1.0, math.sqrt((a * a).sum()))
        release = -1
        for i in range(variables):
            wrong = -gradient[i] if state[i] == -1 else gradient[i] if state[i] == 1 else 0.0
            if wrong > worst:
                worst = wrong
                release = i
        if release < 0:
            return True
        state[release] = 0
    return False


@_jit
def lift_check(x: float, y: float, c: FloatArray, s: FloatArray, grounded: np.ndarray, length: float, l_f: float,
               l_g: float, l_w: float, epsilon: float, geometric: bool, tolerance: float,
               link_mass: float) -> tuple[float, float, bool]:
    """(least lifted-wheel clearance [m], largest holding torque [N m], solved) of one mode at the
    head position (x, y) with the headings' cos ``c`` and sin ``s`` (n,); ``grounded`` flags links 2..n.

    The clearance is +inf when the mode lifts nothing (0 when it lifts something but the chain has
    no hinge that moves wheels, n < 4). ``solved`` is False when the geometric pattern's active set
    did not settle: the caller then decides with the numpy reference."""
    n = c.shape[0]
    joints = n - 1
    wheels = 2 * joints
    # the pose: anterior ends, axles, CoGs and the wheel contacts (link 2 right, link 2 left, ...)
    axle_x = np.empty(n)
    axle_y = np.empty(n)
    cog_x = np.empty(n)
    cog_y = np.empty(n)
    wx = np.empty(wheels)
    wy = np.empty(wheels)
    ex = ey = 0.0
    for i in range(n):
        ax, ay = x - length * ex, y - length * ey
        axle_x[i], axle_y[i] = ax - l_f * c[i], ay - l_f * s[i]
        cog_x[i], cog_y[i] = ax - l_g * c[i], ay - l_g * s[i]
        if i >= 1:
            sx, sy = -l_w * s[i], l_w * c[i]
            wx[2 * i - 2], wy[2 * i - 2] = axle_x[i] - sx, axle_y[i] - sy
            wx[2 * i - 1], wy[2 * i - 1] = axle_x[i] + sx, axle_y[i] + sy
        ex += c[i]
        ey += s[i]
    lifted = np.empty(wheels, dtype=np.bool_)
    first = last = -1
    for r in range(joints):
        lifted[2 * r] = lifted[2 * r + 1] = not grounded[r]
        if grounded[r]:
            last = r + 2
            if first < 0:
                first = r + 2
    if first < 0:
        return -math.inf, math.inf, True
    # holding torques (``model.lift.holding_torques``): the links in front of the first grounded
    # link about its axle, and the links behind the last one about its axle
    weight = link_mass * GRAVITY
    front = 0.0
    for i in range(first - 1):
        front += abs((cog_x[i] - axle_x[first - 1]) * c[first - 1] + (cog_y[i] - axle_y[first - 1]) * s[first - 1])
    tail = 0.0
    for i in range(last, n):
        tail += abs((cog_x[i] - axle_x[last - 1]) * c[last - 1] + (cog_y[i] - axle_y[last - 1]) * s[last - 1])
    torque = max(weight * front, weight * tail)
    lifted_count = 0
    for w in range(wheels):
        lifted_count += lifted[w]
    if lifted_count == 0:
        return math.inf, torque, True
    hinges = max(n - 3, 0)
    if hinges == 0:
        return 0.0, torque, True
    # wheel heights per radian of each hinge (``model.lift.hinge_heights``): hinge k = col + 3
    heights = np.zeros((wheels, hinges))
    for col in range(hinges):
        k = col + 3
        for w in range(wheels):
            if w // 2 + 2 > k:
                heights[w, col] = -((wx[w] - axle_x[k - 1]) * c[k - 1] + (wy[w] - axle_y[k - 1]) * s[k - 1])
    psi = np.empty(joints)
    _table1(grounded, epsilon, psi)
    solved = True
    if geometric:  # ``control.pitch.geometric_setpoints``
        unknowns = hinges + 3
        slack = lifted_count
        system = np.zeros((wheels + hinges, unknowns + slack))
        target = np.zeros(wheels + hinges)
        lift = length * epsilon
        column = 0
        for w in range(wheels):
            factor = _LIFT_WEIGHT if lifted[w] else 1.0
            for col in range(hinges):
                system[w, col] = factor * heights[w, col]
            system[w, hinges] = -factor
            system[w, hinges + 1] = -factor * wx[w]
            system[w, hinges + 2] = -factor * wy[w]
            if lifted[w]:
                system[w, unknowns + column] = -_LIFT_WEIGHT
                target[w] = _LIFT_WEIGHT * lift
                column += 1
        for col in range(hinges):
            system[wheels + col, col] = _TABLE1_PULL
            target[wheels + col] = _TABLE1_PULL * psi[col + 1]
        bound = _HINGE_BOUND * epsilon
        lower = np.empty(unknowns + slack)
        upper = np.empty(unknowns + slack)
        start = np.zeros(unknowns + slack)
        for i in range(unknowns + slack):
            if i < hinges:
                lower[i], upper[i] = -bound, bound
                start[i] = min(max(psi[i + 1], -bound), bound)
            elif i < unknowns:
                lower[i], upper[i] = -math.inf, math.inf
            else:
                lower[i], upper[i] = 0.0, math.inf
        solved = _bounded_least_squares(system, target, lower, upper, start)
        for col in range(hinges):
            psi[col + 1] = start[col]
    # the lowest lifted wheel above the plane fitted to the grounded wheels (``lift_clearance``)
    grounded_count = wheels - lifted_count
    plane = np.empty((grounded_count, 3))
    grounded_heights = np.empty((grounded_count, hinges))
    g = 0
    for w in range(wheels):
        if not lifted[w]:
            plane[g, 0], plane[g, 1], plane[g, 2] = 1.0, wx[w], wy[w]
            grounded_heights[g] = heights[w]
            g += 1
    fit = np.linalg.pinv(plane) @ grounded_heights  # (3, hinges)
    least = math.inf
    for w in range(wheels):
        if lifted[w]:
            height = 0.0
            norm = 0.0
            for col in range(hinges):
                relative = heights[w, col] - (fit[0, col] + wx[w] * fit[1, col] + wy[w] * fit[2, col])
                height += relative * psi[col + 1]
                norm += relative * relative
            least = min(least, height - tolerance * math.sqrt(norm))
    return least, torque, solved


def compile_lift_kernel() -> None:
    """Compile (or load from the on-disk cache) :func:`lift_check` now."""
    if lift_check.signatures:
        return
    n = 5
    theta = np.linspace(0.0, 0.2, n)
    grounded = np.array([True, False, True, True])
    lift_check(0.0, 0.0, np.cos(theta), np.sin(theta), grounded, 0.176, 0.088, 0.088, 0.043, 0.0157, True, 0.005,
               0.35)
