"""Geometry against an explicit link-by-link construction of the chain."""

import numpy as np
import pytest

from snake_hil.config import ConfigError
from snake_hil.model.geometry import ChainGeometry, ChainPose, headings


def explicit_chain(geom: ChainGeometry, q: np.ndarray) -> dict[str, np.ndarray]:
    """Walk from the head tip backwards one link at a time (independent of the package)."""
    x, y, theta = q[:3]
    tip = np.array([x, y])
    anterior, axles, joints, cogs, theta_all = [], [], [], [], []
    for i in range(geom.n):
        if i > 0:
            theta += q[2 + i]
        e = np.array([np.cos(theta), np.sin(theta)])
        anterior.append(tip.copy())
        axles.append(tip - geom.l_f * e)
        cogs.append(tip - geom.l_g * e)
        tip = tip - (geom.l_f + geom.l_b) * e
        joints.append(tip.copy())
        theta_all.append(theta)
    return {
        "anterior": np.array(anterior),
        "axles": np.array(axles),
        "joints": np.array(joints),
        "cogs": np.array(cogs),
        "theta": np.array(theta_all),
    }


@pytest.mark.parametrize("n", [4, 6, 8, 12])
def test_points_match_explicit_walk(n: int) -> None:
    rng = np.random.default_rng(n)
    geom = ChainGeometry(n, l_g=0.05)
    q = rng.uniform(-1.0, 1.0, n + 2)
    pose = ChainPose(geom, q)
    ref = explicit_chain(geom, q)
    np.testing.assert_allclose(pose.theta, ref["theta"], atol=1e-14)
    np.testing.assert_allclose(pose.anterior, ref["anterior"], atol=1e-14)
    np.testing.assert_allclose(pose.axles, ref["axles"], atol=1e-14)
    np.testing.assert_allclose(pose.joints, ref["joints"], atol=1e-14)
    np.testing.assert_allclose(pose.cogs, ref["cogs"], atol=1e-14)
    np.testing.assert_allclose(pose.body_cog, ref["cogs"].mean(axis=0), atol=1e-14)


def test_link_lengths_and_wheel_offsets() -> None:
    geom = ChainGeometry(6)
    q = np.array([0.3, -0.2, 0.4, 0.5, -0.7, 0.2, 0.9, -0.3])
    pose = ChainPose(geom, q)
    pts = pose.anterior
    np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), geom.link_length, atol=1e-14)
    right, left = pose.contacts[:, 0], pose.contacts[:, 1]
    np.testing.assert_allclose(np.linalg.norm(left - right, axis=1), 2 * geom.l_w, atol=1e-14)
    np.testing.assert_allclose((left + right) / 2, pose.axles[1:], atol=1e-14)
    # the wheel axis is perpendicular to the link
    np.testing.assert_allclose(np.einsum("ij,ij->i", left - right, pose.e[1:]), 0.0, atol=1e-14)


def test_mass_weighted_cog() -> None:
    masses = (3.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    geom = ChainGeometry(6, link_masses=masses)
    q = np.zeros(8)
    pose = ChainPose(geom, q)
    expected = (np.array(masses)[:, None] * pose.cogs).sum(axis=0) / sum(masses)
    np.testing.assert_allclose(pose.body_cog, expected, atol=1e-15)


def test_batch_shapes() -> None:
    geom = ChainGeometry(5)
    q = np.zeros((3, 4, 7))
    pose = ChainPose(geom, q)
    assert pose.anterior.shape == (3, 4, 5, 2)
    assert pose.contacts.shape == (3, 4, 4, 2, 2)
    assert pose.body_cog.shape == (3, 4, 2)
    assert headings(q).shape == (3, 4, 5)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"n": 3}, "n"), ({"n": 6, "l_f": -0.1}, "l_f"), ({"n": 6, "l_g": 1.0}, "l_g"),
     ({"n": 6, "link_masses": (1.0, 2.0)}, "link_masses")],
)
def test_invalid_geometry_names_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        ChainGeometry(**kwargs)
    assert info.value.field == field


def test_wrong_q_length_is_rejected() -> None:
    with pytest.raises(ValueError, match="n \\+ 2"):
        ChainPose(ChainGeometry(6), np.zeros(7))
