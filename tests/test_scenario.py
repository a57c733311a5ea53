"""Scenario loading: the shipped files load; bad input is rejected naming file, key and value."""

from pathlib import Path

import pytest

from snake_hil.scenario import ScenarioError, load_scenario, scenario_to_toml
from tests.paths import SCENARIOS

PAPER = ["paper_n6_case1", "paper_n6_case2", "paper_n8_case1", "paper_n8_case2"]


@pytest.mark.parametrize("name", PAPER)
def test_paper_scenarios_load_with_paper_parameters(name: str) -> None:
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    assert scenario.name == name
    assert scenario.run.duration == 100.0
    assert scenario.robot.l_f == scenario.robot.l_b == scenario.robot.l_g == 0.088
    assert scenario.robot.l_w == 0.043
    assert (scenario.controller.k, scenario.controller.k_r, scenario.controller.switch_period) == (2.0, 1.0, 2.0)
    assert scenario.reference.alpha == 1.0
    assert scenario.reference.period == 1.5
    assert scenario.reference.speed == 0.0075
    assert scenario.controller.case == int(name[-1])
    assert scenario.robot.n == int(name[7])
    if name == "paper_n8_case2":
        assert scenario.controller.lift_limit


def test_resolved_toml_round_trips(tmp_path: Path) -> None:
    original = load_scenario(SCENARIOS / "paper_n8_case2.toml")
    resolved = tmp_path / "resolved.toml"
    resolved.write_text(scenario_to_toml(original))
    again = load_scenario(resolved)
    assert again.robot == original.robot
    assert again.reference == original.reference
    assert again.controller == original.controller
    assert again.run == original.run


def write(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text("spec = 1\n[robot]\nn = 6\n" + body)
    return path


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("[controller]\nKr = 1.0\n", "[controller] unknown key 'Kr' (= 1.0)"),
        ("[controller]\nK = -2.0\n", "[controller] K = -2.0: must be a number > 0"),
        ("[controller]\ncase = 3\n", "[controller] case = 3: must be one of [1, 2]"),
        ("[controller]\ncase = \"two\"\n", "[controller] case = 'two': must be an integer"),
        ("[controller]\nlift_limit = 1\n", "[controller] lift_limit = 1: must be true or false"),
        ("[controller]\nfixed_mode = 17\ncase = 1\n", "[controller] fixed_mode = 17: no such mode for n = 6"),
        ("[run]\nduration = 0\n", "[run] duration = 0.0: must be a number > 0"),
        ("[run]\ncontrol_rate = \"fast\"\n", "[run] control_rate = 'fast': must be a number"),
        ("[reference]\npath = \"spiral\"\n", "[reference] path = 'spiral': must be one of"),
        ("[reference]\npoints = [[0, 0], [1, 1], [2, 0]]\n", "[reference] points = "),
        ("[reference]\npath = \"points\"\npoints = [[0, 0], [1, 1]]\n", "needs at least 3 points"),
        ("[robot2]\nn = 6\n", "unknown key 'robot2'"),
    ],
)
def test_bad_values_are_rejected_with_file_key_and_value(tmp_path: Path, body: str, expected: str) -> None:
    path = write(tmp_path, body)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(str(path))
    assert expected in message


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[robot]\nn = 6\n", "missing key 'spec'"),
        ("spec = 1\n[robot\n", "not valid TOML"),
        ("spec = 2\n[robot]\nn = 6\n", "spec = 2"),
        ("spec = 1\n", "n is required"),
        (None, "cannot read"),
    ],
)
def test_unreadable_or_incomplete_files(tmp_path: Path, text: str | None, expected: str) -> None:
    path = tmp_path / "scenario.toml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ScenarioError, match=expected):
        load_scenario(path)
