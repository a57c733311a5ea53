"""Lift clearance of pitch set-points and the holding torque of the cantilevered ends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from snake_hil.control.pitch import table1_setpoints
from snake_hil.model.geometry import ChainGeometry
from snake_hil.model.lift import GRAVITY, holding_torques, lift_clearance

EPS = math.pi / 200


def straight(n: int) -> np.ndarray:
    return np.zeros(n + 2)


def test_table1_lifts_a_middle_link_of_a_straight_chain_by_about_l_eps() -> None:
    geom = ChainGeometry(8)
    grounded = (2, 3, 4, 6, 7, 8)  # link 5 lifted between grounded neighbours
    psi = table1_setpoints(8, grounded, EPS)
    clearance = lift_clearance(geom, straight(8), grounded, psi, 0.0)
    assert clearance == pytest.approx(geom.link_length * EPS, rel=0.05)
    # each hinge off by a tolerance lowers it; large enough, the wheel touches
    assert lift_clearance(geom, straight(8), grounded, psi, 0.002) < clearance
    assert lift_clearance(geom, straight(8), grounded, psi, 0.05) < 0.0
    # no lift at all: nothing to clear; set-points of all zeros: the lifted wheel stays on the floor
    assert lift_clearance(geom, straight(8), (2, 3, 4, 5, 6, 7, 8), np.zeros(7), 0.01) == math.inf
    assert lift_clearance(geom, straight(8), grounded, np.zeros(7), 0.0) == pytest.approx(0.0, abs=1e-12)


def test_holding_torques_of_a_straight_chain_are_weight_times_lever_arms() -> None:
    geom = ChainGeometry(8)
    mass = 0.35
    front, tail = holding_torques(geom, straight(8), (3, 4, 5, 6), mass)
    length = geom.link_length
    # links 1, 2 in front of link 3's axle; links 7, 8 behind link 6's axle (CoGs at l_g from the front)
    axle3 = -(2 * length + geom.l_f)
    expected_front = sum(abs(-(i * length + geom.l_g) - axle3) for i in (0, 1)) * mass * GRAVITY
    axle6 = -(5 * length + geom.l_f)
    expected_tail = sum(abs(-(i * length + geom.l_g) - axle6) for i in (6, 7)) * mass * GRAVITY
    assert front == pytest.approx(expected_front)
    assert tail == pytest.approx(expected_tail)
    # every wheel grounded: only the head is held in front, nothing behind
    front_all, tail_all = holding_torques(geom, straight(8), tuple(range(2, 9)), mass)
    assert tail_all == 0.0
    assert front_all == pytest.approx(abs(-geom.l_g + (length + geom.l_f)) * mass * GRAVITY)
