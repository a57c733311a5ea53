"""The physical selection (issue 14): each condition rejects what it should, can be switched off,
keeps the pruned and the full search in agreement, and is refused under the paper's selection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from snake_hil.config import ConfigError
from snake_hil.control.mode_selection import SelectionSettings, select_mode
from snake_hil.control.physical_selection import PHYSICAL_CONDITIONS, lift_ok
from snake_hil.model.modes import ModeSet
from snake_hil.scenario import load_scenario
from snake_hil.scenario.sections import ControllerConfig, PitchConfig
from tests.paths import SCENARIOS


def physical(config: ControllerConfig, **changes: object) -> SelectionSettings:
    return SelectionSettings.from_config(dataclasses.replace(config, selection="physical", **changes),
                                         PitchConfig(pattern="geometric"))


def decide(setup, settings: SelectionSettings, t_k: float = 9.0, previous: int = 1):
    modes = ModeSet.for_robot(setup.geom.n, setup.scenario.controller.lift_limit)
    q = setup.reference.sample(t_k).q_d
    mask = modes.masks[modes.index_of(previous)]
    return modes, q, select_mode(setup.geom, setup.reference, modes, t_k, q[:3], q[3:], mask, previous, settings)


def test_the_paper_selection_has_no_physical_conditions_and_refuses_their_keys(setup_n8) -> None:
    config = setup_n8.scenario.controller
    assert config.selection == "paper"
    settings = SelectionSettings.from_config(config)
    assert settings.physical is None
    assert settings.max_lifted_slip is None
    _, _, result = decide(setup_n8, settings)
    assert set(result.rejection_counts()) == {"cond7_cog_common_polygon", "cond8_cog_predicted_polygon",
                                              "cond9_singular"}
    for key, value in (("max_friction_use", 0.3), ("physical_conditions", ("load",)), ("link_mass", 1.0)):
        with pytest.raises(ConfigError, match=f"{key}.*selection = \"physical\""):
            dataclasses.replace(config, **{key: value})
    with pytest.raises(ConfigError, match="physical_conditions"):
        dataclasses.replace(config, selection="physical", physical_conditions=("load", "magic"))
    with pytest.raises(ConfigError, match="selection"):
        dataclasses.replace(config, selection="best")


def test_every_condition_is_on_by_default_and_each_can_be_switched_off(setup_n8) -> None:
    config = setup_n8.scenario.controller
    settings = physical(config)
    assert settings.physical is not None
    assert settings.max_lifted_slip == 0.03
    _, _, result = decide(setup_n8, settings)
    assert set(result.physical_flags()) == {"lifted_wheel_slip", "load", "friction", "lift"}
    for off in PHYSICAL_CONDITIONS:
        kept = tuple(c for c in PHYSICAL_CONDITIONS if c != off)
        _, _, partial = decide(setup_n8, physical(config, physical_conditions=kept))
        name = "lifted_wheel_slip" if off == "lifted_slip" else off
        assert name not in partial.rejection_counts()
        assert set(partial.physical_flags()) == {"lifted_wheel_slip", "load", "friction", "lift"} - {name}


def test_load_and_friction_reject_exactly_the_modes_beyond_their_thresholds(setup_n8) -> None:
    config = setup_n8.scenario.controller
    loose = physical(config, physical_conditions=("load", "friction"), min_link_load=0.0, max_friction_use=1e9)
    modes, _, base = decide(setup_n8, loose)
    use = base.friction_use
    assert use is not None
    evaluated = ~np.isnan(use)
    paper_admissible = base.cog_before_after_ok & base.cog_in_polygon_ok & base.nonsingular_ok
    np.testing.assert_array_equal(evaluated, paper_admissible)  # evaluated: what passed (7)-(9)
    finite = np.sort(use[evaluated & np.isfinite(use)])
    limit = float(np.median(finite))
    _, _, strict = decide(setup_n8, physical(config, physical_conditions=("friction",), max_friction_use=limit))
    assert strict.friction_ok is not None
    assert strict.load_ok is None
    np.testing.assert_array_equal(~strict.friction_ok, evaluated & (use > limit))
    assert strict.rejection_counts()["friction"] == int((evaluated & (use > limit)).sum()) > 0
    assert strict.friction_use is not None
    assert strict.friction_use[modes.index_of(strict.chosen)] <= limit
    # load: a share no grounded link reaches rejects every evaluated mode, and the mode is kept
    _, _, none_left = decide(setup_n8, physical(config, physical_conditions=("load",), min_link_load=0.9), previous=1)
    assert none_left.load_ok is not None
    assert not none_left.admissible.any()
    assert none_left.kept_because_none_admissible
    assert none_left.chosen == 1
    assert none_left.rejection_counts()["load"] == int(evaluated.sum())


def test_lift_tries_modes_in_cost_order_and_each_rejected_one_cannot_lift(setup_n8) -> None:
    config = setup_n8.scenario.controller
    base_settings = physical(config, physical_conditions=("lift",), pitch_tolerance=1e-6)
    strict_settings = physical(config, physical_conditions=("lift",), pitch_tolerance=0.03)
    modes, q, base = decide(setup_n8, base_settings)
    _, _, strict = decide(setup_n8, strict_settings)
    assert strict.lift_ok is not None
    assert strict.friction_ok is None
    assert strict.load_ok is None
    rejected = np.flatnonzero(~strict.lift_ok)
    assert len(rejected) > 0  # an RMS error of 0.03 rad (2 epsilon) is more than most lifts can take
    assert strict_settings.physical is not None
    for index in rejected:
        assert not lift_ok(setup_n8.geom, q, modes.modes[index].grounded, strict_settings.physical)
        # only modes cheaper than the chosen one were tried
        assert base.predicted_cost[index] <= strict.predicted_cost[modes.index_of(strict.chosen)] + 1e-9
    assert lift_ok(setup_n8.geom, q, modes.by_number(strict.chosen).grounded, strict_settings.physical)


def test_pruned_and_full_search_agree_under_the_physical_selection(setup_n8) -> None:
    config = setup_n8.scenario.controller
    settings = physical(config, c_s=0.05, constraint_force_weight=0.01)
    for t_k in (3.0, 9.0, 17.0):
        _, _, pruned = decide(setup_n8, settings, t_k)
        _, _, full = decide(setup_n8, dataclasses.replace(settings, exhaustive=True), t_k)
        assert pruned.chosen == full.chosen
        np.testing.assert_array_equal(pruned.admissible, full.admissible)
        np.testing.assert_allclose(pruned.predicted_cost[pruned.admissible], full.predicted_cost[full.admissible],
                                   rtol=0, atol=1e-9)
        assert pruned.friction_use is not None
        assert full.friction_use is not None
        np.testing.assert_allclose(pruned.friction_use[pruned.admissible], full.friction_use[full.admissible],
                                   rtol=1e-9, atol=1e-12)
        predicted = np.isfinite(pruned.predicted_cost)  # the modes the kernel predicted to the end
        for name, flags in pruned.physical_flags().items():
            # a mode the kernel stopped has only what it saw failing; the rest agree flag by flag
            np.testing.assert_array_equal(flags[predicted], full.physical_flags()[name][predicted])
            assert not full.admissible[~flags].any()


def test_the_cost_term_prefers_modes_that_need_less_lateral_force(setup_n8) -> None:
    config = setup_n8.scenario.controller
    conditions = ("load",)
    modes, _, plain = decide(setup_n8, physical(config, physical_conditions=conditions))
    _, _, weighted = decide(setup_n8, physical(config, physical_conditions=conditions, constraint_force_weight=10.0))
    assert plain.friction_use is not None
    assert weighted.friction_use is not None
    use = plain.friction_use
    assert use[modes.index_of(weighted.chosen)] <= use[modes.index_of(plain.chosen)]
    candidates = weighted.admissible & np.isfinite(use)
    total = plain.predicted_cost + 10.0 * use
    assert total[modes.index_of(weighted.chosen)] == pytest.approx(total[candidates].min(), abs=1e-9)


@pytest.mark.parametrize("n", [6, 8, 10, 12])
def test_physical_scenarios_use_the_physical_selection_with_every_condition(n: int) -> None:
    scenario = load_scenario(SCENARIOS / f"physical_n{n}_case2.toml")
    assert scenario.controller.selection == "physical"
    settings = SelectionSettings.from_config(scenario.controller, scenario.pitch)
    assert settings.physical is not None
    assert settings.physical.lift
    assert settings.physical.pitch_pattern == scenario.pitch.pattern == "geometric"
    paper = load_scenario(SCENARIOS / f"paper_n{n}_case2.toml")  # the column beside it in the README
    assert paper.controller.selection == "paper"
    assert SelectionSettings.from_config(paper.controller, paper.pitch).physical is None


def test_events_name_the_modes_each_physical_condition_rejected(tmp_path) -> None:
    from snake_hil.run_modes.kinematic import run_kinematic
    from snake_hil.runs import read_events

    scenario = load_scenario(SCENARIOS / "physical_n8_case2.toml").with_duration(10.0)
    result = run_kinematic(scenario, tmp_path)
    decisions = [e for e in read_events(result.run_dir) if e["event"] in ("mode_switch", "mode_kept")]
    assert len(decisions) == 5
    modes = ModeSet.for_robot(8, lift_limit=True)
    seen: set[str] = set()
    for event in decisions:
        rejected_by = event["rejected_by"]
        assert set(rejected_by) == {"lifted_wheel_slip", "load", "friction", "lift"}
        for name, numbers in rejected_by.items():
            assert event["rejected"][name] == len(numbers)
            assert not set(numbers) & set(event["admissible"])  # a rejected mode is never admissible
            assert set(numbers) <= set(int(m) for m in modes.numbers)
            seen |= {name} if numbers else set()
        assert event["to"] in event["admissible"] or event["kept_because_none_admissible"]
    # over 5 decisions load refuses something on this path; the search stops a mode at its first
    # failing condition and load comes before friction (friction's own rejections: the test above)
    assert "load" in seen
