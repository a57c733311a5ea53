"""A sweep's runs as independent tasks: run every task on a backend, collect every outcome, write the folder.

Each run is one independent task (one CPU, no retries): the worker rebuilds the run's scenario from
its variant's data and seed, prepares it, runs it with the registry's mode (no figures), writes its
run folder under ``<sweep>/runs/`` and sends back an :class:`~snake_hil.sweeps.results.Outcome` --
a few summary numbers. A task that raises is recorded as ``failed`` with its error (type and
message); so is a task whose worker process dies. Ctrl-C (or SIGTERM) cancels what has not finished
(a running run gets KeyboardInterrupt and still closes its run folder), marks it ``cancelled`` and
still writes ``sweep.csv``, ``sweep.json`` and the figures of what finished.

Where the tasks run is a :class:`~snake_hil.sweeps.backends.SweepBackend`: worker processes on this
machine (:mod:`~snake_hil.sweeps.local_pool`, no socket) or a Ray cluster
(:mod:`~snake_hil.sweeps.ray_cluster`, ``--address``). Nothing here imports Ray.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import socket
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from snake_hil import run_modes
from snake_hil.loop import RunFolderError, RunResult, Terminated, recording_in_process
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.runs import new_stamped_folder, signals_deferred
from snake_hil.scenario import Scenario, scenario_from_dict
from snake_hil.sweeps import SweepError
from snake_hil.sweeps.figures import plot_sweep
from snake_hil.sweeps.plan import RunSpec, SweepPlan
from snake_hil.sweeps.results import (
    CANCELLED,
    CSV_NAME,
    JSON_NAME,
    Group,
    Outcome,
    RatioRow,
    describe_error,
    failed,
    groups,
    outcome_from_summary,
    ratios,
    write_csv,
    write_json,
)
from snake_hil.wire.wiring import default_wiring

if TYPE_CHECKING:
    from snake_hil.sweeps.backends import SweepBackend

log = logging.getLogger(__name__)

#: how long cancelled tasks get to close their run folders after Ctrl-C [s]
SETTLE_S = 5.0
#: how often the dispatch loop wakes up while waiting for a task [s]
_POLL_S = 0.5

Runner = Callable[[Scenario, RunSetup, run_modes.RunOptions], RunResult]


# --- the worker's side ---------------------------------------------------------------------------

@dataclass(frozen=True)
class RunTask:
    """What a worker needs for one run: plain data (the variant's TOML data, the seed, the mode)."""

    spec: RunSpec
    mode: str
    #: the folder that receives the run folder
    out: str
    #: replaces the mode's run function (tests inject a failing run with it); None: the registry's mode
    runner: Runner | None = None
    #: the run writes its run.mcap (snake_hil.recording)
    record: bool = True


class Task(Protocol):
    """Any other work for the sweep's backends (a calibration's evaluations): plain data whose
    :meth:`execute` returns an :class:`Outcome` (its result in ``Outcome.value``)."""

    def execute(self) -> Outcome: ...


def execute(task: RunTask | Task) -> Outcome:
    """Run one task here (in a worker): never raises for the run's own errors."""
    if not isinstance(task, RunTask):
        return task.execute()
    start = time.perf_counter()
    host = socket.gethostname()
    spec = task.spec
    try:
        scenario = scenario_from_dict(spec.variant.run_data(spec.seed), spec.variant.source)
        setup = prepare(scenario)
        run = task.runner or run_modes.get(task.mode).run
        with recording_in_process():  # the sweep's workers keep the cores busy: no recorder beside them
            result = run(scenario, setup, run_modes.RunOptions(Path(task.out), default_wiring(scenario.robot.n),
                                                           record=task.record))
    except Exception as err:
        log.exception("sweep run %d (%s, seed %d) failed", spec.index, spec.variant.label, spec.seed)
        return failed(describe_error(err), time.perf_counter() - start, host)
    return outcome_from_summary(result.summary, result.run_dir, time.perf_counter() - start, host)


# --- the driver's side ---------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepResult:
    """What a sweep did: its folder, one outcome per run (plan order), the groups and ratios."""

    folder: Path
    plan: SweepPlan
    outcomes: tuple[Outcome, ...]
    groups: list[Group]
    ratios: list[RatioRow]
    #: None, or how the sweep was stopped ("interrupted": Ctrl-C, "terminated": SIGTERM)
    stopped: str | None
    wall_s: float
    figures: list[Path] = field(default_factory=list)
    #: why the figures are missing, if they are
    figures_problem: str | None = None

    @property
    def completed(self) -> int:
        return sum(o.completed for o in self.outcomes)

    @property
    def failed(self) -> int:
        return sum(o.failed for o in self.outcomes)

    @property
    def cancelled(self) -> int:
        return sum(o.status == "cancelled" for o in self.outcomes)


#: called in the driver after every finished run: (run index, its outcome)
OutcomeCallback = Callable[[int, Outcome], None]


def make_sweep_folder(out: str | Path, now: dt.datetime | None = None) -> Path:
    """``out/<UTC stamp>-sweep`` (``-2``, ``-3``, ... when it exists), with its ``runs/``."""
    try:
        path = new_stamped_folder(Path(out).resolve(), "sweep", now)
        (path / "runs").mkdir()
    except OSError as err:
        raise RunFolderError(f"cannot create the sweep folder under {out}: {err.strerror or err}") from None
    return path


def run_sweep(plan: SweepPlan, out: str | Path, backend: SweepBackend, *, workers: int | None = None,
              plots: bool = True, on_outcome: OutcomeCallback | None = None, runner: Runner | None = None,
              info: dict[str, Any] | None = None, record: bool = True) -> SweepResult:
    """Run every run of ``plan`` on ``backend`` (:func:`~snake_hil.sweeps.backends.open_backend`).

    ``workers`` bounds the runs in flight (default: as many as the backend takes at once).
    Ctrl-C / SIGTERM stop the sweep (``stopped``) instead of propagating: the outcomes so far,
    the table and the figures are written either way. ``runner`` replaces the mode's run function
    in every task (tests); ``info`` is added to sweep.json's ``sweep`` table; ``record``: each run
    writes its run.mcap (4-5 MB per 100 s of run)."""
    if workers is not None and workers < 1:
        raise SweepError(f"--workers {workers}: must be >= 1")
    folder = make_sweep_folder(out)
    specs = plan.runs
    tasks = [RunTask(spec, plan.mode, str(folder / "runs" / spec.folder_name), runner, record) for spec in specs]
    outcomes: list[Outcome | None] = [None] * len(tasks)
    queue = deque(range(len(tasks)))
    in_flight = 0
    limit = min(workers or len(tasks), backend.capacity or len(tasks))
    stopped: str | None = None
    start = time.perf_counter()
    started_at = dt.datetime.now(dt.UTC)
    try:
        while queue or in_flight:
            while queue and in_flight < limit:
                index = queue.popleft()
                backend.submit(index, tasks[index])
                in_flight += 1
            for index, outcome in backend.wait(_POLL_S):
                in_flight -= 1
                outcomes[index] = outcome
                if on_outcome is not None:
                    on_outcome(index, outcome)
    except KeyboardInterrupt as stop:
        stopped = "terminated" if isinstance(stop, Terminated) else "interrupted"
    finally:
        with signals_deferred():
            if in_flight or stopped:
                for index, outcome in backend.cancel(SETTLE_S):
                    if outcome.status in ("interrupted", "terminated"):  # stopped by the cancel
                        outcome = dataclasses.replace(outcome, status="cancelled",
                                                      error="cancelled while running (its run folder holds what "
                                                            "it ran)")
                    outcomes[index] = outcome
            wall = time.perf_counter() - start
            final = tuple(o if o is not None else CANCELLED for o in outcomes)
            sweep_info = {
                "folder": str(folder), "started": started_at.isoformat(timespec="seconds"), "wall_s": wall,
                "stopped": stopped, "workers": workers, "backend": backend.version, **(info or {}),
            }
            result = _finish(folder, plan, final, stopped, wall, plots, sweep_info)
    return result


def _finish(folder: Path, plan: SweepPlan, outcomes: Sequence[Outcome], stopped: str | None, wall: float,
            plots: bool, info: dict[str, Any]) -> SweepResult:
    """Write sweep.csv, sweep.json and the figures."""
    write_csv(folder / CSV_NAME, plan, outcomes)
    found = groups(plan, outcomes)
    pairs = ratios(found)
    write_json(folder / JSON_NAME, plan, outcomes, found, pairs, info)
    figures: list[Path] = []
    problem = None
    if plots:
        try:
            figures = plot_sweep(folder, found, pairs)
        except Exception as err:  # the table is written; a figure problem must not lose it
            log.exception("cannot draw the sweep's figures")
            problem = describe_error(err)
    return SweepResult(folder, plan, tuple(outcomes), found, pairs, stopped, wall, figures, problem)


__all__ = ["SETTLE_S", "RunTask", "SweepResult", "execute", "make_sweep_folder", "run_sweep"]
