"""Latency of one mode-selection decision: the full search against the pruned search, and the 100 s run.

For n = 6 .. 16 every mode of eq. (2) is predicted over Delta T = 2 s from a perturbed serpenoid
posture (all wheels grounded before the decision, so nearly every mode is admissible: the worst
case for pruning). Three searches choose a mode, in the same process:

- full: the reference, every mode predicted to the end as one numpy batch (today's algorithm,
  ``SelectionSettings(exhaustive=True)``);
- numpy, pruned at t_k: the same numpy batch on only the modes that pass (7), (8) and (9) at t_k
  (the best numpy variant measured here);
- pruned: the compiled kernel (numba) on 1 and on 2 threads, each mode stopped at its first
  failing check (the default).

Peak memory per decision is what tracemalloc sees (numpy's allocations; the kernel's own scratch
is O(n^2)). Then the exactness check: on random states (the reference state at a random t_k plus
noise, a random previous mode half of the time) the pruned search must choose the same mode,
keep the same admissible set and predict the same costs (to round-off) as the full search. The
full search takes ~1.3 s per state at n = 14 and ~8 s at n = 16, so the check on 200 states per n
takes about 35 minutes in all (``--states`` / ``--states-16`` to check fewer while trying things).
Then the 100 s n = 6 Case 2 kinematic run is timed (reference table, closed loop, log; figures
excluded; ``benchmarks/kinematic.py`` compares it with the NumPy baseline).

Beside each pruned search: its time with the lifted-wheel slip condition, and with the whole
physical selection (issue 14; compiled into the search in issue 34: load and friction on the
kernel's own node states, lift in cost order with the geometric pattern), against the paper's
conditions (target <= 1.5x); the exactness check runs for both selections.
Then the 100 s n = 6 Case 2 kinematic run is timed (reference table, closed loop, log; figures
excluded; ``benchmarks/kinematic.py`` compares it with the NumPy baseline).

Targets (issue 13): n = 12 <= 40 ms, n = 16 <= 400 ms per decision on 2 cores, the 100 s run
<= 0.5 s (issue 2: n = 8 <= 20 ms).
Usage: python benchmarks/mode_selection.py [--repeat N] [--states N] [--states-16 N] [--sizes 6 8 ..]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import numpy as np

from snake_hil.control.mode_selection import (
    SelectionResult,
    SelectionSettings,
    compile_selection_kernel,
    predict_modes,
    select_mode,
)
from snake_hil.model.constraints import a_rows_from_headings, masked_k
from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray
from snake_hil.model.modes import ModeSet, grounded_mask
from snake_hil.model.support import inside_support_batch
from snake_hil.reference.placement import Reference
from snake_hil.run_modes.kinematic import run_kinematic
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.scenario import load_scenario
from snake_hil.scenario.sections import PitchConfig

ROOT = Path(__file__).resolve().parents[1]
TARGETS_MS = {8: 20.0, 12: 40.0, 16: 400.0}
RUN_TARGET_S = 0.5
#: the physical selection's decision against the paper's conditions' (issue 34)
PHYSICAL_RATIO_TARGET = 1.5
#: the lifted-wheel slip limit whose extra decision cost is reported [m/s]
LIFTED_SLIP = 0.03
#: costs of modes predicted to the end must agree with the full search to this [m]
COST_AGREEMENT = 1e-9

T = TypeVar("T")


def _timed(fn: Callable[[], T], repeat: int) -> tuple[float, T]:
    times = []
    result = None
    for _ in range(repeat):
        start = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - start)
    assert result is not None
    return min(times), result  # the minimum is the least disturbed by other load on the machine


def _peak_mb(fn: Callable[[], object]) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def _setup(n: int) -> RunSetup:
    base = load_scenario(ROOT / "scenarios" / "paper_n6_case2.toml").with_duration(12.0)
    # replace the robot after the size check: n = 16 without lift_limit may exceed the scenario limit
    return prepare(dataclasses.replace(base, robot=ChainGeometry(n), name=f"bench_n{n}"))


def numpy_pruned_at_tk(geom: ChainGeometry, table: Reference, modes: ModeSet, t_k: float, w: FloatArray,
                       phi: FloatArray, previous_mask: FloatArray, previous_mode: int,
                       settings: SelectionSettings) -> int:
    """The full search's numpy batch on the modes that pass (7), (8) and (9) at t_k; the chosen mode."""
    masks = modes.masks
    pose_now = ChainPose(geom, np.concatenate([w, phi]))
    count = len(modes)

    def inside(pose: ChainPose, mask: FloatArray) -> np.ndarray:
        return inside_support_batch(np.broadcast_to(pose.body_cog, (count, 2)),
                                    np.broadcast_to(pose.contacts, (count, geom.n - 1, 2, 2)), mask)

    a_now = np.broadcast_to(a_rows_from_headings(geom, pose_now.theta), (count, geom.n - 1, 3))
    passes = inside(pose_now, masks * previous_mask) & inside(pose_now, masks) & (masked_k(a_now, masks) > settings.c_s)
    rows = np.flatnonzero(passes)
    if len(rows) == 0:
        return previous_mode
    _, _, k_hat, inside_hat, cost = predict_modes(geom, table, masks[rows], t_k, w, phi, settings)
    ok = np.all(inside_hat[:-1], axis=0) & np.all(k_hat[:-1] > settings.c_s, axis=0)
    if not ok.any():
        return previous_mode
    best = cost[ok].min()
    numbers = modes.numbers[rows][ok & (cost <= best + 1e-9)]
    return previous_mode if previous_mode in numbers else int(numbers[0])


def _agrees(fast: SelectionResult, full: SelectionResult) -> tuple[bool, float]:
    """Same choice, admissible set and costs; NaN costs only for inadmissible modes."""
    predicted = np.isfinite(fast.predicted_cost)
    error = float(np.max(np.abs(fast.predicted_cost[predicted] - full.predicted_cost[predicted]), initial=0.0))
    same = (
        fast.chosen == full.chosen
        and fast.kept_because_none_admissible == full.kept_because_none_admissible
        and np.array_equal(fast.admissible, full.admissible)
        and bool(np.all(predicted[fast.admissible]))
        and error <= COST_AGREEMENT
    )
    return same, error


def physical_settings(setup: RunSetup) -> SelectionSettings:
    """The physical selection of the physical scenarios: every condition, the geometric lift pattern."""
    return SelectionSettings.from_config(dataclasses.replace(setup.scenario.controller, selection="physical"),
                                         PitchConfig(pattern="geometric"))


def exactness(setup: RunSetup, modes: ModeSet, states: int, seed: int,
              settings: SelectionSettings) -> tuple[int, int, float, int]:
    """(agreeing, checked, largest cost difference, decisions with no admissible mode) under ``settings``."""
    geom, table = setup.geom, setup.reference
    full_settings = dataclasses.replace(settings, exhaustive=True)
    rng = np.random.default_rng(seed)
    agreeing, worst, none_admissible = 0, 0.0, 0
    for _ in range(states):
        t_k = float(rng.uniform(0.0, 10.0))
        q = table.sample(t_k).q_d + np.concatenate([rng.normal(0, 0.003, 3), rng.normal(0, 0.05, geom.n - 1)])
        previous = modes.modes[0] if rng.random() < 0.5 else modes.modes[int(rng.integers(len(modes)))]
        args = (geom, table, modes, t_k, q[:3], q[3:], grounded_mask(geom.n, previous.grounded), previous.number)
        fast = select_mode(*args, settings)
        full = select_mode(*args, full_settings)
        same, error = _agrees(fast, full)
        agreeing += same
        worst = max(worst, error)
        none_admissible += full.kept_because_none_admissible
    return agreeing, states, worst, none_admissible


def bench_selection(n: int, repeat: int, states: int) -> None:
    setup = _setup(n)
    geom, table = setup.geom, setup.reference
    settings = SelectionSettings.from_config(setup.scenario.controller)
    modes = ModeSet.for_robot(n)
    rng = np.random.default_rng(n)
    t_k = 8.0
    q = table.sample(t_k).q_d + np.concatenate([rng.normal(0, 0.003, 3), rng.normal(0, 0.05, n - 1)])
    w, phi = q[:3], q[3:]
    previous = np.ones(n - 1)

    def search(**changes: object) -> Callable[[], int]:
        chosen_settings = dataclasses.replace(settings, **changes)  # type: ignore[arg-type]
        return lambda: select_mode(geom, table, modes, t_k, w, phi, previous, 1, chosen_settings).chosen

    slow_repeat = 1 if n >= 14 else max(1, repeat // 2)
    full_s, full_chosen = _timed(search(exhaustive=True), slow_repeat)
    numpy_s, numpy_chosen = _timed(lambda: numpy_pruned_at_tk(geom, table, modes, t_k, w, phi, previous, 1, settings),
                                   slow_repeat)
    one_s, one_chosen = _timed(search(threads=1), repeat)
    two_s, chosen = _timed(search(threads=2), repeat)
    slip_s, _ = _timed(search(threads=2, max_lifted_slip=LIFTED_SLIP), repeat)
    physical = physical_settings(setup)
    physical_s, _ = _timed(lambda: select_mode(geom, table, modes, t_k, w, phi, previous, 1, physical).chosen, repeat)
    physical_mb = _peak_mb(lambda: select_mode(geom, table, modes, t_k, w, phi, previous, 1, physical).chosen)
    full_mb = _peak_mb(search(exhaustive=True))
    fast_mb = _peak_mb(search(threads=2))
    assert full_chosen == numpy_chosen == one_chosen == chosen, (full_chosen, numpy_chosen, one_chosen, chosen)
    target = TARGETS_MS.get(n)
    verdict = "" if target is None else f"  target <= {target:.0f} ms: {'met' if two_s * 1e3 <= target else 'MISSED'}"
    print(f"n={n:>2} modes={len(modes):>5}  full {full_s * 1e3:8.1f} ms  numpy pruned at t_k {numpy_s * 1e3:8.1f} ms  "
          f"pruned kernel {one_s * 1e3:7.2f} ms (1 thread) {two_s * 1e3:7.2f} ms (2 threads)  "
          f"{full_s / two_s:5.1f}x  peak {full_mb:7.1f} -> {fast_mb:5.1f} MB  chosen {chosen}{verdict}", flush=True)
    print(f"      with the lifted-wheel slip condition (max_lifted_slip = {LIFTED_SLIP} m/s): {slip_s * 1e3:7.2f} ms "
          f"(2 threads; {slip_s / two_s:.2f}x the paper's conditions)", flush=True)
    ratio = physical_s / two_s
    print(f"      with the physical selection (load, friction, lift with the geometric pattern, lifted slip): "
          f"{physical_s * 1e3:7.2f} ms ({ratio:.2f}x the paper's conditions, target <= {PHYSICAL_RATIO_TARGET}x: "
          f"{'met' if ratio <= PHYSICAL_RATIO_TARGET else 'MISSED'}; peak {physical_mb:.1f} MB)", flush=True)
    for name, chosen_settings in (("paper", settings), ("physical", physical)):
        agreeing, checked, worst, none = exactness(setup, modes, states, 1000 + n, chosen_settings)
        print(f"      exactness, {name} selection: {agreeing}/{checked} random states agree with the full search "
              f"(same mode, admissible set, costs; largest cost difference {worst:.1e} m; "
              f"{none} states with no admissible mode){'' if agreeing == checked else '  MISMATCH'}", flush=True)


def bench_run(repeat: int) -> None:
    scenario = load_scenario(ROOT / "scenarios" / "paper_n6_case2.toml")
    times = []
    with tempfile.TemporaryDirectory() as out:
        for _ in range(repeat):
            start = time.perf_counter()
            setup = prepare(scenario)
            prepared = time.perf_counter()
            run_kinematic(scenario, out, setup=setup)
            times.append((prepared - start, time.perf_counter() - start))
    table_s = min(t[0] for t in times)
    total_s = min(t[1] for t in times)
    print(f"100 s n=6 case 2 kinematic run: {total_s:.3f} s total (reference table {table_s:.3f} s, "
          f"closed loop + log {total_s - table_s:.3f} s), {100.0 / total_s:.0f}x real time; "
          f"target <= {RUN_TARGET_S} s: {'met' if total_s <= RUN_TARGET_S else 'MISSED'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--states", type=int, default=200, help="random states of the exactness check per n")
    parser.add_argument("--states-16", type=int, default=200, help="the same for n = 16 (~8 s each)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[6, 8, 10, 12, 14, 16])
    args = parser.parse_args()
    start = time.perf_counter()
    compile_selection_kernel()
    print(f"pruned-search kernel ready in {time.perf_counter() - start:.2f} s (compiled, or loaded from the cache)")
    for n in args.sizes:
        bench_selection(n, args.repeat, args.states_16 if n == 16 else args.states)
    bench_run(max(1, args.repeat // 2))


if __name__ == "__main__":
    main()
