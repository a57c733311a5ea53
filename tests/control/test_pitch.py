"""Table I, its 3-D correction and the PI law (16)."""

import math

import numpy as np
import pytest

from snake_hil.config import ConfigError
from snake_hil.control.pitch import PitchConfig, PitchController, geometric_setpoints, table1_setpoints
from snake_hil.model.geometry import ChainGeometry

EPS = math.pi / 200
# Table I rows: (link i grounded?, i-1 grounded?, i+1 grounded?) -> psi_id / eps
TABLE_I = {
    (True, False, False): 2, (True, False, True): 1, (True, True, False): 1, (True, True, True): 0,
    (False, False, False): 0, (False, False, True): -1, (False, True, False): -1, (False, True, True): -2,
}


@pytest.mark.parametrize("n", [6, 8])
def test_every_row_of_table1(n: int) -> None:
    from itertools import combinations

    seen = set()
    for size in range(3, n):
        for grounded in combinations(range(2, n + 1), size):
            psi = table1_setpoints(n, grounded, EPS)
            for link in range(2, n + 1):
                key = (link in grounded, (link - 1) in grounded, (link + 1) in grounded)  # head, n+1: lifting
                assert psi[link - 2] == pytest.approx(TABLE_I[key] * EPS)
                seen.add(key)
    assert seen == set(TABLE_I)


def test_geometric_equals_table1_on_a_straight_chain() -> None:
    geom = ChainGeometry(8)
    for grounded in [(2, 3, 4, 5, 6, 7, 8), (2, 4, 6, 8), (3, 4, 7, 8), (2, 3, 5, 8)]:
        psi, residual = geometric_setpoints(geom, np.zeros(10), grounded, EPS)
        # straight: heights are exact, so lifted axles rise by L sin(eps) and residuals vanish
        assert residual < 1e-12
        np.testing.assert_allclose(psi, table1_setpoints(8, grounded, EPS), atol=1e-9)


def test_pi_law_drives_the_error_down_and_integrates() -> None:
    controller = PitchController(6, PitchConfig())
    psi_d = np.full(5, 0.01)
    rate = controller.step(0.02, np.zeros(5), psi_d)
    np.testing.assert_allclose(rate, 4 * 0.01 + 0.1 * 0.01 * 0.02)
    rate = controller.step(0.02, np.zeros(5), psi_d)
    np.testing.assert_allclose(rate, 4 * 0.01 + 0.1 * 0.01 * 0.04)
    controller.reset()
    np.testing.assert_allclose(controller.step(0.02, psi_d, psi_d), 0.0)
    with pytest.raises(ConfigError, match="pattern"):
        PitchConfig(pattern="zigzag")
