"""A sweep's results: one :class:`Outcome` per run, grouped, compared and written out.

- ``sweep.csv``: one row per run, in plan order (:data:`CSV_COLUMNS`, with one column per swept
  parameter after ``seed``). ``status`` is ``completed``; the run's own ``stop_reason`` when it
  stopped early (``safe_stop``, ``diverged``, ``error``, ``interrupted``, ...); ``failed`` when its
  task raised or its worker died (``error`` says what, type and message); ``cancelled`` when the
  sweep was interrupted before the run finished.
- ``sweep.json``: the plan, the counts, and per group (one scenario with one combination of the
  swept values) ``count``, ``completed``, ``failed``, ``cancelled`` and, over the completed runs,
  the statistics (:func:`snake_hil.sweeps.stats.describe`) of every :data:`METRICS` key that the
  runs report; then the Case 2 / Case 1 ratios of the mean worst max f_i between groups of the same
  n and the same swept values (``controller.case`` aside).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from snake_hil.sweeps import stats
from snake_hil.sweeps.plan import RunSpec, SweepPlan, Variant, format_value

#: the per-run figures that get group statistics: worst max f_i (max over the links of the
#: summary's max_f), the plant's sideslip and lift-mismatch figures when a mode reports them, and
#: the obstacle contacts (onsets, time in contact) when the scenario has obstacles
METRICS = ("worst_max_f", "sideslip_mean", "lift_mismatch_fraction", "body_contacts", "contact_time_s")
CSV_NAME, JSON_NAME = "sweep.csv", "sweep.json"
CSV_COLUMNS = ("run", "scenario", "seed", "case", "n", "mode", "group", "status", "completed", "error",
               "worst_max_f", "mean_f", "sideslip_mean", "lift_mismatch_fraction", "body_contacts", "contact_time_s",
               "max_penetration_m", "contact_impulse_Ns", "duration_s", "wall_s", "host",
               "run_dir")


def _number(value: Any) -> float | None:
    """A finite float, or None (absent, null, NaN, not a number)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def _reduce(values: Any, how: str) -> float | None:
    if not isinstance(values, (list, tuple)) or not values:
        return None
    numbers = [_number(v) for v in values]
    if any(v is None for v in numbers):
        return None
    clean = [v for v in numbers if v is not None]
    return max(clean) if how == "max" else sum(clean) / len(clean)


@dataclass(frozen=True)
class Outcome:
    """What became of one run (what a worker sends back: a few numbers, not the log)."""

    status: str
    error: str = ""
    worst_max_f: float | None = None
    mean_f: float | None = None
    sideslip_mean: float | None = None
    lift_mismatch_fraction: float | None = None
    body_contacts: float | None = None
    contact_time_s: float | None = None
    max_penetration_m: float | None = None
    contact_impulse: float | None = None
    duration_s: float | None = None
    wall_s: float | None = None
    host: str = ""
    run_dir: str = ""
    #: what a task that is not a run computed (a calibration's residuals); None for a run
    value: Any = None

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    @property
    def failed(self) -> bool:
        return self.status not in ("completed", "cancelled")


def outcome_from_summary(summary: Mapping[str, Any], run_dir: str | Path, wall_s: float, host: str) -> Outcome:
    """A run's outcome from its summary.json contents."""
    completed = bool(summary.get("completed"))
    status = "completed" if completed else str(summary.get("stop_reason") or "error")
    error = "" if completed else str(summary.get("stop_detail") or status)
    return Outcome(
        status, error,
        worst_max_f=_reduce(summary.get("max_f"), "max"),
        mean_f=_reduce(summary.get("mean_f"), "mean"),
        sideslip_mean=_number(summary.get("sideslip_mean")),
        lift_mismatch_fraction=_number(summary.get("lift_mismatch_fraction")),
        body_contacts=_number(summary.get("body_contacts")),
        contact_time_s=_number(summary.get("contact_time_s")),
        max_penetration_m=_number(summary.get("max_penetration_m")),
        contact_impulse=_number(summary.get("contact_impulse_Ns")),
        duration_s=_number(summary.get("duration_s")),
        wall_s=wall_s, host=host, run_dir=str(run_dir),
    )


def describe_error(err: BaseException) -> str:
    """``Type: message`` on one line (the first line of the message)."""
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__


def failed(error: str, wall_s: float | None = None, host: str = "") -> Outcome:
    return Outcome("failed", error, wall_s=wall_s, host=host)


CANCELLED = Outcome("cancelled", "the sweep was stopped before this run finished")


# --- the table -----------------------------------------------------------------------------------

def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.9g}"
    return value


def csv_columns(plan: SweepPlan) -> list[str]:
    columns = list(CSV_COLUMNS)
    at = columns.index("seed") + 1
    return columns[:at] + [p.name for p in plan.parameters] + columns[at:]


def csv_row(spec: RunSpec, outcome: Outcome, mode: str) -> dict[str, Any]:
    variant = spec.variant
    row: dict[str, Any] = {
        "run": spec.index, "scenario": variant.name, "seed": spec.seed, "case": variant.case, "n": variant.n,
        "mode": mode, "group": variant.index, "status": outcome.status, "completed": outcome.completed,
        "error": outcome.error, "worst_max_f": outcome.worst_max_f, "mean_f": outcome.mean_f,
        "sideslip_mean": outcome.sideslip_mean, "lift_mismatch_fraction": outcome.lift_mismatch_fraction,
        "body_contacts": outcome.body_contacts, "contact_time_s": outcome.contact_time_s,
        "max_penetration_m": outcome.max_penetration_m, "contact_impulse_Ns": outcome.contact_impulse,
        "duration_s": outcome.duration_s, "wall_s": outcome.wall_s, "host": outcome.host, "run_dir": outcome.run_dir,
    }
    row.update({name: format_value(value) for name, value in variant.settings})
    return {key: _cell(value) for key, value in row.items()}


def write_csv(path: Path, plan: SweepPlan, outcomes: Sequence[Outcome]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=csv_columns(plan))
        writer.writeheader()
        for spec, outcome in zip(plan.runs, outcomes, strict=True):
            writer.writerow(csv_row(spec, outcome, plan.mode))
    return path


# --- groups and ratios ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Group:
    """One variant's runs (its seeds) and their statistics."""

    variant: Variant
    outcomes: tuple[Outcome, ...]
    #: metric -> statistics over the completed runs that report it (absent metrics are left out)
    statistics: dict[str, stats.Described]

    def values(self, metric: str) -> list[float]:
        return _metric_values(self.outcomes, metric)

    def as_dict(self, mode: str) -> dict[str, Any]:
        v = self.variant
        return {
            "group": v.index, "label": v.label, "scenario": v.name, "source": v.source, "case": v.case, "n": v.n,
            "mode": mode, "parameters": v.parameters, "count": len(self.outcomes),
            "completed": sum(o.completed for o in self.outcomes), "failed": sum(o.failed for o in self.outcomes),
            "cancelled": sum(o.status == "cancelled" for o in self.outcomes),
            **{metric: described.as_dict() for metric, described in self.statistics.items()},
        }


def _metric_values(outcomes: Sequence[Outcome], metric: str) -> list[float]:
    values = (getattr(o, metric) for o in outcomes if o.completed)
    return [v for v in values if v is not None]


def groups(plan: SweepPlan, outcomes: Sequence[Outcome]) -> list[Group]:
    """One group per variant, in plan order, with the statistics of its completed runs."""
    by_variant: dict[int, list[Outcome]] = {v.index: [] for v in plan.variants}
    for spec, outcome in zip(plan.runs, outcomes, strict=True):
        by_variant[spec.variant.index].append(outcome)
    found = []
    for variant in plan.variants:
        mine = tuple(by_variant[variant.index])
        statistics = {}
        for metric in METRICS:
            values = _metric_values(mine, metric)
            if values or metric == "worst_max_f":
                statistics[metric] = stats.describe(values)
        found.append(Group(variant, mine, statistics))
    return found


@dataclass(frozen=True)
class RatioRow:
    """Case 2 / Case 1 of the mean worst max f_i between two groups of the same n and settings, and
    of the mean obstacle contact onsets when both groups report them."""

    case1: Group
    case2: Group
    ratio: stats.Ratio
    contacts: stats.Ratio | None = None

    @property
    def label(self) -> str:
        settings = self.case2.variant.settings_label
        return f"n={self.case2.variant.n}" + (f" {settings}" if settings else "")

    def as_dict(self) -> dict[str, Any]:
        c1, c2 = self.case1.variant, self.case2.variant
        return {
            "n": c2.n, "parameters": _comparable(c2), "case2": c2.label, "case1": c1.label,
            "case2_group": c2.index, "case1_group": c1.index,
            "count_case2": len(self.case2.values("worst_max_f")), "count_case1": len(self.case1.values("worst_max_f")),
            "ratio": self.ratio.value, "ci95": list(self.ratio.ci) if self.ratio.ci is not None else None,
            **({"body_contacts_ratio": self.contacts.value,
                "body_contacts_ci95": list(self.contacts.ci) if self.contacts.ci is not None else None}
               if self.contacts is not None else {}),
        }


def _comparable(variant: Variant) -> dict[str, Any]:
    """The swept values that must match for two groups to be compared (the case aside)."""
    return {name: value for name, value in variant.settings if name != "controller.case"}


def ratios(found: Sequence[Group]) -> list[RatioRow]:
    """Every (Case 1, Case 2) pair of groups with the same n and swept values (the case aside)."""
    rows = []
    for case2 in (g for g in found if g.variant.case == 2):
        for case1 in (g for g in found if g.variant.case == 1):
            if case1.variant.n != case2.variant.n or _comparable(case1.variant) != _comparable(case2.variant):
                continue
            ratio = stats.ratio_of_means(case2.values("worst_max_f"), case1.values("worst_max_f"))
            contacts = None
            if case2.values("body_contacts") and case1.values("body_contacts"):
                contacts = stats.ratio_of_means(case2.values("body_contacts"), case1.values("body_contacts"))
            rows.append(RatioRow(case1, case2, ratio, contacts))
    return rows


def write_json(path: Path, plan: SweepPlan, outcomes: Sequence[Outcome], found: Sequence[Group],
               pairs: Sequence[RatioRow], sweep: Mapping[str, Any]) -> dict[str, Any]:
    document = {
        "sweep": {
            **plan.as_dict(), **sweep,
            "completed": sum(o.completed for o in outcomes), "failed": sum(o.failed for o in outcomes),
            "cancelled": sum(o.status == "cancelled" for o in outcomes),
            "bootstrap": {"statistic": "mean", "method": "percentile", "resamples": stats.RESAMPLES,
                          "level": stats.LEVEL, "seed": stats.SEED,
                          "ratio": "case 2 / case 1 of the mean worst max f, each group resampled independently"},
        },
        "groups": [g.as_dict(plan.mode) for g in found],
        "ratios": [r.as_dict() for r in pairs],
    }
    path.write_text(json.dumps(document, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return document


__all__ = ["CANCELLED", "CSV_COLUMNS", "CSV_NAME", "JSON_NAME", "METRICS", "Group", "Outcome", "RatioRow",
           "csv_columns", "describe_error", "failed", "groups", "outcome_from_summary", "ratios", "write_csv",
           "write_json"]
