"""Support polygon margin and the batched inside test against scipy's convex hull."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from snake_hil.model.geometry import ChainGeometry, ChainPose
from snake_hil.model.support import inside_support_batch, signed_distance_to_hull, support_margin


def hull_signed_distance(point: np.ndarray, points: np.ndarray) -> float:
    hull = ConvexHull(points)
    inside = -(hull.equations[:, :2] @ point + hull.equations[:, 2])
    if inside.min() > 0:
        return float(inside.min())
    vertices = points[hull.vertices]
    distances = []
    for a, b in zip(vertices, np.roll(vertices, -1, axis=0), strict=True):
        t = np.clip((point - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        distances.append(np.linalg.norm(point - a - t * (b - a)))
    return -float(min(distances))


def test_signed_distance_matches_hull() -> None:
    rng = np.random.default_rng(0)
    for _ in range(300):
        points = rng.normal(size=(rng.integers(3, 15), 2))
        point = rng.normal(size=2) * 1.3
        assert signed_distance_to_hull(point, points) == pytest.approx(hull_signed_distance(point, points), abs=1e-12)


def test_straight_robot_margin() -> None:
    geom = ChainGeometry(6)
    q = np.zeros(8)  # straight along +x, head at the origin
    # all grounded: polygon spans P_2..P_6 with half-width l_w; the CoG (mean of P_1..P_6) is inside
    axles_x = -geom.l_f - geom.link_length * np.arange(6)
    cog_x = axles_x.mean()
    expected = min(geom.l_w, axles_x[1] - cog_x, cog_x - axles_x[5])
    assert support_margin(geom, q, (2, 3, 4, 5, 6)) == pytest.approx(expected, abs=1e-12)
    # only the rear three links: the CoG lies ahead of P_4, outside by that distance
    assert support_margin(geom, q, (4, 5, 6)) == pytest.approx(-(cog_x - axles_x[3]), abs=1e-12)


def test_batched_inside_test_matches_hull() -> None:
    rng = np.random.default_rng(1)
    geom = ChainGeometry(7)
    q = rng.uniform(-0.8, 0.8, (200, 9))
    masks = (rng.uniform(size=(200, 6)) < 0.6).astype(float)
    masks[:, :3] = np.where(masks.sum(axis=1, keepdims=True) < 3, 1.0, masks[:, :3])
    pose = ChainPose(geom, q)
    result = inside_support_batch(pose.body_cog, pose.contacts, masks)
    for row in range(200):
        pts = pose.contacts[row][masks[row] > 0].reshape(-1, 2)
        assert result[row] == (hull_signed_distance(pose.body_cog[row], pts) > 0), row


def test_batched_inside_degenerate_masks() -> None:
    geom = ChainGeometry(6)
    pose = ChainPose(geom, np.zeros(8))
    none = inside_support_batch(pose.body_cog, pose.contacts, np.zeros(5))
    one = inside_support_batch(pose.body_cog, pose.contacts, np.array([0, 0, 1.0, 0, 0]))
    assert not none
    assert not one
