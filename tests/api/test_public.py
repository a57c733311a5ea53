"""The public API at ``snake_hil``: its names documented and light to import, scenarios changed in
code with the files' validation, whole runs and sweeps giving what the CLI writes."""

from __future__ import annotations

import csv
import inspect
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import snake_hil
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import ScenarioError, load_scenario
from tests.paths import ROOT, SCENARIOS


def test_every_public_name_is_documented() -> None:
    assert sorted(snake_hil.__all__) == sorted(set(snake_hil.__all__))
    for name in snake_hil.__all__:
        value = getattr(snake_hil, name)
        assert inspect.getdoc(value), f"snake_hil.{name} has no docstring"
        if inspect.isclass(value):
            for member, item in vars(value).items():
                if not member.startswith("_") and (inspect.isfunction(item) or isinstance(item, property)):
                    assert inspect.getdoc(item), f"snake_hil.{name}.{member} has no docstring"
    with pytest.raises(AttributeError, match="no attribute 'nonesuch'"):
        _ = snake_hil.nonesuch  # type: ignore[attr-defined]


@pytest.mark.slow
def test_importing_the_package_loads_no_physics_or_numerics() -> None:
    """``import snake_hil`` (as every command and process does) stays light: the API loads on use."""
    code = ("import sys, snake_hil\n"
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'scipy', 'numba', 'pybullet')"
            " or m.startswith('snake_hil.'))\n"
            "print(heavy)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_a_scenario_changed_in_code_is_validated_as_a_file_is() -> None:
    base = snake_hil.Scenario.load(SCENARIOS / "paper_n6_case2.toml")
    changed = base.replace(controller={"K": 3}, run={"seed": 4}, name="mine")
    assert (changed.controller.k, changed.run.seed, changed.name) == (3.0, 4, "mine")
    assert changed.controller.k_r == base.controller.k_r
    assert changed.run.duration == base.run.duration
    again = snake_hil.Scenario.from_toml(changed.to_toml(), "again.toml")
    assert again.to_toml().splitlines()[1:] == changed.to_toml().splitlines()[1:]  # the first line names the source
    with pytest.raises(ScenarioError, match=r"\[controller\] K = -1.0: must be a number > 0"):
        base.replace(controller={"K": -1})
    with pytest.raises(ScenarioError, match=r"\[run\] unknown key 'sed'"):
        base.replace(run={"sed": 1})
    with pytest.raises(ScenarioError, match="a section is given as a table"):
        base.replace(run=4)
    faulty = base.replace(faults=[{"kind": "bus_drop", "at": 1.0, "duration": 0.5}])
    assert [f.kind for f in faulty.faults] == ["bus_drop"]
    assert faulty.faults[0].duration == 0.5
    assert faulty.replace(faults=list(faulty.faults)).faults == faulty.faults  # dataclasses taken as tables
    with pytest.raises(ScenarioError, match="bus_latency needs a value"):
        base.replace(faults=[{"kind": "bus_latency", "at": 1.0, "duration": 0.5}])


def test_run_returns_what_the_cli_writes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from snake_hil.cli import main

    result = snake_hil.run(SCENARIOS / "paper_n6_case2.toml", duration=4.0, out=tmp_path / "api", record=False)
    assert main(["run", str(SCENARIOS / "paper_n6_case2.toml"), "--duration", "4", "--out", str(tmp_path / "cli"),
                 "--no-plots", "--no-recording"]) == 0
    capsys.readouterr()
    cli_dir = next((tmp_path / "cli").iterdir())
    assert (result.run_dir / "log.csv").read_bytes() == (cli_dir / "log.csv").read_bytes()
    summary = json.loads((cli_dir / "summary.json").read_text())
    assert result.max_f == summary["max_f"]
    assert result.mode == "kinematic"
    assert result.completed
    columns, data = read_log(cli_dir)
    assert list(result.log.dtype.names) == columns
    assert np.array_equal(result.log["f_6"], data[:, columns.index("f_6")])
    assert result.log.t[-1] == pytest.approx(3.98)
    assert [e.kind for e in result.events] == [e["event"] for e in read_events(cli_dir)]
    assert result.events_of("mode_switch")
    assert result.ground_truth is None
    assert result.record is None
    with pytest.raises(AttributeError, match=r"nor has summary\.json"):
        _ = result.no_such_key


@pytest.mark.slow
def test_run_of_a_physics_mode_gives_the_ground_truth(tmp_path: Path) -> None:
    result = snake_hil.run(SCENARIOS / "paper_n6_case2.toml", mode="direct", duration=1.0, out=tmp_path,
                           record=False, plots=True)
    truth = result.ground_truth
    assert truth is not None
    assert len(truth) == result.ticks
    assert {"load_2", "slip_6", "touch_3"} <= set(truth.dtype.names or ())
    assert (result.run_dir / "f.png").is_file() or any(p.suffix == ".png" for p in result.run_dir.iterdir())


@pytest.mark.slow
def test_sweep_returns_its_table(tmp_path: Path) -> None:
    base = load_scenario(SCENARIOS / "paper_n6_case1.toml")
    table = snake_hil.sweep([snake_hil.Scenario.load(SCENARIOS / "paper_n6_case1.toml").replace(name="in_code"),
                             SCENARIOS / "paper_n6_case2.toml"], seeds=2, duration=2.0,
                            sets={"controller.K": [1.0, 2.0]}, out=tmp_path, workers=2)
    assert len(table) == table.completed == 2 * 2 * 2
    assert table.failed == 0
    rows = table.rows
    with (table.folder / "sweep.csv").open() as handle:
        assert rows == list(csv.DictReader(handle))
    assert {row["scenario"] for row in rows} == {"in_code", "paper_n6_case2"}
    assert sorted({row["controller.K"] for row in rows}) == ["1.0", "2.0"]
    assert len(table.groups) == 4
    assert all(value is not None for value in table.column("worst_max_f"))
    assert base.name == "paper_n6_case1"
