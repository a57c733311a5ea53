"""Sweeps on a real local Ray instance (one per test session): the folder, failures, Ctrl-C."""

import csv
import json
from pathlib import Path
from typing import Any

import pytest

from snake_hil.cli import main
from snake_hil.runs import SCENARIO_NAME
from snake_hil.scenario import load_scenario
from snake_hil.sweep.engine import Cluster, run_sweep
from snake_hil.sweep.plan import plan_sweep
from snake_hil.sweep.results import Outcome
from tests.paths import SCENARIOS
from tests.sweep import hooks

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)

CASE1, CASE2 = str(SCENARIOS / "paper_n6_case1.toml"), str(SCENARIOS / "paper_n6_case2.toml")
PNG = b"\x89PNG\r\n\x1a\n"


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def test_a_sweep_writes_its_table_statistics_and_figures(ray_cluster: Cluster, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sweep", CASE1, CASE2, "--seeds", "2", "--mode", "lockstep", "--duration", "1",
                 "--out", str(tmp_path), "--no-recording"])
    printed = capsys.readouterr().out
    assert code == 0, printed
    (folder,) = tmp_path.iterdir()
    assert folder.name.endswith("-sweep")
    assert f"sweep folder: {folder}" in printed
    assert "Case 2 / Case 1" in printed

    rows = read_csv(folder / "sweep.csv")
    assert len(rows) == 4
    assert [(r["scenario"], r["seed"], r["case"]) for r in rows] == [
        ("paper_n6_case1", "0", "1"), ("paper_n6_case1", "1", "1"), ("paper_n6_case2", "0", "2"),
        ("paper_n6_case2", "1", "2")]
    for row in rows:
        assert (row["status"], row["completed"], row["error"], row["mode"], row["n"]) == (
            "completed", "true", "", "lockstep", "6")
        assert 0 < float(row["mean_f"]) <= float(row["worst_max_f"]) < 0.1
        run_dir = Path(row["run_dir"])
        assert run_dir.parent.parent == folder / "runs"
        summary = json.loads((run_dir / "summary.json").read_text())
        assert float(row["worst_max_f"]) == pytest.approx(max(summary["max_f"]))
        assert (run_dir / "log.csv").exists()
        assert not (run_dir / "run.mcap").exists()  # --no-recording reached the run
        # the seed reached the run: its resolved scenario says so, and it changed the physics run
        assert load_scenario(run_dir / SCENARIO_NAME).run.seed == int(row["seed"])
        assert summary["draw"]["seed"] == int(row["seed"])
    for case in ("1", "2"):
        seed0, seed1 = (float(r["worst_max_f"]) for r in rows if r["case"] == case)
        assert seed0 != seed1  # different seeds, different runs

    document = json.loads((folder / "sweep.json").read_text())
    assert document["sweep"]["runs"] == 4
    assert document["sweep"]["completed"] == 4
    groups = document["groups"]
    assert [(g["scenario"], g["count"], g["failed"]) for g in groups] == [("paper_n6_case1", 2, 0),
                                                                          ("paper_n6_case2", 2, 0)]
    for group, case in zip(groups, ("1", "2"), strict=True):
        values = [float(r["worst_max_f"]) for r in rows if r["case"] == case]
        stats = group["worst_max_f"]
        assert stats["mean"] == pytest.approx(sum(values) / 2)
        assert stats["std"] == pytest.approx(abs(values[0] - values[1]) / 2**0.5)
        low, high = stats["ci95"]  # the csv has 9 significant digits
        assert min(values) - 1e-9 <= low <= stats["mean"] <= high <= max(values) + 1e-9
    (ratio,) = document["ratios"]
    means = [g["worst_max_f"]["mean"] for g in groups]
    assert (ratio["n"], ratio["case1"], ratio["case2"]) == (6, "paper_n6_case1", "paper_n6_case2")
    assert ratio["ratio"] == pytest.approx(means[1] / means[0])
    low, high = ratio["ci95"]
    assert low <= ratio["ratio"] <= high
    assert low < high

    for name in ("worst_max_f.png", "ratio.png"):
        png = folder / name
        assert png.read_bytes()[:8] == PNG, name
        assert png.stat().st_size > 10_000, name


def test_a_run_that_raises_or_kills_its_worker_is_recorded_as_failed(ray_cluster: Cluster, tmp_path: Path) -> None:
    plan = plan_sweep([CASE2], 4, "kinematic", 1.0)
    seen: list[tuple[int, Outcome]] = []
    result = run_sweep(plan, tmp_path, runner=hooks.raise_or_crash, plots=False,
                       on_outcome=lambda i, o: seen.append((i, o)))
    assert result.stopped is None
    statuses = [o.status for o in result.outcomes]
    assert statuses == ["completed", "failed", "failed", "completed"]
    assert result.outcomes[1].error == "RuntimeError: injected failure of paper_n6_case2 seed 1"
    assert "WorkerCrashedError" in result.outcomes[2].error or "died" in result.outcomes[2].error
    assert sorted(i for i, _ in seen) == [0, 1, 2, 3]
    rows = read_csv(result.folder / "sweep.csv")
    assert [r["status"] for r in rows] == statuses
    assert rows[1]["error"] == "RuntimeError: injected failure of paper_n6_case2 seed 1"
    assert rows[1]["worst_max_f"] == ""
    assert rows[0]["worst_max_f"] != ""
    (group,) = json.loads((result.folder / "sweep.json").read_text())["groups"]
    assert (group["count"], group["completed"], group["failed"], group["worst_max_f"]["count"]) == (4, 2, 2, 2)


def test_ctrl_c_cancels_the_rest_and_still_writes_the_table(ray_cluster: Cluster, tmp_path: Path) -> None:
    plan = plan_sweep([CASE1], 5, "kinematic", 1.0)

    def interrupt(_index: int, _outcome: Any) -> None:
        raise KeyboardInterrupt  # what Ctrl-C raises in the waiting driver

    result = run_sweep(plan, tmp_path, runner=hooks.slow_after_seed_0, on_outcome=interrupt)
    assert result.stopped == "interrupted"
    # the waiting runs would have completed had they been waited for: they were cancelled instead
    assert [o.status for o in result.outcomes] == ["completed"] + ["cancelled"] * 4
    rows = read_csv(result.folder / "sweep.csv")
    assert [r["status"] for r in rows] == ["completed"] + ["cancelled"] * 4
    document = json.loads((result.folder / "sweep.json").read_text())
    assert document["sweep"]["stopped"] == "interrupted"
    assert (document["sweep"]["completed"], document["sweep"]["cancelled"]) == (1, 4)
    assert (result.folder / "worst_max_f.png").read_bytes()[:8] == PNG


def test_a_sweeps_runs_write_their_recording_in_their_own_process(tmp_path: Path) -> None:
    """A sweep's workers keep every core busy: its runs record without a recorder process beside
    them (snake_hil.loop.recording_in_process), and the setting is the run's only."""
    import snake_hil.loop
    from snake_hil.sweep.engine import RunTask, execute

    seen: list[bool] = []

    def probe(*_args: Any) -> Any:
        seen.append(snake_hil.loop.RECORD_IN_PROCESS)
        raise RuntimeError("probed")

    (spec,) = plan_sweep([CASE2], 1, "kinematic", 1.0).runs
    outcome = execute(RunTask(spec, "kinematic", str(tmp_path), probe))
    assert outcome.error == "RuntimeError: probed"
    assert seen == [True]
    assert snake_hil.loop.RECORD_IN_PROCESS is False
