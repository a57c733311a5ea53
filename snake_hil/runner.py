"""Scenario runners on a virtual clock: ``kinematic`` (the paper's model as the plant) and
``direct`` (the PyBullet plant, the controller on its servo interface, no bus or mocap yet).

The controller sees only (t, w, phi) and returns u and sigma; the runner owns the plant and the
clock and records every tick to the run folder. Ctrl-C (KeyboardInterrupt) or an error still
leaves a complete folder: the log up to the last tick, an event saying why it stopped, and a
summary marked ``"completed": false``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from snake_hil.control.controller import ControlOutput, PathTrackingController
from snake_hil.model.geometry import ChainGeometry, FloatArray
from snake_hil.model.kinematics import step_zoh
from snake_hil.model.modes import ModeSet
from snake_hil.reference.paths import ArcLengthPath, SerpenoidParams, path_from_points, serpenoid_path
from snake_hil.reference.placement import ReferenceTable, minimum_head_arc, reference_table
from snake_hil.runs import RunFolder, RunStats
from snake_hil.scenario import Scenario, scenario_to_toml

log = logging.getLogger(__name__)

#: arc length kept behind the serpenoid's start, in body lengths (the body must fit on it)
_BACK_EXTENT_BODIES = 3.0


@dataclass(frozen=True)
class RunSetup:
    """Everything a run derives from its scenario before the first tick."""

    scenario: Scenario
    geom: ChainGeometry
    path: ArcLengthPath
    head_start: float
    reference: ReferenceTable

    def controller(self) -> PathTrackingController:
        return PathTrackingController(self.geom, self.scenario.controller, self.reference)

    def reference_curve(self, duration: float | None = None) -> FloatArray:
        """Points of the path from the tail at t = 0 to the head at ``duration`` (for figures)."""
        end = self.scenario.run.duration if duration is None else duration
        s_tail = float(self.reference.posture.arc[0, -1])
        s_head = self.head_start + self.scenario.reference.speed * end
        out: FloatArray = self.path.position(np.linspace(s_tail, s_head, 2000))
        return out


def build_path(scenario: Scenario) -> tuple[ArcLengthPath, float]:
    """The reference path and the head's arc length on it at t = 0."""
    ref = scenario.reference
    geom = scenario.robot
    travel = ref.speed * (scenario.run.duration + scenario.controller.switch_period)
    if ref.path == "serpenoid":
        params = SerpenoidParams(ref.alpha, ref.period, ref.x0, ref.y0, ref.nu0)
        back = _BACK_EXTENT_BODIES * geom.n * geom.link_length
        return serpenoid_path(params, -back, travel + geom.link_length), 0.0
    assert ref.points is not None
    path = path_from_points(np.asarray(ref.points, dtype=float))
    start = ref.head_start if ref.head_start is not None else minimum_head_arc(path, geom.n, geom.link_length)
    return path, start


def prepare(scenario: Scenario) -> RunSetup:
    """Build the path and the reference look-up table (the paper's offline bisection)."""
    path, head_start = build_path(scenario)
    table_dt = scenario.reference.table_dt or scenario.run.control_period
    t_end = scenario.run.duration + scenario.controller.switch_period
    table = reference_table(
        path, scenario.robot.n, scenario.robot.link_length, head_start, scenario.reference.speed, t_end, table_dt
    )
    return RunSetup(scenario, scenario.robot, path, head_start, table)


def log_row(t: float, w: FloatArray, phi: FloatArray, psi: FloatArray, out: ControlOutput) -> list[float]:
    """One log.csv row in the order of :func:`snake_hil.runs.log_columns`."""
    return [
        t, *w.tolist(), *out.w_d.tolist(), *phi.tolist(), *out.phi_d.tolist(), *psi.tolist(),
        out.sigma, *out.f.tolist(), out.d, out.k, *out.u.tolist(),
    ]


def selection_event(out: ControlOutput, modes: ModeSet) -> dict[str, Any]:
    """events.jsonl payload of one mode-selection decision."""
    sel = out.selection
    assert sel is not None
    admissible = sel.admissible
    return {
        "from": sel.previous,
        "to": sel.chosen,
        "kept_because_none_admissible": sel.kept_because_none_admissible,
        "admissible": [int(m) for m in modes.numbers[admissible]],
        "predicted_cost": {int(m): round(float(c), 9) for m, c in zip(modes.numbers, sel.predicted_cost, strict=True)},
        "rejected": sel.rejection_counts(),
    }


ProgressCallback = Callable[[float, ControlOutput], None]


@dataclass(frozen=True)
class RunResult:
    run_dir: Path
    summary: dict[str, Any]


class SafeStopError(Exception):
    """Raised by a plant adapter that stopped the robot because of a fault; ends the run cleanly."""


class LoopPlant(Protocol):
    """What the shared run loop needs from a plant: measure, apply one control period, report."""

    mode: str

    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(w, phi, psi) as the controller sees them."""
        ...

    def apply(self, t: float, dt: float, out: ControlOutput) -> None:
        """Apply the controller's output and advance the plant by one control period ``dt``."""
        ...

    def summary(self) -> dict[str, Any]:
        """Plant-specific figures for summary.json."""
        ...

    def close(self) -> None: ...


class KinematicPlant:
    """The paper's kinematic model (Sec. IV) as the plant; psi is 0 (the model has no pitch)."""

    mode = "kinematic"

    def __init__(self, setup: RunSetup) -> None:
        self.geom = setup.geom
        self.q = setup.reference.sample(0.0).q_d.copy()
        self._psi = np.zeros(self.geom.n - 1)

    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self.q[:3], self.q[3:], self._psi

    def apply(self, t: float, dt: float, out: ControlOutput) -> None:
        self.q = step_zoh(self.geom, self.q, out.u, out.mask, dt)

    def summary(self) -> dict[str, Any]:
        return {}

    def close(self) -> None:
        pass


def run_kinematic(
    scenario: Scenario, out_root: str | Path, progress: ProgressCallback | None = None,
    setup: RunSetup | None = None,
) -> RunResult:
    """Integrate the closed loop with the paper's kinematic model as the plant."""
    setup = setup or prepare(scenario)
    return run_loop(scenario, setup, KinematicPlant(setup), out_root, progress)


def run_direct(
    scenario: Scenario, out_root: str | Path, progress: ProgressCallback | None = None,
    setup: RunSetup | None = None,
) -> RunResult:
    """The controller on the PyBullet plant's servo interface, w from ground truth (no bus yet)."""
    from snake_hil.direct import DirectPlant

    setup = setup or prepare(scenario)
    return run_loop(scenario, setup, DirectPlant(scenario, setup), out_root, progress)


def run_loop(scenario: Scenario, setup: RunSetup, plant: LoopPlant, out_root: str | Path,
             progress: ProgressCallback | None = None) -> RunResult:
    """The control loop on a virtual clock: measure, control, log, apply; one row per tick."""
    wall_start = time.perf_counter()
    controller = setup.controller()
    geom = setup.geom
    dt = scenario.run.control_period
    ticks = scenario.run.ticks
    stats = RunStats(geom.n)
    reason = "completed"
    t = 0.0
    with RunFolder(out_root, scenario.name, geom.n, scenario_to_toml(scenario)) as folder:
        folder.event(0.0, "run_start", mode=plant.mode, scenario=scenario.name, ticks=ticks,
                     control_rate_hz=scenario.run.control_rate, modes=len(controller.modes))
        attach = getattr(plant, "attach", None)
        if attach is not None:
            attach(folder.event, controller)
        t = 0.0
        detail = None
        try:
            for tick in range(ticks):
                t = tick * dt
                w, phi, psi = plant.measure()
                out = controller.step(t, w, phi)
                if out.selection is not None:
                    stats.add_decision(out.selection.kept_because_none_admissible)
                    payload = selection_event(out, controller.modes)
                    folder.event(t, "mode_switch" if payload["from"] != payload["to"] else "mode_kept", **payload)
                folder.write_row(t, log_row(t, w, phi, psi, out))
                stats.add_tick(t, out.f, w - out.w_d, out.d, out.k, out.sigma)
                if progress is not None:
                    progress(t, out)
                plant.apply(t, dt, out)
        except KeyboardInterrupt:
            reason, detail = "interrupted", "interrupted by the user (Ctrl-C)"
            folder.event(t, "run_stopped", reason=detail)
        except SafeStopError as stop:
            reason, detail = "safe_stop", f"safe stop at t = {t:.2f} s: {stop}"
            folder.event(t, "run_stopped", reason=detail)
        except Exception as err:  # a run that fails still leaves its folder
            reason, detail = "error", f"error: {type(err).__name__}: {err}"
            folder.event(t, "run_stopped", reason=detail)
            log.exception("%s run failed at t=%.3f s", plant.mode, t)
            folder.write_summary(_summary(scenario, stats, plant, reason, wall_start, controller, detail))
            plant.close()
            raise
        summary = _summary(scenario, stats, plant, reason, wall_start, controller, detail)
        plant.close()
        folder.event(t, "run_end", reason=reason, rows=folder.rows)
        folder.write_summary(summary)
    return RunResult(folder.path, summary)


def _summary(scenario: Scenario, stats: RunStats, plant: LoopPlant, reason: str, wall_start: float,
             controller: PathTrackingController, detail: str | None = None) -> dict[str, Any]:
    wall = time.perf_counter() - wall_start
    simulated = stats.ticks * scenario.run.control_period
    return {
        "scenario": scenario.name,
        "mode": plant.mode,
        "case": scenario.controller.case,
        "n": scenario.robot.n,
        "mode_count": len(controller.modes),
        "completed": reason == "completed",
        "stop_reason": reason,
        "stop_detail": detail,
        "duration_s": simulated,
        "requested_duration_s": scenario.run.duration,
        "control_rate_hz": scenario.run.control_rate,
        "loop_hz": scenario.run.control_rate,
        "deadline_misses": 0,
        "wall_time_s": wall,
        "realtime_factor": simulated / wall if wall > 0 else None,
        **stats.as_dict(),
        **plant.summary(),
    }
