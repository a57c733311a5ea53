"""Support polygon of the grounded wheels and the static-stability margin d of the body CoG.

The polygon is the convex hull of the contact points ``P_i +/- l_w n_i`` of the grounded links.
``d`` is the signed Euclidean distance of the CoG to the polygon boundary, positive inside.
Two implementations, neither of which builds the hull: the exact signed distance for one
configuration (diagnostics, from the support function), and a batched inside test for mode
selection (a point is strictly inside the convex hull of a set iff the directions from it to
the points leave no angular gap of pi or more).
Does not model: wheel width, contact patches, or dynamic stability.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray

_QUARTER_TURN = np.array([[0.0, 1.0], [-1.0, 0.0]])  # row vector (x, y) @ this = (-y, x)


@lru_cache(maxsize=64)
def _pair_indices(count: int) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    first, second = np.triu_indices(count, k=1)
    return first, second


def signed_distance_to_hull(point: FloatArray, points: FloatArray) -> float:
    """Signed distance of ``point`` to the boundary of the convex hull of ``points`` (inside > 0).

    Uses the support function h(u) = max_k u . p_k: for a convex set K the signed distance is
    ``min over unit u of h(u) - u . x``. The minimum lies at an edge normal when x is inside
    and at an edge normal or a vertex-to-x direction when outside, so those finitely many
    directions give the exact value without building the hull. Fewer than three distinct,
    non-collinear points have no interior: the result is then <= 0.
    """
    x = np.asarray(point, dtype=float)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts) == 0:
        return float("-inf")
    first, second = _pair_indices(len(pts))
    rel = pts - x
    edge = rel[second] - rel[first]
    normal = edge @ _QUARTER_TURN
    directions = np.concatenate([normal, -normal, -rel])
    norms = np.hypot(directions[:, 0], directions[:, 1])
    valid = norms > 1e-15
    if not valid.all():
        if not valid.any():
            return 0.0
        directions, norms = directions[valid], norms[valid]
    support = (directions @ rel.T).max(axis=-1) / norms
    return float(support.min())


def support_margin(geom: ChainGeometry, q: FloatArray, grounded: tuple[int, ...]) -> float:
    """d: signed distance of the body CoG to the support polygon of ``grounded`` (one q)."""
    return margin_of_pose(ChainPose(geom, q), grounded)


def margin_of_pose(pose: ChainPose, grounded: tuple[int, ...]) -> float:
    """:func:`support_margin` for an already computed :class:`ChainPose` of one configuration."""
    if not grounded:
        return float("-inf")
    rows = [g - 2 for g in sorted(grounded)]
    return signed_distance_to_hull(pose.body_cog, pose.contacts[rows].reshape(-1, 2))


def inside_support_batch(cog: FloatArray, contacts: FloatArray, mask: FloatArray) -> NDArray[np.bool_]:
    """Batched strict-inside test of the CoG in the support polygon.

    ``cog`` (..., 2); ``contacts`` (..., n - 1, 2, 2) as :attr:`ChainPose.contacts`; ``mask``
    (..., n - 1) marks grounded links. Returns a bool array (...). A mask with no grounded link
    gives False; one grounded link (a segment) gives False.
    """
    rel = contacts - cog[..., None, None, :]
    angles = np.arctan2(rel[..., 1], rel[..., 0]).reshape(*rel.shape[:-3], -1)
    point_mask = np.repeat(mask > 0, 2, axis=-1)
    any_grounded = point_mask.any(axis=-1)
    # ignored points repeat the angle of a grounded one: duplicates leave the gaps unchanged
    first = np.argmax(point_mask, axis=-1)
    fill = np.take_along_axis(angles, first[..., None], axis=-1)
    angles = np.where(point_mask, angles, fill)
    ordered = np.sort(angles, axis=-1)
    gaps = np.diff(ordered, axis=-1)
    wrap = ordered[..., :1] - ordered[..., -1:] + 2 * np.pi
    max_gap = np.maximum(gaps.max(axis=-1), wrap[..., 0])
    result: NDArray[np.bool_] = (max_gap < np.pi - 1e-12) & any_grounded
    return result


def elastic_link_loads(geom: ChainGeometry, q: FloatArray, grounded: tuple[int, ...]) -> FloatArray:
    """Share of the robot's weight each grounded link carries on equally stiff tyres (one q).

    A rigid body on vertical springs of equal stiffness at equal heights deflects as a plane, so
    the wheel loads are affine in position, F_i = a + b x_i + c y_i, with a, b, c fixed by the
    force and moment balance about the CoG. A wheel that would pull (F_i < 0) lifts, and the
    balance is solved again without it. Returns the load of each grounded link (sorted, shape
    (|G|,)), summing to 1; a link at 0 rests on the floor without load -- its wheels cannot hold
    the no-sideslip constraint. Does not model: pitch-joint compliance, unequal tyre heights.
    """
    if not grounded:
        return np.zeros(0)
    pose = ChainPose(geom, q)
    rows = [g - 2 for g in sorted(grounded)]
    points = pose.contacts[rows].reshape(-1, 2)
    active = np.ones(len(points), dtype=bool)
    loads = np.zeros(len(points))
    for _ in range(len(points)):
        basis = np.column_stack([np.ones(int(active.sum())), points[active]])
        gram = basis.T @ basis
        if abs(np.linalg.det(gram)) < 1e-18:
            return np.zeros(len(rows))  # collinear supports: no stable elastic solution
        coefficients = np.linalg.solve(gram, np.array([1.0, *pose.body_cog]))
        loads[:] = 0.0
        loads[active] = basis @ coefficients
        if np.all(loads[active] >= 0.0):
            break
        active &= loads > 0.0
    out: FloatArray = loads.reshape(-1, 2).sum(axis=1)
    return out


def elastic_wheel_loads_batch(cog: FloatArray, contacts: FloatArray, mask: FloatArray) -> FloatArray:
    """Batched affine wheel loads on equal tyres, (..., n - 1, 2) in shares of the weight.

    ``cog`` (..., 2), ``contacts`` (..., n - 1, 2, 2), ``mask`` (..., n - 1). One affine solve of
    :func:`elastic_link_loads` without lifting wheels off: a negative value means that wheel would
    have to pull, i.e. the body cannot rest on all the wheels of the mode; unmasked rows are 0.
    """
    points = contacts.reshape(*contacts.shape[:-3], -1, 2)
    weights = np.repeat(mask, 2, axis=-1)
    basis = np.concatenate([np.ones((*points.shape[:-1], 1)), points], axis=-1)  # (..., m, 3)
    gram = np.swapaxes(basis * weights[..., None], -1, -2) @ basis
    gram = gram + np.eye(3) * 1e-12
    rhs = np.concatenate([np.ones((*cog.shape[:-1], 1)), cog], axis=-1)
    coefficients = np.linalg.solve(gram, rhs[..., None])[..., 0]
    loads = (basis @ coefficients[..., None])[..., 0] * weights
    out: FloatArray = loads.reshape(*contacts.shape[:-2], 2)
    return out


def min_elastic_wheel_load(cog: FloatArray, contacts: FloatArray, mask: FloatArray) -> FloatArray:
    """Batched: the smallest share of the weight any grounded wheel carries on equal tyres
    (:func:`elastic_wheel_loads_batch`; negative: some grounded wheel would have to pull)."""
    loads = elastic_wheel_loads_batch(cog, contacts, mask).reshape(*mask.shape[:-1], -1)
    weights = np.repeat(mask, 2, axis=-1)
    out: FloatArray = np.where(weights > 0, loads, np.inf).min(axis=-1)
    return out
