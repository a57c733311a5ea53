"""What a sweep runs, and what it refuses before anything starts (no Ray needed)."""

from pathlib import Path

import pytest

from snake_hil.cli import main
from snake_hil.scenario import scenario_from_dict
from snake_hil.sweeps import SweepError
from snake_hil.sweeps.plan import parse_set, plan_sweep
from tests.paths import SCENARIOS

CASE1, CASE2 = str(SCENARIOS / "paper_n6_case1.toml"), str(SCENARIOS / "paper_n6_case2.toml")


@pytest.mark.parametrize(("text", "values"), [
    ("controller.K=1.0,2.0", (1.0, 2.0)),
    ('pitch.pattern="table1","geometric"', ("table1", "geometric")),
    ("pitch.pattern=table1, geometric", ("table1", "geometric")),  # plain words may go unquoted
    ("randomize.wheel_friction=[0.9, 1.0],[1.0, 1.1]", ([0.9, 1.0], [1.0, 1.1])),
    ("controller.lift_limit=true,false", (True, False)),
    ('reference.path="points"', ("points",)),
])
def test_set_values_are_toml_literals(text: str, values: tuple[object, ...]) -> None:
    assert parse_set(text).values == values


def test_the_runs_are_the_cartesian_product_and_carry_their_seed() -> None:
    plan = plan_sweep([CASE1, CASE2], 3, "kinematic", 1.0, ["controller.K=1.0,2.0", "controller.K_r=0.5,1,2"])
    assert len(plan.variants) == 2 * 2 * 3
    runs = plan.runs
    assert len(runs) == 2 * 2 * 3 * 3
    assert [r.seed for r in runs[:4]] == [0, 1, 2, 0]
    settings = {v.settings for v in plan.variants if v.name == "paper_n6_case2"}
    assert len(settings) == 6
    last = runs[-1]
    assert last.variant.settings == (("controller.K", 2.0), ("controller.K_r", 2))
    scenario = scenario_from_dict(last.variant.run_data(last.seed), last.variant.source)
    assert (scenario.run.seed, scenario.run.duration) == (2, 1.0)
    assert (scenario.controller.k, scenario.controller.k_r) == (2.0, 2.0)
    assert len({r.folder_name for r in runs}) == len(runs)


@pytest.mark.parametrize(("args", "named"), [
    (["--set", "control.K=1,2"], "unknown section [control]"),
    (["--set", "controller.Kp=1,2"], "unknown key [controller] 'Kp'"),
    (["--set", 'controller.K=1.0,"fast"'], "[controller] K = 'fast': must be a number (--set controller.K=fast)"),
    (["--set", "controller.K=1.0,-2.0"], "[controller] K = -2.0"),
    (["--set", "controller.case=1,3"], "[controller] case = 3"),
    (["--set", "controller.K"], "--set controller.K: expected section.key=v1,v2"),
    (["--set", "controller.K=1,,2"], "--set controller.K=1,,2: values must be a comma-separated list of TOML"),
    (["--set", "controller.K=1,1.0"], "the value 1.0 is given twice"),
    (["--set", "run.seed=1,2"], "the seeds come from --seeds"),
    (["--set", "controller.K=1", "--set", "controller.K=2"], "--set controller.K is given twice"),
    (["--set", "reference.alpha=1.0,2.5"], "too tightly curved) (--set reference.alpha=2.5)"),  # prepare refuses it
    (["--seeds", "0"], "--seeds 0: must be an integer"),
    (["--duration", "-1"], "--duration -1.0"),
    (["--workers", "0"], "--workers 0"),
    (["--set", "controller.K=" + "[" * 5000], "...: values nested too deep"),
    # issue 31 item 8: refused from a file, not from --set; the runs then fought over port 1520
    (["--set", 'reference.path="live"'], '[reference] path = "live" (--set reference.path=live): a sweep compares'),
])
def test_bad_input_is_refused_before_anything_starts(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                     args: list[str], named: str) -> None:
    out = tmp_path / "out"
    argv = ["sweep", CASE1, CASE2, "--seeds", "2", "--mode", "kinematic", "--out", str(out), *args]
    if "--seeds" in args:
        del argv[3:5]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("snake-hil: error: ")
    assert named in err
    assert "\n" not in err
    assert not out.exists()  # no sweep folder, no Ray


def test_bad_scenario_files_and_modes_are_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('spec = 1\nname = "bad"\n[robot]\nn = 6\n[controller]\nK = "x"\n')
    out = tmp_path / "out"
    assert main(["sweep", CASE1, str(bad), "--seeds", "1", "--out", str(out)]) == 2
    assert f"{bad}: [controller] K = 'x': must be a number" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "missing.toml"), "--seeds", "1", "--out", str(out)]) == 2
    assert "missing.toml: cannot read scenario file" in capsys.readouterr().err
    assert main(["sweep", CASE1, CASE1, "--seeds", "1", "--out", str(out)]) == 2
    assert "also the name of" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["sweep", CASE1, "--seeds", "1", "--mode", "teleport", "--out", str(out)])
    assert exit_.value.code == 2
    assert "invalid choice: 'teleport'" in capsys.readouterr().err
    with pytest.raises(SweepError, match="runs against a robot on the wire"):
        plan_sweep([CASE1], 1, "robot")
    assert not out.exists()


def test_help_shows_a_local_and_a_cluster_example(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    text = capsys.readouterr().out
    assert "local (worker processes of its own, one run per core, no network" in text
    assert "--address auto" in text
    assert "--address ray://HEAD:10001" in text


def test_more_workers_than_cores_is_refused_in_one_line(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """Issue 31 item 1: --workers 100 on 2 cores started "100 CPU(s)"."""
    import os

    cores = os.cpu_count() or 1
    code = main(["sweep", str(SCENARIOS / "paper_n6_case2.toml"), "--seeds", "1", "--mode", "kinematic",
                 "--workers", str(cores + 98), "--out", str(tmp_path / "out")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"snake-hil: error: --workers {cores + 98}: must be 1..{cores}, the cores of this machine "
                   "(a run needs one)"]
    assert not (tmp_path / "out").exists()
