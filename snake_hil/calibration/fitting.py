"""The fit: which keys the recording determines, CMA-ES on the windows' prediction error, intervals.

Keys are fitted in a scaled space: ln(value / nominal) for a positive quantity, value / 10 mm for
``com_offset``; the bounds are a factor of 10 either way (+-10 mm). The objective is the mean
squared scaled residual over all windows (:mod:`~snake_hil.calibration.prediction`).

Before the fit, at the nominal plant, each window's residuals and their Jacobian (central
differences) say what the recording can determine: a key whose factor-of-two change moves the
predictions by less than :data:`SENSITIVITY_FLOOR`, or whose effect is another key's (correlated
beyond :data:`COLLINEAR`), is refused with the reason. After the fit the intervals come from a
bootstrap over the windows, linearised at the optimum: a resample of the windows gives the
Gauss-Newton step -(sum J_w^T J_w)^-1 sum J_w^T r_w from it; the 2.5 and 97.5 % points of those
steps are the interval. A fitted key whose interval is wider than a factor of 1.15 either way
(+-1.5 mm for an offset) is reported as poorly determined and left out of the fitted section.
``latency_timer`` is not fitted: the recorded read times measure it (read time minus the Sync
Read's own wire time).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from snake_hil.calibration.prediction import Window, WindowPredictor, windows_of
from snake_hil.calibration.recording import Recording
from snake_hil.model.geometry import FloatArray
from snake_hil.scenario.sections import ADDITIVE_SPREADS, FIDELITY_KEYS, PhysicsConfig
from snake_hil.sweeps.results import Outcome

log = logging.getLogger(__name__)

#: the [plant] keys calibrate can fit (latency_timer: measured from the read times, not fitted)
FITTABLE_KEYS = (*FIDELITY_KEYS, "mass_scale")
#: the scaled space's bounds: ln 10 either way; an offset over 10 mm
LOG_BOUND = math.log(10.0)
OFFSET_SCALE = 0.01
#: the finite-difference step of the Jacobian in the scaled space (a factor of 1.25)
JACOBIAN_STEP = math.log(1.25)
#: a key is determined when its 95 % bootstrap interval stays within this factor either way
#: (offsets: within this many metres)
DETERMINED_FACTOR = 1.15
DETERMINED_OFFSET = 0.0015
BOOTSTRAP_SAMPLES = 400
#: a key whose factor-of-two change moves the predictions less than this (RMS of the scaled
#: residuals: 0.02 mm of head position, 0.0002 rad of angle) is not determined by the recording
SENSITIVITY_FLOOR = 0.02
#: two keys whose predicted effects correlate more than this cannot be told apart
COLLINEAR = 0.98


class CalibrationError(ValueError):
    """A calibration that cannot start (a bad key, too short a recording): one line."""


# --- parallel evaluations on the sweep's backends -------------------------------------------------

_PREDICTORS: dict[int, WindowPredictor] = {}


@dataclass(frozen=True)
class EvaluationTask:
    """One candidate plant's residuals on every window (a task for the sweep's backends)."""

    key: int
    recordings: tuple[Recording, ...]
    windows: tuple[Window, ...]
    values: dict[str, float]

    def execute(self) -> Outcome:
        predictor = _PREDICTORS.get(self.key)
        if predictor is None:
            _PREDICTORS.clear()
            predictor = _PREDICTORS[self.key] = WindowPredictor(list(self.recordings))
        try:
            residuals = predictor.residuals(list(self.windows), self.values)
        except Exception as err:  # a candidate the plant refuses (unstable tyre, ...): the worst score
            return Outcome("failed", error=f"{type(err).__name__}: {err}")
        return Outcome("completed", value=residuals)


class Evaluator:
    """Residuals of many candidates at once: on a sweep backend (worker processes here, a Ray cluster
    by address), or in this process with ``workers = 0``."""

    def __init__(self, recordings: list[Recording], windows: list[Window], workers: int | None = None,
                 address: str | None = None, on_evaluation: Callable[[], None] | None = None) -> None:
        self.recordings = tuple(recordings)
        self.windows = tuple(windows)
        self.key = hash((id(self), time.monotonic()))
        self.evaluations = 0
        self.on_evaluation = on_evaluation
        self._backend: Any = None
        if workers != 0:
            from snake_hil.sweeps.backends import open_backend

            self._backend = open_backend(workers, address)

    @property
    def where(self) -> str:
        return self._backend.where if self._backend is not None else "this process"

    def close(self) -> None:
        if self._backend is not None:
            self._backend.close()
            self._backend = None

    def residuals(self, candidates: Sequence[dict[str, float]]) -> list[list[FloatArray] | None]:
        """Each candidate's per-window residuals (None: the plant refused the candidate)."""
        tasks = [EvaluationTask(self.key, self.recordings, self.windows, values) for values in candidates]
        results: list[list[FloatArray] | None] = [None] * len(tasks)
        if self._backend is None:
            for index, task in enumerate(tasks):
                results[index] = task.execute().value
                self._counted()
            return results
        backend = self._backend
        waiting = list(enumerate(tasks))
        running = 0
        capacity = backend.capacity or len(tasks)
        while waiting or running:
            while waiting and running < capacity:
                index, task = waiting.pop(0)
                backend.submit(index, task)
                running += 1
            for index, outcome in backend.wait(1.0):
                running -= 1
                if outcome.completed:
                    results[index] = outcome.value
                else:
                    log.info("candidate %d: %s", index, outcome.error)
                self._counted()
        return results

    def _counted(self) -> None:
        self.evaluations += 1
        if self.on_evaluation is not None:
            self.on_evaluation()


# --- the scaled space ----------------------------------------------------------------------------

@dataclass(frozen=True)
class KeySpace:
    """The keys being fitted, their nominal values and the map to and from the scaled space."""

    keys: tuple[str, ...]
    nominal: dict[str, float]

    def values(self, x: Sequence[float] | FloatArray) -> dict[str, float]:
        out = {}
        for key, xi in zip(self.keys, x, strict=True):
            if key in ADDITIVE_SPREADS:
                out[key] = self.nominal[key] + OFFSET_SCALE * float(xi)
            else:
                out[key] = self.nominal[key] * math.exp(float(xi))
        return out

    def bounds(self) -> tuple[list[float], list[float]]:
        low = [-1.0 if k in ADDITIVE_SPREADS else -LOG_BOUND for k in self.keys]
        return low, [-v for v in low]

    def width_ok(self, key: str, low: float, high: float) -> bool:
        """Whether an interval (scaled space) pins the key as a calibration must."""
        if key in ADDITIVE_SPREADS:
            return (high - low) * OFFSET_SCALE / 2 <= DETERMINED_OFFSET
        return (high - low) / 2 <= math.log(DETERMINED_FACTOR)


# --- the linearised bootstrap --------------------------------------------------------------------

@dataclass(frozen=True)
class Linearisation:
    """Residuals and Jacobians of every window at a point of the scaled space."""

    point: FloatArray
    residuals: list[FloatArray]
    jacobians: list[FloatArray]

    def bootstrap(self, samples: int, rng: np.random.Generator) -> FloatArray:
        """Points (samples, d): a Gauss-Newton step from the point on each resample of the windows."""
        grams = np.array([j.T @ j for j in self.jacobians])
        pulls = np.array([j.T @ r for j, r in zip(self.jacobians, self.residuals, strict=True)])
        count = len(self.jacobians)
        out = np.zeros((samples, len(self.point)))
        for b in range(samples):
            pick = rng.integers(0, count, count)
            gram, pull = grams[pick].sum(axis=0), pulls[pick].sum(axis=0)
            step = np.linalg.lstsq(gram, -pull, rcond=None)[0]
            out[b] = self.point + step
        return out


def linearise(evaluator: Evaluator, space: KeySpace, point: FloatArray,
              fixed: dict[str, float]) -> Linearisation | None:
    """Residuals and central-difference Jacobians at ``point`` (1 + 2d candidates at once)."""
    candidates = [point] + [point + s * JACOBIAN_STEP * np.eye(len(point))[k]
                            for k in range(len(point)) for s in (1, -1)]
    results = evaluator.residuals([fixed | space.values(c) for c in candidates])
    if any(r is None for r in results):
        return None
    centre = results[0]
    assert centre is not None
    jacobians = []
    for w in range(len(centre)):
        columns = []
        for k in range(len(point)):
            up, down = results[1 + 2 * k], results[2 + 2 * k]
            assert up is not None
            assert down is not None
            length = min(len(up[w]), len(down[w]), len(centre[w]))
            columns.append((up[w][:length] - down[w][:length]) / (2 * JACOBIAN_STEP))
        length = min(len(c) for c in columns)
        jacobians.append(np.stack([c[:length] for c in columns], axis=1))
    return Linearisation(point, [r[: j.shape[0]] for r, j in zip(centre, jacobians, strict=True)], jacobians)


def _screen(space: KeySpace, check: Linearisation | None) -> dict[str, str]:
    """The keys the recording cannot determine, at the nominal plant, with the reason: a factor of
    two (+-5 mm for an offset) moves the predictions by less than :data:`SENSITIVITY_FLOOR`, or
    their change is that of a more sensitive key's (correlation above :data:`COLLINEAR`)."""
    if check is None:
        return {key: "the plant refused the finite-difference candidates around nominal" for key in space.keys}
    jacobian = np.vstack(check.jacobians)
    effect = np.sqrt(np.mean(jacobian**2, axis=0)) * np.array(
        [0.5 if k in ADDITIVE_SPREADS else math.log(2.0) for k in space.keys])
    refused: dict[str, str] = {}
    for k, key in enumerate(space.keys):
        if effect[k] < SENSITIVITY_FLOOR:
            change = "+-5 mm" if key in ADDITIVE_SPREADS else "a factor of 2"
            refused[key] = (f"the recording does not determine it: {change} moves the predictions by "
                            f"{effect[k]:.3f} (RMS, scaled), under {SENSITIVITY_FLOOR}")
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = np.atleast_2d(np.corrcoef(jacobian.T))
    for k, key in enumerate(space.keys):
        for j, other in enumerate(space.keys):
            if j != k and key not in refused and other not in refused and effect[j] >= effect[k] \
                    and abs(correlation[k, j]) > COLLINEAR:
                refused[key] = (f"the recording cannot tell it from {other}: their effects correlate "
                                f"{correlation[k, j]:.3f}")
    return refused


def _objective(residuals: list[FloatArray] | None) -> float:
    if residuals is None:
        return math.inf
    total = sum(float(r @ r) for r in residuals)
    return total / max(1, sum(len(r) for r in residuals))


def window_errors(residuals: list[FloatArray]) -> FloatArray:
    """Each window's prediction error: the RMS of its scaled residuals."""
    out: FloatArray = np.array([math.sqrt(float(r @ r) / max(1, len(r))) for r in residuals])
    return out


# --- the calibration -----------------------------------------------------------------------------

@dataclass
class KeyResult:
    """One key's calibration: nominal, fitted, its interval and whether the data determine it."""

    key: str
    nominal: float
    value: float | None
    interval: tuple[float, float] | None
    determined: bool
    how: str  # "fitted", "measured" or "refused"
    reason: str = ""


@dataclass
class CalibrationResult:
    """What :func:`calibrate` found (see :mod:`snake_hil.calibration.report` for its files)."""

    keys: list[KeyResult]
    windows: list[Window]
    #: per window: prediction error before (nominal) and after (fitted) [scaled RMS]
    error_before: FloatArray
    error_after: FloatArray
    evaluations: int
    wall_s: float
    where: str
    recordings: list[Recording]
    fitted: dict[str, float] = field(default_factory=dict)
    #: held-out recordings' windows and their errors before and after (empty without any)
    held_out_windows: list[Window] = field(default_factory=list)
    held_out_before: FloatArray = field(default_factory=lambda: np.zeros(0))
    held_out_after: FloatArray = field(default_factory=lambda: np.zeros(0))

    @property
    def improvement(self) -> float:
        """Mean window error before over after."""
        return float(np.mean(self.error_before)) / max(float(np.mean(self.error_after)), 1e-12)

    @property
    def held_out_improvement(self) -> float | None:
        if not len(self.held_out_after):
            return None
        return float(np.mean(self.held_out_before)) / max(float(np.mean(self.held_out_after)), 1e-12)


def parse_keys(text: str | Sequence[str]) -> tuple[str, ...]:
    """``KEY[,KEY...]`` -> the keys, each one calibrate can fit (CalibrationError naming the rest)."""
    keys = tuple(k.strip() for k in (text.split(",") if isinstance(text, str) else text) if k.strip())
    if not keys:
        raise CalibrationError("--fit: name at least one [plant] key")
    unknown = [k for k in keys if k not in FITTABLE_KEYS]
    if unknown:
        raise CalibrationError(f"--fit {','.join(unknown)}: not a key calibrate fits; choose from "
                               f"{', '.join(FITTABLE_KEYS)}")
    if len(set(keys)) != len(keys):
        raise CalibrationError(f"--fit {','.join(keys)}: a key is named twice")
    return keys


def measured_latency_timer(recordings: list[Recording]) -> tuple[float, tuple[float, float]]:
    """The USB adapter's latency timer from the recorded read times: each tick's read time minus the
    Sync Read's wire time on the default wiring (:func:`snake_hil.wire.dynamixel.budget.tick_budget`),
    its median, with a bootstrap interval over the recordings' seconds."""
    from snake_hil.wire.dynamixel.budget import tick_budget
    from snake_hil.wire.wiring import default_wiring

    excess = []
    for recording in recordings:
        wiring = default_wiring(recording.n)
        budget = tick_budget([s.id for s in wiring.servos], int(float(wiring.protocol)), wiring.baud,
                             recording.scenario.run.control_rate)
        excess.append(np.maximum(recording.read - budget.exchanges[0].total_s, 0.0))
    values = np.concatenate(excess)
    rng = np.random.default_rng(0)
    per_second = np.array_split(values, max(1, len(values) // 50))
    medians = [float(np.median(np.concatenate([per_second[i] for i in rng.integers(0, len(per_second),
                                                                                 len(per_second))])))
               for _ in range(200)]
    return float(np.median(values)), (float(np.percentile(medians, 2.5)), float(np.percentile(medians, 97.5)))


def calibrate(recordings: list[Recording], keys: Sequence[str], *, budget: int = 120, window: float = 2.0,
              max_windows: int | None = 12, skip: float = 3.0, workers: int | None = None, address: str | None = None,
              nominal: PhysicsConfig | None = None, held_out: list[Recording] | None = None, seed: int = 0,
              progress: Callable[[int, int], None] | None = None) -> CalibrationResult:
    """Fit ``keys`` of the plant to ``recordings`` (see the module docstring).

    ``budget``: candidate plants the optimiser may evaluate (the identifiability check and the
    intervals take 1 + 2d more each); ``window`` [s] and ``max_windows`` (spread evenly over the
    recordings; None: all) after the first ``skip`` seconds of each; ``nominal``: the plant to
    start from (default: the first recording's [plant]); ``held_out``: recordings scored before
    and after, not fitted; ``progress(done, total)``: after every evaluation."""
    import cma

    start = time.perf_counter()
    keys = parse_keys(keys)
    if budget < 4:
        raise CalibrationError(f"--budget {budget}: at least 4 evaluations")
    if not recordings:
        raise CalibrationError("no recording to calibrate from")
    n = recordings[0].n
    if any(r.n != n for r in recordings + (held_out or [])):
        raise CalibrationError("the recordings are of robots with different numbers of links")
    nominal = nominal or recordings[0].scenario.plant
    measured = [k for k in keys if k == "latency_timer"]
    fit_keys = tuple(k for k in keys if k != "latency_timer")
    windows = windows_of(recordings, window, skip)
    if len(windows) < 4:
        raise CalibrationError(f"{len(windows)} window(s) of {window:g} s in the recordings: at least 4 are needed "
                               "(record longer, or use shorter windows)")
    if max_windows is not None and len(windows) > max_windows:
        pick = np.linspace(0, len(windows) - 1, max_windows).round().astype(int)
        windows = [windows[i] for i in sorted(set(pick))]
    base = {k: getattr(nominal, k) for k in FITTABLE_KEYS if k != "latency_timer"}
    rng = np.random.default_rng(seed)
    results: list[KeyResult] = []
    fitted: dict[str, float] = {}
    for key in measured:
        value, interval = measured_latency_timer(recordings)
        fitted[key] = value
        results.append(KeyResult(key, nominal.latency_timer, value, interval, True, "measured",
                                 "from the recorded read times"))
    d = len(fit_keys)
    total = (1 + 2 * d) * 2 + budget + 2 if d else 2
    done = [0]

    def counted() -> None:
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    evaluator = Evaluator(recordings, windows, workers, address, on_evaluation=counted)
    try:
        nominal_values = dict(base)
        before_residuals = evaluator.residuals([nominal_values])[0]
        if before_residuals is None:
            raise CalibrationError("the nominal plant cannot be built for these recordings")
        error_before = window_errors(before_residuals)
        after_values = dict(nominal_values)
        if d:
            space = KeySpace(fit_keys, {k: base[k] for k in fit_keys})
            zero = np.zeros(d)
            check = linearise(evaluator, space, zero, base)
            refused = _screen(space, check)
            kept = tuple(k for k in fit_keys if k not in refused)
            for key in fit_keys:
                if key in refused:
                    results.append(KeyResult(key, base[key], None, None, False, "refused", refused[key]))
            if kept:
                space = KeySpace(kept, {k: base[k] for k in kept})
                low, high = space.bounds()
                options = {"bounds": [low, high], "seed": seed + 1, "verbose": -9, "maxfevals": budget,
                           "popsize": max(4, 4 + int(3 * math.log(len(kept)))), "tolfun": 1e-6}
                es = cma.CMAEvolutionStrategy(np.zeros(len(kept)), 0.5, options)
                best, best_f = np.zeros(len(kept)), _objective(before_residuals)
                spent = 0
                while not es.stop() and spent < budget:
                    xs = es.ask()
                    spent += len(xs)
                    scores = [_objective(r) for r in evaluator.residuals([base | space.values(x) for x in xs])]
                    es.tell(xs, scores)
                    k_best = int(np.argmin(scores))
                    if scores[k_best] < best_f:
                        best, best_f = np.asarray(xs[k_best]), scores[k_best]
                after_values = base | space.values(best)
                final = linearise(evaluator, space, best, base)
                spread = final.bootstrap(BOOTSTRAP_SAMPLES, rng) if final is not None else None
                for k, key in enumerate(kept):
                    value = after_values[key]
                    bounds: tuple[float, float] | None = None
                    ok = True
                    if spread is not None:
                        lo, hi = np.percentile(spread[:, k], [2.5, 97.5])
                        lo, hi = max(float(lo), low[k]), min(float(hi), high[k])
                        at_low, at_high = best.copy(), best.copy()
                        at_low[k], at_high[k] = lo, hi
                        bounds = (space.values(at_low)[key], space.values(at_high)[key])
                        ok = space.width_ok(key, lo, hi)
                    if ok:
                        fitted[key] = value
                    results.append(KeyResult(key, base[key], value, bounds, ok, "fitted",
                                             "" if ok else "poorly determined: its interval is wider than "
                                             f"x{DETERMINED_FACTOR:g} either way; left at nominal"))
        after_values = base | {k: v for k, v in fitted.items() if k in base}  # the section written
        after = evaluator.residuals([after_values])[0]
        error_after = window_errors(after) if after is not None else np.full(len(windows), math.nan)
        held_windows: list[Window] = []
        held_before = held_after = np.zeros(0)
        if held_out:
            scorer = Evaluator(held_out, windows_of(held_out, window, skip), 0)
            held_windows = list(scorer.windows)
            if max_windows is not None and len(held_windows) > max_windows:
                pick = np.linspace(0, len(held_windows) - 1, max_windows).round().astype(int)
                held_windows = [held_windows[i] for i in sorted(set(pick))]
                scorer.windows = tuple(held_windows)
            b, a = scorer.residuals([nominal_values, after_values])
            held_before = window_errors(b) if b is not None else np.zeros(0)
            held_after = window_errors(a) if a is not None else np.zeros(0)
        where = evaluator.where
    finally:
        evaluator.close()
    order = {k: i for i, k in enumerate(keys)}
    results.sort(key=lambda r: order[r.key])
    return CalibrationResult(results, windows, error_before, error_after, evaluator.evaluations + 0,
                             time.perf_counter() - start, where, recordings, fitted, held_windows, held_before,
                             held_after)


def fitted_plant(nominal: PhysicsConfig, result: CalibrationResult) -> PhysicsConfig:
    """``nominal`` with the fitted and measured values."""
    changes: dict[str, Any] = dict(result.fitted)
    return dataclasses.replace(nominal, **changes)
