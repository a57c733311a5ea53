"""The plant's ground truth against what the controller commanded: slip, lift-off, head slides.

Reads a run folder's ``log.csv`` (the controller's view, with the mode sigma in force at every
tick) and ``plant.csv`` (the plant's truth, :mod:`snake_hil.sim.ground_truth`), matched by time,
adds to every ``plant.csv`` row what the mode commanded and whether the plant did it
(``cmd_i``, ``match_i``), and adds to its ``summary.json``:

- ``sideslip_mean``, ``sideslip_p95``: the sideways speed of the wheel contacts of every link the mode
  grounds and that touches the floor, as a fraction of that wheel's forward speed -- or of the
  reference head speed when the wheel barely rolls (a slip ratio, tan of the slip angle);
- ``lift_mismatch_fraction``: the share of ticks on which a link the mode lifts touches the floor
  or a link the mode grounds carries no load;
- ``head_slip_events``: spans where the head moves against the reference direction faster than
  ``head_slip_speed`` (default: the reference head speed), with their start, end and peak speed
  in ``head_slip_spans``.

A scenario with ``[[obstacles]]`` adds the robot's contacts with them (from the per-link contact
columns, sampled once per control tick):

- ``body_contacts``: contact onsets -- a link (any of its parts, wheels included) starts touching an
  obstacle after being clear of every obstacle for at least ``CONTACT_GAP_S`` (so a link rubbing along
  a wall is one contact, not one per tick);
- ``contact_time_s`` (ticks on which any link touches, times the tick), ``max_penetration_m``,
  ``contact_impulse_Ns`` (normal force summed over ticks times the tick);
- the same four per link in ``contacts_by_link``, and the first ``LISTED_SPANS`` onsets with their
  time, link and place in ``contact_onsets``.

A run without ``plant.csv`` (kinematic, or the physical robot) gets no such keys.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.model.geometry import FloatArray
from snake_hil.model.modes import ModeSet
from snake_hil.runs import GROUND_TRUTH_NAME, read_log, update_summary, write_text_atomically

log = logging.getLogger(__name__)

#: a head slide shorter than this is not an event [s]
MIN_SLIDE_S = 0.1
#: spans listed in the summary (the count covers all)
LISTED_SPANS = 10
#: a link clear of the obstacles for less than this between two touches touched once [s]
CONTACT_GAP_S = 0.1


def read_ground_truth(run_dir: str | Path) -> tuple[list[str], FloatArray]:
    """Columns and rows of a run's plant.csv (a cut last line is ignored)."""
    path = Path(run_dir) / GROUND_TRUTH_NAME
    lines = path.read_text(encoding="utf-8").splitlines()
    columns = lines[0].split(",")
    rows = [line.split(",") for line in lines[1:]]
    data = np.array([row for row in rows if len(row) == len(columns)], dtype=float)
    return columns, data.reshape(-1, len(columns))


def _aligned(log_t: FloatArray, truth_t: FloatArray) -> FloatArray:
    """For each log tick, the index of the ground-truth row nearest in time."""
    index = np.clip(np.searchsorted(truth_t, log_t), 1, max(len(truth_t) - 1, 1))
    before = np.abs(log_t - truth_t[index - 1]) <= np.abs(truth_t[np.minimum(index, len(truth_t) - 1)] - log_t)
    out: FloatArray = np.where(before, index - 1, index)
    return out


def slides(t: FloatArray, against: FloatArray, speed: float) -> list[dict[str, float]]:
    """Spans where ``against`` (speed opposite the reference direction) exceeds ``speed``."""
    fast = against > speed
    tick = float(t[1] - t[0]) if len(t) > 1 else 0.0
    spans = []
    start = None
    for k, flag in enumerate(np.append(fast, False)):
        if flag and start is None:
            start = k
        elif not flag and start is not None:
            if t[k - 1] - t[start] >= MIN_SLIDE_S:
                peak = float(against[start:k].max())
                distance = float(against[start:k].sum() * tick)
                spans.append({"start": round(float(t[start]), 3), "end": round(float(t[k - 1]), 3),
                              "peak_speed": round(peak, 6), "distance": round(distance, 6)})
            start = None
    return spans


def annotate(run_dir: str | Path, n: int, grounded_of: Callable[[int], tuple[int, ...]]) -> None:
    """Add to every plant.csv row what the controller commanded then (``cmd_i``: 1 grounded, 0
    lifted; from the log tick nearest in time) and whether the plant did it (``match_i``)."""
    path = Path(run_dir) / GROUND_TRUTH_NAME
    columns, log = read_log(run_dir)
    lines = path.read_text(encoding="utf-8").splitlines()
    header = lines[0].split(",")
    if not len(log) or f"cmd_{n}" in header:
        return
    truth_columns, truth = read_ground_truth(run_dir)
    links = range(2, n + 1)
    rows = [line for line in lines[1:] if len(line.split(",")) == len(header)][: len(truth)]
    nearest = _aligned(truth[:, 0], log[:, columns.index("t")]).astype(int)
    sigma = log[:, columns.index("sigma")].astype(int)
    touch_at = [truth_columns.index(f"touch_{i}") for i in links]
    out = [",".join([*header, *(f"cmd_{i}" for i in links), *(f"match_{i}" for i in links)])]
    for line, values, tick in zip(rows, truth, nearest, strict=True):
        commanded = [int(i in grounded_of(int(sigma[tick]))) for i in links]
        matched = [int(c == int(values[k] > 0.5)) for c, k in zip(commanded, touch_at, strict=True)]
        out.append(",".join([line, *map(str, commanded), *map(str, matched)]))
    write_text_atomically(path, "\n".join(out) + "\n")  # a full disk leaves the file as it was


def ground_truth_summary(run_dir: str | Path, n: int, reference_speed: float,
                         grounded_of: Callable[[int], tuple[int, ...]],
                         head_slip_speed: float | None = None) -> dict[str, Any]:
    """The keys above, computed from the run folder's two logs."""
    columns, log = read_log(run_dir)
    truth_columns, truth = read_ground_truth(run_dir)
    if len(log) == 0 or len(truth) == 0:
        return {}
    col = {name: i for i, name in enumerate(truth_columns)}
    rows = truth[_aligned(log[:, columns.index("t")], truth[:, col["t"]]).astype(int)]
    links = range(2, n + 1)
    slip = rows[:, [col[f"slip_{i}"] for i in links]]
    forward = rows[:, [col[f"fwd_{i}"] for i in links]]
    touch = rows[:, [col[f"touch_{i}"] for i in links]] > 0.5  # carries load: a wheel above the threshold
    sigma = log[:, columns.index("sigma")].astype(int)
    commanded = np.array([[i in grounded_of(s) for i in links] for s in sigma])
    ratio = slip / np.maximum(np.abs(forward), reference_speed)
    sampled = ratio[commanded & touch]
    mismatch = (commanded != touch).any(axis=1)  # lifted but touching, or grounded but carrying nothing
    # the head against the reference: the reference direction from the desired head positions
    t = log[:, columns.index("t")]
    desired = log[:, [columns.index("x_hd"), columns.index("y_hd")]]
    direction = np.gradient(desired, t, axis=0) if len(t) > 1 else np.zeros_like(desired)
    norm = np.linalg.norm(direction, axis=1, keepdims=True)
    direction = np.divide(direction, norm, out=np.zeros_like(direction), where=norm > 0)
    against = -np.einsum("ij,ij->i", rows[:, [col["head_vx"], col["head_vy"]]], direction)
    spans = slides(t, against, head_slip_speed if head_slip_speed is not None else reference_speed)
    return {
        "sideslip_mean": float(sampled.mean()) if sampled.size else None,
        "sideslip_p95": float(np.percentile(sampled, 95)) if sampled.size else None,
        "lift_mismatch_fraction": float(mismatch.mean()),
        "head_slip_events": len(spans),
        "head_slip_spans": spans[:LISTED_SPANS],
        "ticks_with_body_on_floor": int((rows[:, col["body_contacts"]] > 0).sum()),
        "ground_truth_rows": len(truth),
    }


def contact_summary(run_dir: str | Path, n: int) -> dict[str, Any]:
    """The obstacle-contact keys above, from the run folder's plant.csv."""
    columns, truth = read_ground_truth(run_dir)
    if len(truth) == 0:
        return {}
    col = {name: i for i, name in enumerate(columns)}
    t = truth[:, col["t"]]
    tick = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    force = truth[:, [col[f"obst_force_{i}"] for i in range(1, n + 1)]]
    depth = truth[:, [col[f"obst_pen_{i}"] for i in range(1, n + 1)]]
    where = np.stack([truth[:, [col[f"obst_x_{i}"] for i in range(1, n + 1)]],
                      truth[:, [col[f"obst_y_{i}"] for i in range(1, n + 1)]]], axis=-1)
    touching = np.isfinite(where[..., 0])
    gap_ticks = max(1, round(CONTACT_GAP_S / tick)) if tick > 0 else 1
    onsets: list[dict[str, Any]] = []
    by_link: dict[str, dict[str, Any]] = {}
    for link in range(n):
        ticks = np.flatnonzero(touching[:, link])
        starts = ticks[np.concatenate([[True], np.diff(ticks) > gap_ticks])] if len(ticks) else ticks
        onsets += [{"t": round(float(t[k]), 3), "link": link + 1, "x": round(float(where[k, link, 0]), 4),
                    "y": round(float(where[k, link, 1]), 4)} for k in starts]
        by_link[str(link + 1)] = {
            "contacts": len(starts),
            "contact_time_s": round(len(ticks) * tick, 6),
            "max_penetration_m": float(depth[:, link].max()),
            "contact_impulse_Ns": float(np.nan_to_num(force[:, link]).sum() * tick),
        }
    onsets.sort(key=lambda onset: (onset["t"], onset["link"]))
    return {
        "body_contacts": len(onsets),
        "contact_time_s": round(float(touching.any(axis=1).sum() * tick), 6),
        "max_penetration_m": float(depth.max()),
        "contact_impulse_Ns": float(np.nan_to_num(force).sum() * tick),
        "contacts_by_link": by_link,
        "contact_onsets": onsets[:LISTED_SPANS],
    }


def add_ground_truth(result: Any, scenario: Any) -> dict[str, Any]:
    """Add the ground-truth keys to a finished run's summary (file and ``result.summary``)."""
    run_dir = Path(result.run_dir)
    if not (run_dir / GROUND_TRUTH_NAME).exists():
        return {}
    modes = ModeSet.for_robot(scenario.robot.n)

    def grounded_of(number: int) -> tuple[int, ...]:
        return modes.by_number(number).grounded

    keys = ground_truth_summary(run_dir, scenario.robot.n, scenario.reference.speed, grounded_of)
    if scenario.obstacles:
        keys.update(contact_summary(run_dir, scenario.robot.n))
    result.summary.update(keys)
    try:  # a full disk: the summary in memory has them (the report says them), the folder what fits
        annotate(run_dir, scenario.robot.n, grounded_of)
        update_summary(run_dir, keys)
    except OSError as err:
        log.info("run folder %s: the ground truth's keys cannot be written (%s)", run_dir, err.strerror or err)
        result.summary.setdefault("run_folder_error", f"{err.strerror or err}")
    return keys
