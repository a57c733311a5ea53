"""The compiled lift condition against its numpy reference (``physical_selection.lift_ok``): the same
set-points, clearance and holding torque on random postures and modes, so the same verdict."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from snake_hil.control import lift_kernel
from snake_hil.control.mode_selection import SelectionSettings, _lift_test
from snake_hil.control.physical_selection import lift_ok
from snake_hil.control.pitch import geometric_setpoints, table1_setpoints
from snake_hil.model.geometry import ChainGeometry
from snake_hil.model.lift import holding_torques, lift_clearance
from snake_hil.model.modes import ModeSet
from snake_hil.scenario.sections import PAPER_EPSILON, ControllerConfig, PitchConfig


def _check(geom: ChainGeometry, q: np.ndarray, grounded: tuple[int, ...], geometric: bool,
           tolerance: float) -> tuple[float, float, bool]:
    theta = np.cumsum(q[2:])
    flags = np.zeros(geom.n - 1, dtype=np.bool_)
    flags[[link - 2 for link in grounded]] = True
    return lift_kernel.lift_check(float(q[0]), float(q[1]), np.cos(theta), np.sin(theta), flags, geom.link_length,
                                  geom.l_f, geom.l_g, geom.l_w, PAPER_EPSILON, geometric, tolerance, 0.35)


@pytest.mark.parametrize("n", [5, 6, 9, 12, 16])
def test_clearance_and_torque_equal_the_numpy_reference_on_random_postures(n: int) -> None:
    geom = ChainGeometry(n)
    modes = ModeSet.for_robot(n)
    rng = np.random.default_rng(n)
    lifted_somewhere = 0
    for _ in range(40):
        q = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-np.pi, np.pi, 1), rng.normal(0, 0.4, n - 1)])
        grounded = modes.modes[int(rng.integers(len(modes)))].grounded
        tolerance = float(rng.choice([0.0, 0.005, 0.02]))
        for geometric in (True, False):
            clearance, torque, solved = _check(geom, q, grounded, geometric, tolerance)
            assert solved
            psi = geometric_setpoints(geom, q, grounded)[0] if geometric else table1_setpoints(n, grounded)
            expected = lift_clearance(geom, q, grounded, psi, tolerance)
            if np.isfinite(expected):
                assert clearance == pytest.approx(expected, rel=1e-9, abs=1e-12)
                lifted_somewhere += 1
            else:
                assert clearance == expected
            assert torque == pytest.approx(holding_torques(geom, q, grounded, 0.35).max(), rel=1e-12, abs=1e-15)
    assert lifted_somewhere > 0


def test_the_pruned_search_uses_the_compiled_lift_and_decides_as_the_reference() -> None:
    geom = ChainGeometry(10)
    modes = ModeSet.for_robot(10)
    rng = np.random.default_rng(7)
    verdicts = set()
    for tolerance in (0.001, 0.02):
        config = dataclasses.replace(ControllerConfig(), selection="physical", pitch_tolerance=tolerance)
        physical = SelectionSettings.from_config(config, PitchConfig(pattern="geometric")).physical
        assert physical is not None
        for _ in range(5):
            q = np.concatenate([[0.3, -0.2, 0.4], rng.normal(0, 0.3, 9)])
            compiled = _lift_test(geom, q, physical, compiled=True)
            reference = _lift_test(geom, q, physical, compiled=False)
            for mode in modes.modes[:: 31]:
                verdict = compiled(mode.grounded)
                assert verdict == reference(mode.grounded) == lift_ok(geom, q, mode.grounded, physical)
                verdicts.add(verdict)
    assert verdicts == {True, False}  # both verdicts occur
