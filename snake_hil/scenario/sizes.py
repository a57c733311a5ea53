"""What a run of a scenario will build, computed from its keys alone, and the limits it is held to.

The sizes a run needs (control ticks, reference-table rows, path nodes, physics steps,
mode-prediction samples; :func:`run_sizes`) are checked against the limits below when a file is
loaded and when :meth:`~snake_hil.scenario.Scenario.with_duration` overrides the duration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from snake_hil.model.modes import MIN_GROUNDED, enumerate_modes
from snake_hil.reference.paths import (
    DEFAULT_NODE_SPACING,
    points_node_count,
    serpenoid_node_count,
    serpenoid_range,
)

if TYPE_CHECKING:
    from snake_hil.scenario import Scenario

# Size limits, checked before anything is built (measured on the 2-core test machine; see README).
#: control ticks of one run (log.csv rows): 2.8 h at 50 Hz; log.csv stays below ~0.7 GB at n = 16
MAX_TICKS = 500_000
#: rows of the reference look-up table: ~2.7 kB each at n = 16 while it is built (~370 MB, 7 s)
MAX_TABLE_ROWS = 100_000
#: nodes of the tabulated path (0.5 mm apart: 250 m of path): ~0.35 kB each while built (~200 MB)
MAX_PATH_NODES = 500_000
#: PyBullet steps of one plant run (50,000 s at the default 200 Hz)
MAX_PHYSICS_STEPS = 10_000_000
#: modes x prediction samples x links of one mode decision (Case 2): ~3 B each with the pruned
#: search (2.2 B measured at n = 14 and 16; ~60 MB at the limit), which also keeps one decision
#: near 1 s on 2 cores (n = 16 at the default prediction_dt: 5.7e6, ~0.3 s)
MAX_PREDICTION_LINK_SAMPLES = 20_000_000
_BYTES_PER_PREDICTION_LINK_SAMPLE = 3


@dataclass(frozen=True)
class RunSizes:
    """What a run of a scenario will build, computed from its keys alone (nothing is built).

    Floats, because an absurd scenario can ask for more than any integer type should hold.
    """

    #: control ticks (rows of log.csv)
    ticks: float
    #: rows of the reference look-up table ((duration + switch_period) / table_dt, + 1)
    table_rows: float
    #: nodes of the tabulated path, and its length [m] (serpenoid: tabulated range; points: polyline)
    path_nodes: float
    path_length: float
    #: PyBullet steps of a plant run (ticks x steps per control period)
    physics_steps: float
    #: one mode decision (Case 2; 0 in Case 1): modes predicted, samples per mode (2 N + 1 for N
    #: RK4 steps over the switching period), and modes x samples x links (what its memory scales with)
    prediction_modes: int
    prediction_samples: float
    prediction_link_samples: float


def mode_count(n: int, lift_limit: bool = False) -> int:
    """Number of modes of an n-link robot (DESIGN.md), without listing them unless the lift limit applies."""
    if lift_limit:
        return len(enumerate_modes(n, lift_limit=True))
    return sum(math.comb(n - 1, j) for j in range(MIN_GROUNDED, n))


def _ceil(value: float) -> float:
    """ceil(value - 1e-9) as the builders compute it, staying a float for huge values."""
    return float(np.ceil(value - 1e-9))


def reference_end(scenario: Scenario) -> float:
    """The last time of the reference table: duration + switch period, up to a whole table step."""
    t_end = scenario.run.duration + scenario.controller.switch_period
    dt = scenario.reference.table_dt or scenario.run.control_period
    covered = dt * float(np.ceil(t_end / dt - 1e-9))  # a float: sizes are checked after this
    return covered if covered > t_end + 1e-9 else t_end


def run_sizes(scenario: Scenario) -> RunSizes:
    """The sizes a run of ``scenario`` needs, with the same formulas as the code that builds them."""
    run, ref, ctrl, geom = scenario.run, scenario.reference, scenario.controller, scenario.robot
    ticks = _ceil(run.duration * run.control_rate)
    t_end = run.duration + ctrl.switch_period
    table_dt = ref.table_dt or run.control_period
    table_rows = 0.0 if ref.online or ref.path == "live" else _ceil(t_end / table_dt) + 1.0
    if ref.path == "live":  # at most one node per live_spacing of the fastest head the targets allow
        path_length = ref.live_max_speed * run.duration
        path_nodes = _ceil(path_length / ref.live_spacing) + 2.0
    elif ref.path == "serpenoid":
        s_min, s_max = serpenoid_range(geom.n, geom.link_length, ref.speed * reference_end(scenario))
        path_nodes = serpenoid_node_count(s_min, s_max, DEFAULT_NODE_SPACING)
        path_length = s_max - s_min
    else:
        assert ref.points is not None
        points = np.asarray(ref.points, dtype=float)
        path_nodes = points_node_count(points, DEFAULT_NODE_SPACING)
        path_length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    physics_steps = ticks * max(1.0, _ceil(run.control_period / scenario.plant.time_step))
    if ctrl.case == 2:
        modes = mode_count(geom.n, ctrl.lift_limit)
        samples = 2.0 * max(1.0, float(np.round(ctrl.switch_period / ctrl.prediction_dt))) + 1.0
    else:
        modes, samples = 0, 0.0
    return RunSizes(ticks, table_rows, path_nodes, path_length, physics_steps, modes, samples,
                    modes * samples * geom.n)


def _count(value: float) -> str:
    """A count for a message: 102,000,001 or, beyond what is worth spelling out, 5e+301."""
    return f"{int(value):,}" if value < 1e15 else f"{value:.3g}"


def check_sizes(scenario: Scenario, file: str, duration_term: str | None = None) -> None:
    """Reject a scenario whose run would be too big to build or to finish (see the MAX_* limits)."""
    run, ref, ctrl, geom = scenario.run, scenario.reference, scenario.controller, scenario.robot
    sizes = run_sizes(scenario)
    duration = duration_term or f"[run] duration = {run.duration!r}"
    rate = f"[run] control_rate = {run.control_rate!r}"
    period = f"[controller] switch_period = {ctrl.switch_period!r}"
    if sizes.ticks > MAX_TICKS:
        raise _error(
            f"{file}: {duration} with {rate}: the run would have {_count(sizes.ticks)} control ticks "
            f"(limit {MAX_TICKS:,}); shorten the run or lower the control rate"
        )
    if sizes.table_rows > MAX_TABLE_ROWS:
        if ref.table_dt is not None:
            step, advice = f"[reference] table_dt = {ref.table_dt!r}", "raise table_dt"
        else:
            step = f"{rate} (table_dt unset: one row per control period)"
            advice = "set [reference] table_dt (e.g. 0.02)"
        raise _error(
            f"{file}: {step} with {duration} and {period}: the reference table would have "
            f"{_count(sizes.table_rows)} rows (limit {MAX_TABLE_ROWS:,}); {advice} or shorten the run"
        )
    if sizes.path_nodes > MAX_PATH_NODES:
        spacing = (f"{DEFAULT_NODE_SPACING * 1e3:g} mm spacing (limit {MAX_PATH_NODES:,} nodes, "
                   f"{MAX_PATH_NODES * DEFAULT_NODE_SPACING:g} m)")
        if ref.path == "serpenoid":
            back = -serpenoid_range(geom.n, geom.link_length, 0.0)[0]
            raise _error(
                f"{file}: [reference] speed = {ref.speed!r} with {duration} and {period}: the serpenoid path "
                f"would be {sizes.path_length:,.1f} m long ({back:.3f} m behind the start for [robot] n = {geom.n}, "
                f"the head's travel and one link ahead), {_count(sizes.path_nodes)} nodes at {spacing}; "
                "lower the speed or shorten the run"
            )
        if ref.path == "live":
            raise _error(
                f"{file}: [reference] live_spacing = {ref.live_spacing!r} with live_max_speed = {ref.live_max_speed!r} "
                f"and {duration}: the live path could grow to {_count(sizes.path_nodes)} nodes (limit "
                f"{MAX_PATH_NODES:,}); raise live_spacing or shorten the run"
            )
        raise _error(
            f"{file}: [reference] points: the path would have {_count(sizes.path_nodes)} nodes "
            f"({sizes.path_length:,.1f} m of polyline at {spacing}); give a shorter path"
        )
    if sizes.physics_steps > MAX_PHYSICS_STEPS:
        raise _error(
            f"{file}: [plant] time_step = {scenario.plant.time_step!r} with {duration} and {rate}: the physics "
            f"would take {_count(sizes.physics_steps)} steps (limit {MAX_PHYSICS_STEPS:,}); raise time_step or "
            "shorten the run"
        )
    if sizes.prediction_link_samples > MAX_PREDICTION_LINK_SAMPLES:
        megabytes = sizes.prediction_link_samples * _BYTES_PER_PREDICTION_LINK_SAMPLE / 1e6
        raise _error(
            f"{file}: [robot] n = {geom.n} with [controller] case = 2, lift_limit = "
            f"{'true' if ctrl.lift_limit else 'false'}, prediction_dt = {ctrl.prediction_dt!r} and switch_period = "
            f"{ctrl.switch_period!r}: each mode decision would predict {sizes.prediction_modes:,} modes at "
            f"{_count(sizes.prediction_samples)} samples ({_count(sizes.prediction_link_samples)} link-samples, "
            f"about {megabytes:,.0f} MB; limit {MAX_PREDICTION_LINK_SAMPLES:,}); set lift_limit = true, "
            "raise prediction_dt, use fewer links or case = 1"
        )



def _error(message: str) -> Exception:
    from snake_hil.scenario import ScenarioError

    return ScenarioError(message)
