"""A run's random choices, drawn from its seed: ranges respected, streams independent, nominal when off."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from snake_hil.scenario import ScenarioError, load_scenario, scenario_from_dict
from snake_hil.scenario.draw import draw
from snake_hil.scenario.faults import FaultSpec
from tests.paths import SCENARIOS

BASE = load_scenario(SCENARIOS / "paper_n8_case2.toml")


def with_seed(seed: int, **changes: object) -> object:
    scenario = dataclasses.replace(BASE, run=dataclasses.replace(BASE.run, seed=seed))
    return dataclasses.replace(scenario, **changes) if changes else scenario


def test_draws_stay_in_their_ranges_and_follow_their_sigmas() -> None:
    config = BASE.randomize
    draws = [draw(with_seed(seed)) for seed in range(400)]
    for name, attribute in (("wheel_friction", "wheel_friction"), ("floor_friction", "floor_friction"),
                            ("tyre_stiffness", "wheel_contact_stiffness")):
        low, high = getattr(config, name)
        values = np.array([getattr(d.physics, attribute) for d in draws])
        assert values.min() >= low
        assert values.max() <= high
        assert values.min() < low + 0.05 * (high - low)  # the whole range is used
        assert values.max() > high - 0.05 * (high - low)
    masses = np.array([d.link_mass_scale for d in draws])
    assert masses.shape == (400, 8)
    assert config.link_mass[0] <= masses.min() <= masses.max() <= config.link_mass[1]
    offsets = np.array([d.start_offset for d in draws])
    sigmas = [config.start_position] * 2 + [config.start_heading] + [config.start_joints] * 7
    np.testing.assert_allclose(offsets.std(axis=0), sigmas, rtol=0.15)
    np.testing.assert_allclose(offsets.mean(axis=0), 0.0, atol=4 * max(sigmas) / np.sqrt(400))
    assert len({d.mocap_seed for d in draws}) == 400  # every seed its own streams
    assert len({d.servo_seed for d in draws}) == 400


def test_the_same_seed_draws_the_same_run_and_streams_do_not_leak() -> None:
    assert draw(with_seed(7)) == draw(with_seed(7))
    assert draw(with_seed(7)) != draw(with_seed(8))
    faults = (FaultSpec("bus_drop", at=1.0, duration=1.0, probability=0.5),)
    with_fault = draw(with_seed(7, faults=faults))
    plain = draw(with_seed(7))
    # adding a fault changes no other stream: same physics, start, noise seeds
    assert (with_fault.physics, with_fault.start_offset, with_fault.mocap_seed) == \
        (plain.physics, plain.start_offset, plain.mocap_seed)
    assert len(with_fault.fault_seeds) == 1


def test_randomization_off_is_the_nominal_robot() -> None:
    nominal = draw(with_seed(3, randomize=dataclasses.replace(BASE.randomize, enabled=False)))
    assert nominal.physics == BASE.plant
    assert nominal.link_mass_scale == (1.0,) * 8
    assert nominal.start_offset == (0.0,) * 10


def test_bad_randomization_is_refused_with_the_key() -> None:
    base = {"spec": 1, "robot": {"n": 6}}
    with pytest.raises(ScenarioError, match=r"\[randomize\] wheel_friction = \[1.2, 0.8\]: must be \[min, max\]"):
        scenario_from_dict({**base, "randomize": {"wheel_friction": [1.2, 0.8]}}, "r.toml")
    with pytest.raises(ScenarioError, match=r"\[randomize\] start_joints = -0.1: must be a sigma"):
        scenario_from_dict({**base, "randomize": {"start_joints": -0.1}}, "r.toml")
    with pytest.raises(ScenarioError, match=r"\[run\] seed = -1"):
        scenario_from_dict({**base, "run": {"seed": -1}}, "r.toml")


def test_fidelity_parameters_spread_around_the_plants_values() -> None:
    """Each fidelity key's draw is the [plant] value times its [randomize] factor (an offset: plus it),
    over the whole range; a spread of [1, 1] keeps the value; link masses follow mass_scale."""
    from snake_hil.scenario.sections import ADDITIVE_SPREADS, FIDELITY_KEYS

    plant = {"rolling_resistance": 0.05, "tyre_lateral_compliance": 5e-4, "mass_scale": 1.2, "com_offset": 0.003}
    scenario = BASE.replace(plant=plant, randomize={"backlash": [0.5, 2.0]})
    draws = [draw(dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, seed=s))) for s in range(200)]
    for key in FIDELITY_KEYS:
        nominal = getattr(scenario.plant, key)
        low, high = getattr(scenario.randomize, key)
        values = np.array([getattr(d.physics, key) for d in draws])
        bounds = (nominal + low, nominal + high) if key in ADDITIVE_SPREADS else (nominal * low, nominal * high)
        assert bounds[0] - 1e-15 <= values.min() <= values.max() <= bounds[1] + 1e-15, key
        if high > low:
            assert values.max() - values.min() > 0.8 * (bounds[1] - bounds[0]), key
    assert {d.physics.latency_timer for d in draws} == {scenario.plant.latency_timer}  # a setting: not varied
    masses = np.array([d.link_mass_scale for d in draws])
    assert masses.min() >= 0.95 * 1.2 - 1e-12
    assert masses.max() <= 1.05 * 1.2 + 1e-12
    assert all(d.physics.rolling_resistance == d.as_dict()["rolling_resistance"] for d in draws)


def test_the_physical_selection_assumes_the_plants_rolling_resistance() -> None:
    """Unset, [controller] rolling_resistance is [plant]'s (one rule: ControllerConfig.with_plant)."""
    from snake_hil.control.mode_selection import SelectionSettings
    from snake_hil.run_setup import prepare

    physical = load_scenario(SCENARIOS / "physical_n8_case2.toml").replace(plant={"rolling_resistance": 0.05})
    settings = SelectionSettings.from_config(physical.controller.with_plant(physical.plant))
    assert settings.physical is not None
    assert settings.physical.rolling_resistance == 0.05
    controller = prepare(physical).controller()
    assert controller._selection.physical.rolling_resistance == 0.05
    given = physical.replace(controller={"rolling_resistance": 0.01})
    assert given.controller.with_plant(given.plant).rolling_resistance == 0.01
    paper = BASE.replace(plant={"rolling_resistance": 0.05})
    assert paper.controller.with_plant(paper.plant).rolling_resistance is None  # the paper's selection has none
