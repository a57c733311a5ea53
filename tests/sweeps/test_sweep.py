"""Sweeps on this machine's worker processes (and one on a Ray instance): the folder, failures,
Ctrl-C, and no socket opened."""

import csv
import json
from pathlib import Path
from typing import Any

import pytest

from snake_hil.cli import main
from snake_hil.runs import SCENARIO_NAME
from snake_hil.scenario import load_scenario
from snake_hil.sweeps.engine import run_sweep
from snake_hil.sweeps.local_pool import LocalPool
from snake_hil.sweeps.plan import plan_sweep
from snake_hil.sweeps.results import Outcome
from tests.paths import SCENARIOS
from tests.sweeps import hooks

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)

CASE1, CASE2 = str(SCENARIOS / "paper_n6_case1.toml"), str(SCENARIOS / "paper_n6_case2.toml")
PNG = b"\x89PNG\r\n\x1a\n"


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as handle:
        return list(csv.DictReader(handle))


def test_a_sweep_writes_its_table_statistics_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["sweep", CASE1, CASE2, "--seeds", "2", "--mode", "lockstep", "--duration", "1",
                 "--out", str(tmp_path), "--no-recording"])
    printed = capsys.readouterr().out
    assert code == 0, printed
    (folder,) = tmp_path.iterdir()
    assert folder.name.endswith("-sweep")
    assert f"sweep folder: {folder}" in printed
    assert "running on this machine: " in printed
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


def test_a_run_that_raises_or_kills_its_worker_is_recorded_as_failed(pool: LocalPool, tmp_path: Path) -> None:
    plan = plan_sweep([CASE2], 4, "kinematic", 1.0)
    seen: list[tuple[int, Outcome]] = []
    result = run_sweep(plan, tmp_path, pool, runner=hooks.raise_or_crash, plots=False,
                       on_outcome=lambda i, o: seen.append((i, o)))
    assert result.stopped is None
    statuses = [o.status for o in result.outcomes]
    assert statuses == ["completed", "failed", "failed", "completed"]
    assert result.outcomes[1].error == "RuntimeError: injected failure of paper_n6_case2 seed 1"
    assert result.outcomes[2].error == "WorkerDiedError: the worker process running it died (exit code 3)"
    assert sorted(i for i, _ in seen) == [0, 1, 2, 3]
    rows = read_csv(result.folder / "sweep.csv")
    assert [r["status"] for r in rows] == statuses
    assert rows[1]["error"] == "RuntimeError: injected failure of paper_n6_case2 seed 1"
    assert rows[1]["worst_max_f"] == ""
    assert rows[0]["worst_max_f"] != ""
    (group,) = json.loads((result.folder / "sweep.json").read_text())["groups"]
    assert (group["count"], group["completed"], group["failed"], group["worst_max_f"]["count"]) == (4, 2, 2, 2)


def test_ctrl_c_cancels_the_rest_and_still_writes_the_table(pool: LocalPool, tmp_path: Path) -> None:
    plan = plan_sweep([CASE1], 5, "kinematic", 1.0)

    def interrupt(_index: int, _outcome: Any) -> None:
        raise KeyboardInterrupt  # what Ctrl-C raises in the waiting driver

    result = run_sweep(plan, tmp_path, pool, runner=hooks.slow_after_seed_0, on_outcome=interrupt)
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
    from snake_hil.sweeps.engine import RunTask, execute

    seen: list[bool] = []

    def probe(*_args: Any) -> Any:
        seen.append(snake_hil.loop.RECORD_IN_PROCESS)
        raise RuntimeError("probed")

    (spec,) = plan_sweep([CASE2], 1, "kinematic", 1.0).runs
    outcome = execute(RunTask(spec, "kinematic", str(tmp_path), probe))
    assert outcome.error == "RuntimeError: probed"
    assert seen == [True]
    assert snake_hil.loop.RECORD_IN_PROCESS is False


def test_a_local_sweep_listens_on_no_socket_and_leaves_nothing_in_the_temp_dir(tmp_path: Path) -> None:
    """Issue 31 item 1: a local sweep on Ray listened on every interface (GCS, raylet, workers) and
    left its session folder in the temp dir. While its runs run, the sweep's whole process tree
    has no listening socket at all; afterwards the temp dir it was given is empty."""
    import os
    import subprocess
    import sys
    import time

    from tests.sweeps.sockets import listening, process_tree

    temp = tmp_path / "tmp"
    temp.mkdir()
    out = tmp_path / "out"
    env = {**os.environ, "TMPDIR": str(temp)}
    process = subprocess.Popen([sys.executable, "-m", "snake_hil.cli", "sweep", CASE2, "--seeds", "2", "--mode",
                                "lockstep", "--duration", "3", "--workers", "2", "--no-plots", "--no-recording",
                                "--out", str(out)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        seen: list[tuple[str, str, int]] = []
        looked_at: set[int] = set()  # every process of the tree seen while the runs ran
        deadline = time.monotonic() + 120  # a bound on a stuck start, not a timing assertion
        while process.poll() is None and time.monotonic() < deadline:
            running = list(out.glob("*-sweep/runs/*/*/log.csv"))  # a run is under way: its worker exists
            tree = process_tree(process.pid)
            seen += listening(tree)
            if running:
                looked_at |= tree - {process.pid}
            time.sleep(0.02)
        assert len(looked_at) >= 2, f"the sweep's two workers were not both seen running: {looked_at}"
        assert seen == [], seen
        printed = process.communicate(timeout=120)[0].decode()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, printed
    assert "running on this machine: 2 worker process(es), no network" in printed
    assert "2 runs in" in printed
    assert "2 completed" in printed
    assert list(temp.iterdir()) == []


def test_a_ray_cluster_runs_the_same_tasks_and_records_what_failed(tmp_path: Path) -> None:
    """The cluster backend (--address), on a private local Ray instance: the same tasks, the same
    outcomes as on the local pool."""
    import shutil
    import tempfile

    from snake_hil.sweeps.ray_cluster import RayCluster

    plan = plan_sweep([CASE2], 4, "kinematic", 1.0)
    # a short folder of its own: Ray's socket paths must fit 107 bytes, the test's temp dir is longer
    session = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
    try:
        with RayCluster(None, local_for_tests=2, temp_dir=session) as cluster:
            assert cluster.cpus == 2
            result = run_sweep(plan, tmp_path, cluster, runner=hooks.raise_or_crash, plots=False)
    finally:
        shutil.rmtree(session, ignore_errors=True)
    assert [o.status for o in result.outcomes] == ["completed", "failed", "failed", "completed"]
    assert result.outcomes[1].error == "RuntimeError: injected failure of paper_n6_case2 seed 1"
    assert "WorkerCrashedError" in result.outcomes[2].error or "died" in result.outcomes[2].error
    assert json.loads((result.folder / "sweep.json").read_text())["sweep"]["backend"].startswith("ray ")
