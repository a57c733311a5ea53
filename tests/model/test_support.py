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


def test_elastic_loads_balance_force_and_moment() -> None:
    from snake_hil.model.support import elastic_link_loads

    rng = np.random.default_rng(5)
    geom = ChainGeometry(7)
    for _ in range(20):
        q = rng.uniform(-0.6, 0.6, 9)
        grounded = tuple(sorted(rng.choice(np.arange(2, 8), size=rng.integers(3, 7), replace=False).tolist()))
        loads = elastic_link_loads(geom, q, grounded)
        pose = ChainPose(geom, q)
        if support_margin(geom, q, grounded) <= 0:
            continue
        assert loads.sum() == pytest.approx(1.0)
        assert np.all(loads >= -1e-12)
        # a link's share sits at its axle (both wheels symmetric about it only if loads are equal,
        # so check the moment balance on the full wheel solution instead)
        centres = pose.axles[[g - 1 for g in grounded]]
        moment_error = np.linalg.norm(loads @ centres - pose.body_cog)
        assert moment_error < geom.l_w  # wheel-level loads differ from link level by at most l_w


def test_elastic_loads_straight_chain_and_batched_minimum() -> None:
    from snake_hil.model.support import elastic_link_loads, min_elastic_wheel_load

    geom = ChainGeometry(6)
    q = np.zeros(8)  # straight; CoG between P_3 and P_4
    all_grounded = (2, 3, 4, 5, 6)
    loads = elastic_link_loads(geom, q, all_grounded)
    axles_x = -geom.l_f - geom.link_length * np.arange(1, 6)
    cog_x = ChainPose(geom, q).body_cog[0]
    # affine in x: F = a + b x with sum F = 1 and sum F x = x_G
    basis = np.column_stack([np.ones(5), axles_x])
    a, b = np.linalg.solve(basis.T @ basis, [1.0, cog_x])
    np.testing.assert_allclose(loads, a + b * axles_x, atol=1e-12)
    pose = ChainPose(geom, q)
    batched = min_elastic_wheel_load(pose.body_cog, pose.contacts, np.ones(5))
    assert batched == pytest.approx((a + b * axles_x).min() / 2)
    # rear three links only: the CoG is ahead of them, the rearmost wheels would have to pull
    rear = np.array([0, 0, 1.0, 1.0, 1.0])
    assert min_elastic_wheel_load(pose.body_cog, pose.contacts, rear) < 0
    assert elastic_link_loads(geom, q, (4, 5, 6))[-1] == 0.0
