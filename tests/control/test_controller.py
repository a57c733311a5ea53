"""Closed loop on the kinematic model: e(t) = e(0) exp(-K t) in every mode; switching times."""

import dataclasses

import numpy as np
import pytest

from snake_hil.control.controller import ControllerConfig, PathTrackingController
from snake_hil.model.kinematics import step_zoh
from snake_hil.model.modes import ModeSet, grounded_mask
from snake_hil.run_setup import RunSetup


def converge(setup: RunSetup, mode: int, rng: np.random.Generator, t0: float = 10.0, duration: float = 1.5,
             dt: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    config = dataclasses.replace(setup.scenario.controller, case=1, fixed_mode=mode)
    controller = PathTrackingController(setup.geom, config, setup.reference)
    q = setup.reference.sample(t0).q_d.copy()
    q[:3] += np.array([rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), rng.uniform(-0.05, 0.05)])
    q[3:] += rng.uniform(-0.05, 0.05, setup.geom.n - 1)
    mask = grounded_mask(setup.geom.n, ModeSet.for_robot(setup.geom.n).by_number(mode).grounded)
    errors, times = [], []
    for tick in range(round(duration / dt) + 1):
        t = t0 + tick * dt
        out = controller.step(t, q[:3], q[3:])
        errors.append(q[:3] - out.w_d)
        times.append(t - t0)
        q = step_zoh(setup.geom, q, out.u, mask, dt)
    return np.array(times), np.array(errors)


@pytest.mark.slow
@pytest.mark.parametrize("fixture_name", ["setup_n6", "setup_n8"])
def test_head_error_decays_exponentially_in_every_mode(fixture_name: str, request: pytest.FixtureRequest) -> None:
    setup = request.getfixturevalue(fixture_name)
    k_gain = setup.scenario.controller.k
    rng = np.random.default_rng(setup.geom.n)
    for mode in ModeSet.for_robot(setup.geom.n).modes:
        times, errors = converge(setup, mode.number, rng)
        expected = errors[0] * np.exp(-k_gain * times)[:, None]
        scale = np.abs(errors[0])
        # zero-order hold at 5 ms deviates from the continuous solution by ~K^2 dt t / 2 relative
        deviation = np.abs(errors - expected).max(axis=0)
        assert np.all(deviation < 0.02 * scale + 2e-6), (mode.number, deviation, scale)
        assert np.all(np.abs(errors[-1]) < 0.1 * scale + 2e-6), mode.number  # e(1.5 s) ~ 5 % of e(0)


def test_case1_never_switches_and_case2_switches_only_at_multiples_of_delta_t(setup_n6) -> None:
    setup = setup_n6
    for case in (1, 2):
        config = dataclasses.replace(setup.scenario.controller, case=case)
        controller = PathTrackingController(setup.geom, config, setup.reference)
        q = setup.reference.sample(0.0).q_d.copy()
        decisions, sigmas = [], []
        dt = 0.02
        for tick in range(int(10.0 / dt)):
            t = tick * dt
            out = controller.step(t, q[:3], q[3:])
            if out.selection is not None:
                decisions.append(t)
            sigmas.append(out.sigma)
            q = step_zoh(setup.geom, q, out.u, grounded_mask(6, out.grounded), dt)
        if case == 1:
            assert decisions == []
            assert set(sigmas) == {1}
        else:
            np.testing.assert_allclose(decisions, [0.0, 2.0, 4.0, 6.0, 8.0], atol=1e-9)
            changes = [i for i in range(1, len(sigmas)) if sigmas[i] != sigmas[i - 1]]
            assert changes, "case 2 should switch mode at least once in 10 s"
            assert all(abs((i * dt) / 2.0 - round((i * dt) / 2.0)) < 1e-9 for i in changes)


def test_config_rejects_bad_values() -> None:
    from snake_hil.config import ConfigError

    with pytest.raises(ConfigError, match="case"):
        ControllerConfig(case=3)
    with pytest.raises(ConfigError, match="k = -1"):
        ControllerConfig(k=-1.0)
    with pytest.raises(ConfigError, match="prediction_dt"):
        ControllerConfig(prediction_dt=3.0)
