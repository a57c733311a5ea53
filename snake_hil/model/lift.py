"""Whether pitch set-points lift a mode's lifted links: wheel heights and holding torques.

First-order side-view geometry (as in ``control.pitch.geometric_setpoints``): the pitch of hinge k
(links 3..n-1, at axle P_k) raises a wheel p behind it by ``-psi_k (p - P_k) . e_k``. The body
settles on the plane that fits the grounded wheels best, so what lifts a wheel is its height
above that plane. :func:`lift_clearance` is the lowest lifted wheel's height when every hinge
misses its set-point by an independent error of RMS ``tolerance`` (the pitch servos do: the PI law
(16) through Goal Velocity's 0.229 rpm resolution leaves a dead band of about 0.003 rad at
K_P = 4, and the n = 8 runs hold their pitch joints 0.1-0.4 epsilon off): the wheel's nominal
height less one standard deviation of the height those errors give it. (The worst case, every
hinge off the wrong way at once, grows with the hinge count and at n = 12 leaves almost no mode
that lifts: 2 % of them at 0.005 rad, against 88 % here.)

:func:`holding_torques` is the static torque at the pitch joints that carry the cantilevered ends
of the chain: the links in front of the first grounded link and behind the last one, as point
masses at their centres of gravity. Does not model: lifted spans between grounded links (carried
from both sides), the masses of the grounded links' own halves, tyre compression, dynamics.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray

GRAVITY = 9.81  # m/s^2


def hinge_heights(geom: ChainGeometry, pose: ChainPose) -> tuple[FloatArray, NDArray[np.int_]]:
    """Height of every wheel per radian of each hinge's pitch, (2 (n - 1), n - 3), and each wheel's
    link (2 (n - 1),); wheels ordered link 2 right, link 2 left, link 3 right, ..."""
    n = geom.n
    wheels = pose.contacts.reshape(-1, 2)
    wheel_link = np.repeat(np.arange(2, n + 1), 2)
    heights = np.zeros((len(wheels), max(n - 3, 0)))
    for col, k in enumerate(range(3, n)):
        behind = wheel_link > k
        heights[behind, col] = -((wheels[behind] - pose.axles[k - 1]) @ pose.e[k - 1])
    return heights, wheel_link


def lift_clearance(geom: ChainGeometry, q: FloatArray, grounded: tuple[int, ...], psi: FloatArray,
                   tolerance: float) -> float:
    """Least height [m] of a lifted wheel above the plane of the grounded wheels under pitch angles
    ``psi`` (links 2..n, (n - 1,)), less one standard deviation of its height when every hinge is off
    by an independent error of RMS ``tolerance`` [rad].

    +inf when the mode lifts nothing; the plane is the least-squares fit through the grounded
    wheels (fewer than three non-collinear wheels: the least-norm fit).
    """
    pose = ChainPose(geom, np.asarray(q, dtype=float))
    heights, wheel_link = hinge_heights(geom, pose)
    lifted = ~np.isin(wheel_link, grounded)
    if not lifted.any() or heights.shape[1] == 0:
        return float("inf") if not lifted.any() else 0.0
    wheels = pose.contacts.reshape(-1, 2)
    plane = np.column_stack([np.ones(len(wheels)), wheels])  # a + b x + c y
    fit = np.linalg.pinv(plane[~lifted]) @ heights[~lifted]  # plane per radian of each hinge
    relative = heights - plane @ fit  # height above the grounded wheels' plane per radian
    hinge_psi = np.asarray(psi, dtype=float)[1 : geom.n - 2]
    clearance = relative[lifted] @ hinge_psi - tolerance * np.linalg.norm(relative[lifted], axis=1)
    return float(clearance.min())


def holding_torques(geom: ChainGeometry, q: FloatArray, grounded: tuple[int, ...], link_mass: float) -> FloatArray:
    """Static torque [N m] at the pitch joints of the first and the last grounded link that holds
    the links in front of and behind them off the floor, (2,) (front, tail)."""
    if not grounded:
        return np.array([np.inf, np.inf])
    pose = ChainPose(geom, np.asarray(q, dtype=float))
    first, last = min(grounded), max(grounded)
    weight = link_mass * GRAVITY
    front = pose.cogs[: first - 1] - pose.axles[first - 1]
    tail = pose.cogs[last:] - pose.axles[last - 1]
    return np.array([weight * np.abs(front @ pose.e[first - 1]).sum(), weight * np.abs(tail @ pose.e[last - 1]).sum()])
