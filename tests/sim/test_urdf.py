"""The generated URDFs: committed files are current, well-formed, and load in PyBullet."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from snake_hil.sim.urdf import (
    MX64_NO_LOAD_SPEED,
    MX64_STALL_TORQUE,
    SnakeUrdfParams,
    committed_urdf_path,
    generate_urdf,
)
from snake_hil.sim.world import _import_pybullet, connect_quietly


@pytest.mark.parametrize("n", [6, 8])
def test_committed_urdf_matches_the_generator(n: int) -> None:
    assert committed_urdf_path(n).read_text() == generate_urdf(SnakeUrdfParams(n)), (
        f"urdf/snake{n}.urdf is stale: regenerate with `snake-hil urdf {n} --out urdf/snake{n}.urdf`"
    )


def check_urdf(text: str) -> dict[str, object]:
    """A structural URDF check in the spirit of urdfdom's check_urdf, independent of PyBullet."""
    robot = ET.fromstring(text)
    links = {link.get("name"): link for link in robot.findall("link")}
    assert len(links) == len(robot.findall("link")), "duplicate link names"
    joints = robot.findall("joint")
    children = [j.find("child").get("link") for j in joints]
    parents = [j.find("parent").get("link") for j in joints]
    assert len(set(children)) == len(children), "a link has two parent joints"
    assert set(children) | set(parents) <= set(links), "joint refers to a missing link"
    roots = set(links) - set(children)
    assert len(roots) == 1, f"not a single tree: roots {roots}"
    total_mass = 0.0
    for name, link in links.items():
        inertial = link.find("inertial")
        mass = float(inertial.find("mass").get("value"))
        assert mass > 0, name
        total_mass += mass
        i = inertial.find("inertia").attrib
        tensor = np.array([[float(i["ixx"]), float(i["ixy"]), float(i["ixz"])],
                           [float(i["ixy"]), float(i["iyy"]), float(i["iyz"])],
                           [float(i["ixz"]), float(i["iyz"]), float(i["izz"])]])
        principal = np.linalg.eigvalsh(tensor)
        assert principal.min() > 0, f"{name}: inertia not positive definite"
        assert principal.sum() - 2 * principal.max() >= -1e-12, f"{name}: violates the triangle inequality"
    kinds: dict[str, int] = {}
    for joint in joints:
        kind = joint.get("type")
        kinds[kind] = kinds.get(kind, 0) + 1
        limit = joint.find("limit")
        assert limit is not None, joint.get("name")
        if kind == "revolute":
            assert float(limit.get("lower")) < float(limit.get("upper")), joint.get("name")
            assert float(limit.get("effort")) == pytest.approx(MX64_STALL_TORQUE)
            assert float(limit.get("velocity")) == pytest.approx(MX64_NO_LOAD_SPEED)
        axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
        assert np.linalg.norm(axis) == pytest.approx(1.0)
    return {"root": roots.pop(), "kinds": kinds, "mass": total_mass, "links": len(links)}


@pytest.mark.parametrize("n", [4, 6, 8, 12])
def test_structure(n: int) -> None:
    params = SnakeUrdfParams(n)
    report = check_urdf(generate_urdf(params))
    assert report["root"] == "link1"
    assert report["kinds"] == {"revolute": 2 * (n - 1), "continuous": 2 * (n - 1)}
    assert report["mass"] == pytest.approx(n * params.link_mass)
    assert report["links"] == 1 + 4 * (n - 1)


@pytest.mark.parametrize("n", [6, 8])
def test_loads_in_pybullet(n: int) -> None:
    pb = _import_pybullet()
    client = connect_quietly(pb, pb.DIRECT)
    try:
        body = pb.loadURDF(str(committed_urdf_path(n)), flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=client)
        assert pb.getNumJoints(body, physicsClientId=client) == 4 * (n - 1)
        names = [pb.getJointInfo(body, j, physicsClientId=client)[1].decode() for j in range(4 * (n - 1))]
        assert {f"yaw{i}" for i in range(1, n)} | {f"pitch{i}" for i in range(2, n + 1)} <= set(names)
        mass = sum(pb.getDynamicsInfo(body, link, physicsClientId=client)[0] for link in range(-1, 4 * (n - 1)))
        assert mass == pytest.approx(n * 0.35)
    finally:
        pb.disconnect(client)


def test_link_cog_sits_l_g_behind_the_anterior_end() -> None:
    from snake_hil.sim.urdf import part_com_offsets, part_masses

    for l_g in (0.088, 0.07, 0.1):
        p = SnakeUrdfParams(6, l_g=l_g)
        front, rear = part_com_offsets(p)
        m_front, m_rear = part_masses(p)
        x = (m_front * front + m_rear * (rear - p.l_f) + 2 * p.wheel_mass * (-p.l_f)) / p.link_mass
        assert x == pytest.approx(-l_g)
