"""Scenario loading: the shipped files load; bad input is rejected naming file, key and value."""

import contextlib
import dataclasses
import math
from pathlib import Path

import pytest

from snake_hil.reference.placement import PlacementError
from snake_hil.scenario import (
    MAX_LINKS,
    MAX_PATH_NODES,
    MAX_TABLE_ROWS,
    MAX_TICKS,
    SECTIONS,
    ScenarioError,
    load_scenario,
    run_sizes,
    scenario_from_dict,
    scenario_to_toml,
)
from snake_hil.scenario.faults import FaultSpec
from snake_hil.wire.wiring import WiringError, load_wiring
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
        ("spec = 1\nx = " + "[" * 100_000 + "\n", "not valid TOML: arrays or tables nested too deep"),  # issue 31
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


# --- bad input found by probing the CLI: one clear ScenarioError, before anything is built -------------------

BASE = 'spec = 1\nname = "probe"\n'


def load_text(tmp_path: Path, text: str | bytes) -> object:
    path = tmp_path / "probe.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return load_scenario(path)


def rejected(tmp_path: Path, text: str | bytes) -> str:
    """The one-line message of the ScenarioError that loading ``text`` raises."""
    with pytest.raises(ScenarioError) as info:
        load_text(tmp_path, text)
    message = str(info.value)
    assert message.startswith(str(tmp_path / "probe.toml") + ": ")
    assert "\n" not in message
    return message


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIOS.glob("*.toml")))
def test_every_shipped_scenario_still_loads_and_its_sizes_are_within_limits(name: str) -> None:
    scenario = load_scenario(SCENARIOS / f"{name}.toml")
    sizes = run_sizes(scenario)
    assert sizes.ticks <= MAX_TICKS
    assert sizes.table_rows <= MAX_TABLE_ROWS
    assert sizes.path_nodes <= MAX_PATH_NODES


@pytest.mark.parametrize("n", [17, 40, 1000, 2**62])
def test_robot_n_is_bounded_before_modes_are_enumerated(tmp_path: Path, n: int) -> None:
    message = rejected(tmp_path, BASE + f"[robot]\nn = {n}\n")
    assert f"[robot] n = {n}: must be 4..{MAX_LINKS} (modes grow as 2^(n-1)" in message


def test_robot_n_lower_bound_and_the_largest_robot(tmp_path: Path) -> None:
    assert "[robot] n = 3: must be 4..16" in rejected(tmp_path, BASE + "[robot]\nn = 3\n")
    scenario = load_text(tmp_path, BASE + "[robot]\nn = 16\n[controller]\ncase = 1\n")
    assert scenario.robot.n == MAX_LINKS == 16  # type: ignore[attr-defined]
    # Case 2 over all 32,647 modes at the default prediction step: the pruned search makes it real-time
    scenario = load_text(tmp_path, BASE + "[robot]\nn = 16\n")
    assert scenario.controller.case == 2  # type: ignore[attr-defined]
    assert not scenario.controller.lift_limit  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("[robot]\nn = 6\n[reference]\ntable_dt = 1e-6\n",
         "[reference] table_dt = 1e-06 with [run] duration = 100.0 and [controller] switch_period = 2.0: "
         "the reference table would have 102,000,001 rows (limit 100,000)"),
        ("[robot]\nn = 6\n[run]\ncontrol_rate = 2000.0\nduration = 60.0\n",
         "[run] control_rate = 2000.0 (table_dt unset: one row per control period) with [run] duration = 60.0 "
         "and [controller] switch_period = 2.0: the reference table would have 124,001 rows (limit 100,000)"),
        ("[robot]\nn = 6\n[run]\nduration = 1e300\n",
         "[run] duration = 1e+300 with [run] control_rate = 50.0: the run would have 5e+301 control ticks "
         "(limit 500,000)"),
        ("[robot]\nn = 6\n[reference]\nspeed = 1e6\n", "[reference] speed = 1000000.0: must be <= 1.0 m/s"),
        ("[robot]\nn = 6\nl_f = 1e6\n", "[robot] l_f = 1000000.0: must be <= 1.0 m"),
        ("[robot]\nn = 6\nl_b = 2.0\n", "[robot] l_b = 2.0: must be <= 1.0 m"),
        ("[robot]\nn = 6\nl_w = 1.5\n", "[robot] l_w = 1.5: must be <= 1.0 m"),
        ("[robot]\nn = 6\nl_f = 0.9\nl_b = 0.9\nl_g = 1.2\n", "[robot] l_g = 1.2: must be <= 1.0 m"),
        ("[robot]\nn = 4\nlink_masses = [1.0, 2.0, 1e6, 1.0]\n", "[robot] link_masses = "),
        ("[robot]\nn = 6\n[reference]\nspeed = 1.0\n[run]\nduration = 1000.0\n",
         "[reference] speed = 1.0 with [run] duration = 1000.0 and [controller] switch_period = 2.0: "
         "the serpenoid path would be 1,005.3 m long"),
        ('[robot]\nn = 6\n[reference]\npath = "points"\npoints = [[0, 0], [900, 0], [900, 900], [0, 900]]\n',
         "[reference] points: the path would have 5,400,001 nodes"),
        ("[robot]\nn = 6\n[plant]\ntime_step = 1e-7\n",
         "[plant] time_step = 1e-07 with [run] duration = 100.0 and [run] control_rate = 50.0: "
         "the physics would take 1,000,000,000 steps (limit 10,000,000)"),
        ("[robot]\nn = 6\n[controller]\nprediction_dt = 1e-7\n",
         "[robot] n = 6 with [controller] case = 2, lift_limit = false, prediction_dt = 1e-07 and switch_period = 2.0: "
         "each mode decision would predict 16 modes at 40,000,001 samples (3,840,000,096 link-samples"),
        ("[robot]\nn = 16\n[controller]\nprediction_dt = 0.05\n",
         "[robot] n = 16 with [controller] case = 2, lift_limit = false, prediction_dt = 0.05 and switch_period = 2.0: "
         "each mode decision would predict 32,647 modes at 81 samples (42,310,512 link-samples, about 127 MB; "
         "limit 20,000,000); set lift_limit = true"),
        ("[robot]\nn = 6\n[plant]\nsolver_iterations = 9223372036854775807\n",
         "[plant] solver_iterations = 9223372036854775807: must be <= 1,000"),
        ("[robot]\nn = 6\n[reference]\nperiod = 1e6\n", "[reference] period = 1000000.0: must be <= 100.0 1/m"),
        ("[robot]\nn = 6\n[reference]\nalpha = 10.0\n", "[reference] alpha = 10.0: must be in [-pi, pi]"),
        ("[robot]\nn = 6\n[reference]\nx0 = 1e12\n", "[reference] x0 = 1000000000000.0: must be in [-1000, 1000] m"),
        ('[robot]\nn = 6\n[reference]\npath = "points"\npoints = [[0, 0], [1, 0], [1e9, 1]]\n',
         "[reference] points[2] = [1000000000.0, 1.0]: coordinates must be in [-1000, 1000] m"),
        ("[robot]\nn = 6\n[run]\ncontrol_rate = 0.1\n",
         "[run] control_rate = 0.1: the control period (10.0 s) must not exceed [controller] switch_period = 2.0"),
    ],
)
def test_sizes_and_absurd_values_are_rejected_before_anything_is_built(
    tmp_path: Path, body: str, expected: str
) -> None:
    assert expected in rejected(tmp_path, BASE + body)


def test_run_sizes_match_what_prepare_builds() -> None:
    from snake_hil.run_setup import prepare

    serpenoid = load_scenario(SCENARIOS / "paper_n8_case2.toml").with_duration(7.3)
    points = scenario_from_dict(
        {"spec": 1, "robot": {"n": 6}, "run": {"duration": 5.0},
         "reference": {"path": "points", "table_dt": 0.03, "points": [[0, 0], [0.5, 0.1], [1.2, -0.2], [2.0, 0.0]]}},
    )
    for scenario in (serpenoid, points):
        setup = prepare(scenario)
        sizes = run_sizes(scenario)
        assert sizes.table_rows == len(setup.reference.posture.t)
        assert sizes.path_nodes == len(setup.path.s_nodes)
        assert sizes.ticks == scenario.run.ticks


@pytest.mark.parametrize("duration", [1e300, math.inf, math.nan, -1.0, 0.0])
def test_with_duration_revalidates(duration: float) -> None:
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml")
    with pytest.raises(ScenarioError) as info:
        scenario.with_duration(duration)
    message = str(info.value)
    assert message.startswith(str(SCENARIOS / "paper_n6_case2.toml") + ": [run] duration = ")
    assert "(--duration)" in message
    assert scenario.with_duration(30.0).run.ticks == 1500


@pytest.mark.parametrize("target", ["scenario", "wiring"])
def test_non_utf8_files_are_rejected(tmp_path: Path, target: str) -> None:
    text = b'spec = 1\nname = "caf\xe9"\n[robot]\nn = 6\n'
    if target == "scenario":
        assert "probe.toml: not UTF-8 text (" in rejected(tmp_path, text)
    else:
        path = tmp_path / "bus.toml"
        path.write_bytes(text)
        with pytest.raises(WiringError, match=r"bus\.toml: not UTF-8 text \("):
            load_wiring(path)


@pytest.mark.parametrize("section", ["robot", "reference", "controller", "run", "pitch", "plant", "safety"])
@pytest.mark.parametrize("value", ["5", '"x"', "[1, 2]", "true"])
def test_sections_that_are_not_tables(tmp_path: Path, section: str, value: str) -> None:
    robot = "" if section == "robot" else "[robot]\nn = 6\n"
    text = BASE + f"{section} = {value}\n" + robot
    shown = {"5": "5", '"x"': "'x'", "[1, 2]": "[1, 2]", "true": "True"}[value]
    assert f"probe.toml: [{section}] must be a table, got {shown}" in rejected(tmp_path, text)


@pytest.mark.parametrize(
    ("faults", "expected"),
    [
        ("faults = [5]\n", "[faults #1] must be a table, got 5"),
        ('faults = [{kind = "bus_drop", at = 1.0, duration = 0.5}, "x"]\n', "[faults #2] must be a table, got 'x'"),
        ("faults = 5\n", "faults = 5: must be an array of tables ([[faults]])"),
        ('faults = {kind = "bus_drop"}\n', "faults = {'kind': 'bus_drop'}: must be an array of tables"),
    ],
)
def test_fault_entries_that_are_not_tables(tmp_path: Path, faults: str, expected: str) -> None:
    assert expected in rejected(tmp_path, BASE + faults + "[robot]\nn = 6\n")


@pytest.mark.slow
def test_any_wrong_value_anywhere_gives_a_scenario_error(tmp_path: Path) -> None:
    """Every key of every section with values of every TOML type: ScenarioError or a valid scenario."""
    values = ["5", "-5", "0", "9223372036854775807", "1.5", "-1e308", "1e308", "nan", "inf", "true", '"x"', '""',
              "[]", "[1, 2]", '[[1, 2], [3, "a"]]', "[[0, 0], [0, 0], [1, 1]]", "{a = 1}", "1979-05-27"]
    sections: dict[str, list[str]] = {
        section: [f.metadata.get("key", f.name) for f in dataclasses.fields(cls) if f.init]
        for section, cls in SECTIONS.items()
    }
    sections["faults"] = [f.name for f in dataclasses.fields(FaultSpec)]
    count = 0
    for section, keys in sections.items():
        for key in keys:
            for value in values:
                if section == "faults":
                    text = BASE + f'[robot]\nn = 6\n[[faults]]\nkind = "bus_drop"\nduration = 1.0\n{key} = {value}\n'
                    text = text.replace('kind = "bus_drop"\n', "", 1) if key == "kind" else text
                    text = text.replace("duration = 1.0\n", "", 1) if key == "duration" else text
                else:
                    robot = "" if section == "robot" else "[robot]\nn = 6\n"
                    extra = "n = 6\n" if section == "robot" and key != "n" else ""
                    text = BASE + robot + f"[{section}]\n{extra}{key} = {value}\n"
                path = tmp_path / "fuzz.toml"
                path.write_text(text)
                messages: list[str] = []
                try:
                    load_scenario(path)
                except ScenarioError as err:
                    messages.append(str(err))
                assert all("\n" not in m and m.startswith(str(path)) for m in messages), (text, messages)
                count += 1
    assert count > 500
    for top in ("spec", "name", "description"):
        for value in values:
            (tmp_path / "fuzz.toml").write_text(f"{top} = {value}\n" + ("spec = 1\n" if top != "spec" else "")
                                                + "[robot]\nn = 6\n")
            with contextlib.suppress(ScenarioError):
                load_scenario(tmp_path / "fuzz.toml")


def test_duplicate_consecutive_points_name_the_indices(tmp_path: Path) -> None:
    text = BASE + '[robot]\nn = 6\n[reference]\npath = "points"\npoints = [[0, 0], [1, 0], [1.0, 0.0], [2, 1]]\n'
    message = rejected(tmp_path, text)
    assert "[reference] points[2] = [1.0, 0.0]: repeats points[1]; consecutive points must differ" in message
    text = BASE + '[robot]\nn = 6\n[reference]\npath = "points"\npoints = [[0, 0], [1, 0, 3], [2, 1]]\n'
    assert "[reference] points[1] = [1.0, 0.0, 3.0]: every point must be [x, y]" in rejected(tmp_path, text)


def test_a_path_that_folds_back_is_a_placement_error(tmp_path: Path) -> None:
    from snake_hil.run_setup import prepare

    text = BASE + '[robot]\nn = 4\n[reference]\npath = "points"\npoints = [[0, 0], [2, 0], [0, 0]]\n'
    scenario = load_text(tmp_path, text)
    with pytest.raises(PlacementError, match="cusp"):
        prepare(scenario)  # type: ignore[arg-type]


def test_head_start_beyond_the_end_of_the_path(tmp_path: Path) -> None:
    from snake_hil.run_setup import prepare

    points = ", ".join(f"[{x}, {0.1 * (x % 2)}]" for x in range(21))  # a 20 m zigzag
    text = BASE + f'[robot]\nn = 6\n[reference]\npath = "points"\nhead_start = 100.0\npoints = [{points}]\n'
    scenario = load_text(tmp_path, text)
    with pytest.raises(PlacementError) as info:
        prepare(scenario)  # type: ignore[arg-type]
    message = str(info.value)
    assert "the head starts beyond the end of the path: head arc length 100.0000 m at t = 0" in message
    assert "t = -" not in message


@pytest.mark.parametrize("length", [101, 300])
def test_long_names_are_rejected(tmp_path: Path, length: int) -> None:
    message = rejected(tmp_path, f'spec = 1\nname = "{"a" * length}"\n[robot]\nn = 6\n')
    assert "name = 'aaaa" in message
    assert f"({length} characters): must be 1..100 characters: letters, digits, '_', '.' and '-'" in message
    assert len(message) < 400


@pytest.mark.parametrize("name", ["a b", "x/y", "é", "..", ".hidden", "a:b", "a*b"])
def test_names_must_be_safe_folder_names(tmp_path: Path, name: str) -> None:
    assert "name = " in rejected(tmp_path, f'spec = 1\nname = "{name}"\n[robot]\nn = 6\n')


def test_names_of_word_characters_dots_and_dashes_are_fine(tmp_path: Path) -> None:
    for name in ["paper_n6_case2", "a", "v1.2-test_B", "x" * 100]:
        assert load_text(tmp_path, f'spec = 1\nname = "{name}"\n[robot]\nn = 6\n').name == name  # type: ignore[attr-defined]


@pytest.mark.parametrize("spec", ["1.0", "true", '"1"', "[1]"])
def test_spec_must_be_the_integer_1(tmp_path: Path, spec: str) -> None:
    shown = {"1.0": "1.0", "true": "True", '"1"': "'1'", "[1]": "[1]"}[spec]
    assert f"spec = {shown}: this version reads spec = 1" in rejected(tmp_path, f"spec = {spec}\n[robot]\nn = 6\n")
