"""Whole runs and sweeps from Python: :func:`run` and :func:`sweep`, the engines of ``snake-hil run``
and ``snake-hil sweep`` (the same run folder, the same sweep folder), without their printing."""

from __future__ import annotations

import csv
import functools
import tempfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from snake_hil import run_modes
from snake_hil.api.results import Result
from snake_hil.api.sessions import Bus, checked_setup, resolve_scenario, run_mode_for, wiring_of
from snake_hil.control.controller import ControlOutput
from snake_hil.scenario import Scenario

__all__ = ["SweepTable", "run", "sweep"]


def run(scenario: Scenario | str | Path, mode: str | None = None, *, duration: float | None = None,
        out: str | Path = "runs", bus: Bus = None, port: str | None = None, mocap: str | None = None,
        mocap_interface: str | None = None, record: bool = True, plots: bool = False,
        progress: Callable[[float, ControlOutput], None] | None = None) -> Result:
    """Run a scenario whole, as ``snake-hil run`` does; its :class:`Result`.

    ``mode``: any run mode (``kinematic``, ``direct``, ``lockstep``, ``realtime``, ``robot``, ``hil``;
    default: ``realtime`` with a ``port``, else ``kinematic``); ``realtime`` without a port starts
    the plant process (``hil``). ``plots``: draw the figures as the CLI does. A run that stops early
    (a safe stop, Ctrl-C) returns its result too: ``result.stop_reason`` says why."""
    resolved = resolve_scenario(scenario, duration)
    chosen = run_mode_for(mode or ("realtime" if port else "kinematic"), port, mocap)
    wiring = wiring_of(resolved, bus)
    setup = checked_setup(resolved, chosen, wiring)
    options = run_modes.RunOptions(Path(out), wiring, port, mocap, mocap_interface, progress, record=record)
    finished = chosen.run(resolved, setup, options)
    if plots and finished.summary.get("ticks", 0) > 1:
        from snake_hil.plots import plot_run

        plot_run(finished.run_dir, resolved.robot, setup.reference_curve(finished.summary["duration_s"]),
                 title=resolved.name, obstacles=setup.obstacle_solids())
    return Result(finished.run_dir, finished.summary)


class SweepTable:
    """A finished sweep: its folder, one row per run (``sweep.csv``), the groups over seeds (mean and
    confidence interval of each metric) and the ratios between variants (``sweep.json``)."""

    def __init__(self, result: Any) -> None:
        #: the engine's :class:`~snake_hil.sweeps.engine.SweepResult`
        self.sweep = result
        self.folder: Path = result.folder
        self.groups: list[Any] = result.groups
        self.ratios: list[Any] = result.ratios
        self.stopped: str | None = result.stopped

    @functools.cached_property
    def rows(self) -> list[dict[str, str]]:
        """``sweep.csv``: one row per run, every column as written (read once: the sweep is over)."""
        from snake_hil.sweeps.results import CSV_NAME

        with (self.folder / CSV_NAME).open(encoding="utf-8", newline="") as handle:
            return list(csv.DictReader(handle))

    def column(self, name: str) -> list[float | None]:
        """One numeric column of ``sweep.csv`` (empty cells: None)."""
        return [float(row[name]) if row.get(name) not in (None, "") else None for row in self.rows]

    @property
    def completed(self) -> int:
        """The runs that completed."""
        return int(self.sweep.completed)

    @property
    def failed(self) -> int:
        """The runs that failed (sweep.csv has each one's error)."""
        return int(self.sweep.failed)

    def __len__(self) -> int:
        return len(self.sweep.outcomes)

    def __repr__(self) -> str:
        return f"SweepTable({str(self.folder)!r}, runs={len(self)}, completed={self.completed})"


def sweep(scenarios: Sequence[Scenario | str | Path] | Scenario | str | Path, *, seeds: int = 5,
          mode: str = "kinematic", duration: float | None = None, sets: Mapping[str, Sequence[Any]] | None = None,
          out: str | Path = "runs", workers: int | None = None, address: str | None = None, plots: bool = False,
          record: bool = False) -> SweepTable:
    """Run scenarios over seeds and parameter values, as ``snake-hil sweep`` does; its table.

    ``sets``: ``{"controller.K": [1.0, 2.0]}``, the ``--set`` of the CLI (every combination runs);
    ``workers``: processes on this machine (default one per core); ``address``: a Ray cluster's
    instead. Scenario objects are written as TOML into the sweep's scratch space and run from there."""
    from snake_hil.sweeps import engine
    from snake_hil.sweeps.backends import open_backend
    from snake_hil.sweeps.plan import format_value, plan_sweep

    given = [scenarios] if isinstance(scenarios, (Scenario, str, Path)) else list(scenarios)
    texts = [f"{name}={','.join(_literal(v, format_value) for v in values)}" for name, values in (sets or {}).items()]
    with tempfile.TemporaryDirectory(prefix="snake_hil_sweep_") as scratch:
        paths: list[str | Path] = []
        for item in given:
            if isinstance(item, Scenario):
                path = Path(scratch) / f"{item.name}.toml"
                path.write_text(item.to_toml(), encoding="utf-8")
                paths.append(path)
            else:
                paths.append(item)
        plan = plan_sweep(paths, seeds, mode, duration, texts)
        with open_backend(workers, address) as backend:
            result = engine.run_sweep(plan, out, backend, workers=workers, plots=plots,
                                      info={"address": address, "cpus": backend.cpus, "api": True}, record=record)
    return SweepTable(result)


def _literal(value: Any, format_value: Callable[[Any], str]) -> str:
    """A value as the CLI's ``--set`` reads it: strings quoted (TOML), the rest as JSON/TOML."""
    return f'"{value}"' if isinstance(value, str) else format_value(value)
