"""Pitch set-points of Table I and the PI law (16) that lift the wheels of a mode's lifted links.

Pitch joint i sits at the wheel axle of link i (i = 2..n). Table I gives psi_id from the state
(grounded or lifting) of link i and of its neighbours i - 1 and i + 1::

    link i    i-1 / i+1 grounded   one lifting   both lifting
    grounded          0                eps           2 eps
    lifting        -2 eps             -eps             0

The head (link 1) has no wheels and counts as lifting; so does the missing link n + 1 behind
the tail. Seen from the side the chain bends at the axles: a lifted link between grounded
neighbours is a peak of -2 eps with the neighbours bent by +eps, raising its axle by about
L sin(eps) (2.8 mm for eps = pi/200).

In a curved posture the pitch axes are not parallel, so Table I's side-view pattern also rolls
the links behind a bent axle (by about eps sin(theta_j - theta_k)) and leaves grounded wheels up
to ~1 mm off a common plane. :func:`geometric_setpoints` corrects for this to first order: hinge
k at P_k raises a point p behind it by ``-psi_k (p - P_k) . e_k``, and the pitch angles of links
3..n-1 are chosen in least squares so that every grounded wheel lies on one plane (the floor the
body settles on) and every lifted wheel at least ``L eps`` above it -- Table I on a straight
chain. psi of link 2 (head attitude) and of link n (tail stub) carry no wheels and keep Table I.

PI law (16): psi_dot_i = -K_P (psi_i - psi_id) - K_I integral (psi_i - psi_id) dt, with the
paper's K_P = 4, K_I = 0.1. Time steps are passed in.
"""

from __future__ import annotations

import numpy as np

from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray
from snake_hil.model.lift import hinge_heights
from snake_hil.scenario.sections import PAPER_EPSILON, PitchConfig


def table1_setpoints(n: int, grounded: tuple[int, ...], epsilon: float = PAPER_EPSILON) -> FloatArray:
    """psi_d for the pitch joints of links 2..n (shape (n - 1,)) for the grounded set of a mode."""
    ground = set(grounded)
    out = np.empty(n - 1)
    for link in range(2, n + 1):
        lifted_neighbours = sum(1 for other in (link - 1, link + 1) if other not in ground)
        if link in ground:
            out[link - 2] = epsilon * lifted_neighbours
        else:
            out[link - 2] = -epsilon * (2 - lifted_neighbours)
    return out


def geometric_setpoints(
    geom: ChainGeometry, q: FloatArray, grounded: tuple[int, ...], epsilon: float = PAPER_EPSILON
) -> tuple[FloatArray, float]:
    """3-D corrected set-points for posture ``q``; returns (psi_d, worst grounded-wheel height [m]).

    Least squares on the first-order wheel heights: grounded wheels on the floor plane, lifted
    wheels at least ``L eps`` above it (an inequality, through non-negative slack, so that the
    freedom it leaves reduces the grounded wheels' scatter).
    """
    from scipy.optimize import lsq_linear

    n = geom.n
    psi = table1_setpoints(n, grounded, epsilon)
    hinges = list(range(3, n))  # links whose pitch moves wheels behind it relative to each other
    if not hinges:
        return psi, 0.0
    pose = ChainPose(geom, q)
    wheels = pose.contacts.reshape(-1, 2)  # (2 (n - 1), 2): link 2 right, link 2 left, ...
    per_hinge, wheel_link = hinge_heights(geom, pose)
    heights = np.zeros((len(wheels), len(hinges) + 3))  # wheel height above the plane = heights @ x
    heights[:, : len(hinges)] = per_hinge
    heights[:, len(hinges):] = -np.column_stack([np.ones(len(wheels)), wheels])  # floor plane a + b x + c y
    lifted = ~np.isin(wheel_link, grounded)
    lift = geom.link_length * epsilon  # first order, as the heights
    unknowns, slack = heights.shape[1], int(lifted.sum())
    hinge_count = len(hinges)
    system = np.zeros((len(wheels) + hinge_count, unknowns + slack))
    target = np.zeros(len(wheels) + hinge_count)
    system[: len(wheels)][~lifted, :unknowns] = heights[~lifted]
    lifted_rows = np.flatnonzero(lifted)
    system[lifted_rows, :unknowns] = _LIFT_WEIGHT * heights[lifted]
    system[lifted_rows, unknowns + np.arange(slack)] = -_LIFT_WEIGHT  # height - slack = lift, slack >= 0
    target[lifted_rows] = _LIFT_WEIGHT * lift
    # stay near Table I: a small price per radian of deviation, and the angles bounded
    regular = len(wheels) + np.arange(hinge_count)
    system[regular, np.arange(hinge_count)] = _TABLE1_PULL
    target[regular] = _TABLE1_PULL * psi[1 : n - 2]
    bound = _HINGE_BOUND * epsilon
    lower = np.concatenate([np.full(hinge_count, -bound), np.full(3, -np.inf), np.zeros(slack)])
    upper = np.concatenate([np.full(hinge_count, bound), np.full(3 + slack, np.inf)])
    solution = lsq_linear(system, target, bounds=(lower, upper), method="bvls").x
    psi[1 : n - 2] = solution[: len(hinges)]
    residual = heights[~lifted] @ solution[:unknowns]
    return psi, float(np.abs(residual).max()) if residual.size else 0.0


#: how much more a lifted wheel's clearance counts than a grounded wheel's height error
_LIFT_WEIGHT = 30.0
#: metres of height error that one radian of deviation from Table I is worth
_TABLE1_PULL = 0.01
#: hinge angles stay within this many epsilon
_HINGE_BOUND = 4.0


#: set-point patterns a run can choose
class PitchController:
    """PI law (16) on the pitch joints; keeps the integral of the error between calls."""

    def __init__(self, n: int, config: PitchConfig | None = None) -> None:
        self.n = n
        self.config = config or PitchConfig()
        self._integral = np.zeros(n - 1)

    def setpoints(self, geom: ChainGeometry, q: FloatArray, grounded: tuple[int, ...]) -> FloatArray:
        """psi_d for a mode's grounded set in posture ``q`` with the configured pattern."""
        if self.config.pattern == "geometric":
            return geometric_setpoints(geom, q, grounded, self.config.epsilon)[0]
        return table1_setpoints(self.n, grounded, self.config.epsilon)

    def step(self, dt: float, psi: FloatArray, psi_d: FloatArray) -> FloatArray:
        """Pitch joint velocity command for measured ``psi`` and set-points ``psi_d``."""
        error = np.asarray(psi, dtype=float) - psi_d
        self._integral += error * dt
        out: FloatArray = -self.config.k_p * error - self.config.k_i * self._integral
        return out

    def reset(self) -> None:
        self._integral[:] = 0.0


class PitchSchedule:
    """The pitch set-points in force during a run.

    Recomputed when the mode changes and, with the geometric pattern (which depends on the
    posture), every ``[pitch] refresh_period``; Table I depends on the mode alone. The same
    schedule serves every run mode, so the refresh period means the same in direct, lockstep,
    real-time and robot runs.
    """

    def __init__(self, controller: PitchController, geom: ChainGeometry) -> None:
        self.controller = controller
        self.geom = geom
        self.grounded: tuple[int, ...] | None = None
        self.psi_d = np.zeros(geom.n - 1)
        self._next_refresh = 0.0
        #: how often the set-points were computed (diagnostics)
        self.updates = 0

    def start(self, grounded: tuple[int, ...], psi_d: FloatArray) -> None:
        """The set-points the robot was placed with (a geometric pattern still refreshes at t = 0)."""
        self.grounded = grounded
        self.psi_d = np.asarray(psi_d, dtype=float)

    def update(self, t: float, q: FloatArray, grounded: tuple[int, ...]) -> FloatArray:
        """psi_d at time ``t`` for posture ``q`` in the mode that grounds ``grounded``."""
        switched = grounded != self.grounded
        stale = self.controller.config.pattern == "geometric" and t >= self._next_refresh - 1e-9
        if switched or stale:
            self.psi_d = self.controller.setpoints(self.geom, q, grounded)
            self.grounded = grounded
            self._next_refresh = t + self.controller.config.refresh_period
            self.updates += 1
        return self.psi_d
