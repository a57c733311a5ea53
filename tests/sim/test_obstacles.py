"""Obstacles in the PyBullet world: built with it, and their contacts attributed to the right link."""

from __future__ import annotations

import numpy as np

from snake_hil.scenario.obstacles import Solid
from snake_hil.sim.urdf import SnakeUrdfParams
from snake_hil.sim.world import SnakePlant

#: the straight chain at the origin heading +x: link 3's axle is at x = -(l_f + 2 L) = -0.44 m, and
#: its left wheel, which collides as a sphere of the wheel radius, reaches y = l_w + r = 0.068 m
LINK3_AXLE_X = -0.44
WHEEL_FACE_Y = 0.068


def test_a_box_against_link_3s_left_wheel_touches_link_3_only() -> None:
    box = Solid("box", LINK3_AXLE_X, WHEEL_FACE_Y + 0.02 - 0.002, 0.0, (0.05, 0.04, 0.1), 0.5, "crate")
    with SnakePlant(SnakeUrdfParams(6), obstacles=[box]) as plant:
        plant.advance(0.05)
        contacts = plant.obstacle_contacts()
        assert contacts.shape == (6, 4)
        assert contacts[2, 0] > 0.0
        assert contacts[2, 1] > 0.0
        assert abs(contacts[2, 2] - LINK3_AXLE_X) < 0.03
        assert abs(contacts[2, 3] - WHEEL_FACE_Y) < 0.005
        others = np.delete(contacts, 2, axis=0)
        assert np.all(others[:, :2] == 0.0)
        assert np.all(np.isnan(others[:, 2:]))
        # the world is rebuilt on reset, with the obstacle in it
        plant.reset(np.zeros(8))
        plant.advance(0.05)
        assert plant.obstacle_contacts()[2, 0] > 0.0


def test_a_box_clear_of_the_robot_and_no_obstacles_give_no_contact() -> None:
    clear = Solid("box", LINK3_AXLE_X, WHEEL_FACE_Y + 0.02 + 0.01, 0.0, (0.05, 0.04, 0.1), 0.5, "crate")
    for obstacles in ([clear], []):
        with SnakePlant(SnakeUrdfParams(6), obstacles=obstacles) as plant:
            plant.advance(0.05)
            contacts = plant.obstacle_contacts()
            assert np.all(contacts[:, :2] == 0.0)
            assert np.all(np.isnan(contacts[:, 2:]))
