"""Make-before-break transitions (``[controller] transition``): after a switch that grounds a link
the old mode lifts, the union of both grounded sets is in force for ``make_time``, then the new mode."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from snake_hil.config import ConfigError
from snake_hil.model.modes import ModeSet
from snake_hil.run_modes.kinematic import run_kinematic
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import load_scenario
from snake_hil.scenario.sections import ControllerConfig
from tests.paths import SCENARIOS


def _run(tmp_path: Path, transition: str, make_time: float = 0.4):
    scenario = load_scenario(SCENARIOS / "physical_n8_case2.toml").with_duration(20.0)
    scenario = dataclasses.replace(scenario, controller=dataclasses.replace(
        scenario.controller, transition=transition, make_time=make_time))
    result = run_kinematic(scenario, tmp_path / transition, record=False)
    columns, log = read_log(result.run_dir)
    return result, log[:, columns.index("t")], log[:, columns.index("sigma")].astype(int)


def test_the_union_is_in_force_for_make_time_then_the_new_mode(tmp_path: Path) -> None:
    result, t, sigma = _run(tmp_path, "make_before_break", make_time=0.3)
    modes = ModeSet.for_robot(8)
    switches = [e for e in read_events(result.run_dir) if e["event"] == "mode_switch"]
    made = 0
    for event in switches:
        old, new = (modes.by_number(event[key]).grounded for key in ("from", "to"))
        union = modes.number_of(tuple(sorted(set(old) | set(new))))
        during = (t >= event["t"] - 1e-9) & (t < event["t"] + 0.3 - 1e-9)
        after = (t >= event["t"] + 0.3 - 1e-9) & (t < event["t"] + 1.0)
        lowers = not set(new) <= set(old)  # a switch that lowers a link goes through the union
        assert set(sigma[during]) == {union if lowers else event["to"]}
        assert set(sigma[after]) == {event["to"]}
        made += lowers
    assert made >= 1
    assert switches


def test_instant_transitions_put_the_new_mode_in_force_at_the_switch(tmp_path: Path) -> None:
    result, t, sigma = _run(tmp_path, "instant")
    for event in (e for e in read_events(result.run_dir) if e["event"] == "mode_switch"):
        assert set(sigma[(t >= event["t"] - 1e-9) & (t < event["t"] + 1.0)]) == {event["to"]}


def test_a_switch_that_only_raises_links_is_instant() -> None:
    from snake_hil.control.controller import PathTrackingController
    from snake_hil.run_setup import prepare

    setup = prepare(load_scenario(SCENARIOS / "physical_n8_case2.toml").with_duration(5.0))
    config = dataclasses.replace(setup.scenario.controller, transition="make_before_break")
    controller = PathTrackingController(setup.geom, config, setup.reference)
    modes = ModeSet.for_robot(8)
    assert controller.in_force == 1  # every wheel grounded
    raised = modes.number_of((2, 3, 5, 6, 8))
    controller._switch_to(0.0, raised)
    assert (controller.sigma, controller.in_force) == (raised, raised)
    lowered = modes.number_of((2, 4, 5, 6, 8))  # grounds link 4, which `raised` lifts
    controller._switch_to(2.0, lowered)
    assert controller.sigma == lowered
    assert controller.in_force == modes.number_of((2, 3, 4, 5, 6, 8))
    np.testing.assert_array_equal(controller._mask, [1, 1, 1, 1, 1, 0, 1])
    controller._end_transition(2.39)
    assert controller.in_force != lowered
    controller._end_transition(2.4)
    assert controller.in_force == lowered


@pytest.mark.parametrize(("changes", "key"), [
    ({"transition": "gradual"}, "transition"),
    ({"transition": "make_before_break", "make_time": 1.0}, "make_time"),
    ({"transition": "make_before_break", "make_time": 0.0}, "make_time"),
    ({"transition": "make_before_break", "make_time": 0.5, "decision_lead": 1.6}, "decision_lead"),
])
def test_transition_settings_are_validated(changes: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        ControllerConfig(**changes)
    assert err.value.field == key
