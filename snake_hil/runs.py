"""The run folder of DESIGN.md: scenario.toml, log.csv, events.jsonl, summary.json and figures.

``runs/<UTC time>-<scenario>/`` is created at start. Every control tick appends one row to
``log.csv``; rows are flushed to the OS at least once per simulated second and at every event, so
an interrupted process loses at most the last second. ``summary.json`` is written when the run
ends, however it ends (completed, Ctrl-C, error), from statistics accumulated tick by tick.

Both JSON files are strict JSON whatever the run produced: a diverged run's NaN and infinite
values are written as ``null`` (:func:`json_safe`), never as the non-standard ``NaN``/``Infinity``.
What must not be cut in the middle (a run folder's end, a safe stop, a recording's batch) is
written under :func:`signals_deferred`.
"""

from __future__ import annotations

import contextlib
import csv
import datetime as dt
import json
import logging
import math
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from snake_hil.model.geometry import FloatArray

log = logging.getLogger(__name__)

LOG_NAME = "log.csv"
EVENTS_NAME = "events.jsonl"
SUMMARY_NAME = "summary.json"
SCENARIO_NAME = "scenario.toml"
#: the simulated robot's ground truth, in runs that simulate one (snake_hil.sim.ground_truth)
GROUND_TRUTH_NAME = "plant.csv"
#: a script session's test record: its steps, measurements with limits and outcome (snake_hil.api.sessions)
RECORD_NAME = "record.json"


def log_columns(n: int) -> list[str]:
    """Columns of log.csv for an n-link robot, in order."""
    joints = range(1, n)
    return (
        ["t", "x_h", "y_h", "theta_h", "x_hd", "y_hd", "theta_hd"]
        + [f"phi_{i}" for i in joints]
        + [f"phi_d_{i}" for i in joints]
        + [f"psi_{i}" for i in joints]
        + ["sigma"]
        + [f"f_{i}" for i in range(1, n + 1)]
        + ["d", "k"]
        + [f"u_{i}" for i in joints]
    )


@dataclass
class RunStats:
    """Summary statistics accumulated one tick at a time (so a stopped run still has them)."""

    n: int
    ticks: int = 0
    t_first: float = math.nan
    t_last: float = math.nan
    max_f: FloatArray = field(init=False)
    sum_f: FloatArray = field(init=False)
    sum_e2: FloatArray = field(init=False)
    min_d: float = math.inf
    min_k: float = math.inf
    modes_used: set[int] = field(default_factory=set)
    mode_switches: int = 0
    decisions: int = 0
    decisions_without_admissible_mode: int = 0
    #: decisions computed ahead of their switching time: how many were applied late, and the
    #: longest compute time of one [s]
    decisions_late: int = 0
    decision_compute_max_s: float = 0.0
    _last_sigma: int | None = None

    def __post_init__(self) -> None:
        self.max_f = np.zeros(self.n)
        self.sum_f = np.zeros(self.n)
        self.sum_e2 = np.zeros(3)

    def add_tick(self, t: float, f: FloatArray, e: FloatArray, d: float, k: float, sigma: int) -> None:
        if self.ticks == 0:
            self.t_first = t
        self.ticks += 1
        self.t_last = t
        np.maximum(self.max_f, f, out=self.max_f)
        self.sum_f += f
        self.sum_e2 += e * e
        if d < self.min_d:
            self.min_d = d
        if k < self.min_k:
            self.min_k = k
        self.modes_used.add(sigma)
        if self._last_sigma is not None and sigma != self._last_sigma:
            self.mode_switches += 1
        self._last_sigma = sigma

    def add_decision(self, kept_because_none_admissible: bool, late_ticks: int = 0, compute_s: float = 0.0) -> None:
        self.decisions += 1
        if kept_because_none_admissible:
            self.decisions_without_admissible_mode += 1
        if late_ticks > 0:
            self.decisions_late += 1
        self.decision_compute_max_s = max(self.decision_compute_max_s, compute_s)

    def as_dict(self) -> dict[str, Any]:
        ticks = max(self.ticks, 1)
        return {
            "ticks": self.ticks,
            "max_f": [float(v) for v in self.max_f],
            "mean_f": [float(v) for v in self.sum_f / ticks],
            "rms_e": [float(v) for v in np.sqrt(self.sum_e2 / ticks)],
            "min_d": _finite_or_none(self.min_d),
            "min_k": _finite_or_none(self.min_k),
            "modes_used": sorted(self.modes_used),
            "mode_switches": self.mode_switches,
            "decisions": self.decisions,
            "decisions_without_admissible_mode": self.decisions_without_admissible_mode,
            "decisions_late": self.decisions_late,
            "decision_compute_max_ms": round(self.decision_compute_max_s * 1e3, 3),
        }


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


def json_safe(value: Any) -> Any:
    """``value`` as plain JSON data: numpy scalars and arrays become Python numbers and lists,
    tuples become lists, dict keys strings, and every non-finite float (NaN, +/-inf) ``None``.

    Raises TypeError for anything else that JSON cannot hold.
    """
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {_json_key(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    raise TypeError(f"not JSON serialisable: {value!r}")


def _json_key(key: Any) -> str:
    if isinstance(key, np.generic):
        key = key.item()
    if isinstance(key, str):
        return key
    if isinstance(key, (bool, int, float)) or key is None:
        return json.dumps(json_safe(key))  # as json.dumps writes keys: "1", "true", "null"
    raise TypeError(f"not a JSON object key: {key!r}")


def _dumps(value: Any, **options: Any) -> str:
    return json.dumps(json_safe(value), allow_nan=False, **options)


def encode_fields(fields: dict[str, Any]) -> str:
    """``fields`` as the inside of a JSON object (no braces), for :meth:`RunFolder.event`'s
    ``encoded_fields``: a large payload can be encoded away from the control loop."""
    return _dumps(fields)[1:-1]


def new_stamped_folder(root: str | Path, name: str, now: dt.datetime | None = None) -> Path:
    """``root/<UTC stamp>-<name>``, made (``-2``, ``-3``, ... when one exists already); ``root`` too."""
    stamp = (now or dt.datetime.now(dt.UTC)).strftime("%Y%m%dT%H%M%SZ")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    path, suffix = root / f"{stamp}-{name}", 1
    while True:
        try:
            path.mkdir()
            return path
        except FileExistsError:
            suffix += 1
            path = root / f"{stamp}-{name}-{suffix}"


class RunFolder:
    """Writes one run folder; use as a context manager so files are always closed."""

    def __init__(self, root: str | Path, scenario_name: str, n: int, scenario_toml: str,
                 flush_every_s: float = 1.0, now: dt.datetime | None = None) -> None:
        self.path = path = new_stamped_folder(root, scenario_name, now)
        self.n = n
        self.columns = log_columns(n)
        (path / SCENARIO_NAME).write_text(scenario_toml, encoding="utf-8")
        # held open for the run's lifetime and closed by close() / __exit__
        self._log: IO[str] = open(path / LOG_NAME, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._events: IO[str] = open(path / EVENTS_NAME, "w", encoding="utf-8")  # noqa: SIM115
        self._log.write(",".join(self.columns) + "\n")
        self._log.flush()  # a reader that looks before the first row finds the header
        self._row_format = ",".join(["%.9g"] * len(self.columns)) + "\n"
        self._flush_every_s = flush_every_s
        self._last_flush_t = -math.inf
        self.rows = 0

    def write_row(self, t: float, values: list[float]) -> None:
        if len(values) != len(self.columns):
            raise ValueError(f"log row has {len(values)} values, expected {len(self.columns)}")
        self._log.write(self._row_format % tuple(values))
        self.rows += 1
        if t - self._last_flush_t >= self._flush_every_s:
            self._log.flush()
            self._last_flush_t = t

    def event(self, t: float, kind: str, encoded_fields: str | None = None, **data: Any) -> None:
        """One events.jsonl line; ``encoded_fields`` (from :func:`encode_fields`) are appended as is."""
        record = {"t": round(t, 9) if math.isfinite(t) else t, "event": kind, **data}
        text = _dumps(record)
        if encoded_fields:
            text = f"{text[:-1]}, {encoded_fields}}}"
        self._events.write(text + "\n")
        self._events.flush()
        self._log.flush()

    def write_summary(self, summary: dict[str, Any]) -> Path:
        return _write_summary(self.path, summary)

    def close(self) -> None:
        """Close the log and the events, whatever a full disk does to their last writes (each is
        closed all the same; the first error is kept in :attr:`write_error`, logged once)."""
        for handle in (self._log, self._events):
            if handle.closed:
                continue
            try:
                handle.close()  # flushes first
            except OSError as err:
                self.failed_to_write(err)

    #: why a write of the run folder failed (None: none did)
    write_error: str | None = None

    def failed_to_write(self, err: OSError, said: bool = False) -> None:
        """A write of the folder failed (a full disk): the first reason is kept and logged once
        (``said``: the caller has said it already); the ones after it say the same."""
        if self.write_error is None:
            self.write_error = f"{err.strerror or err}"
            if not said:
                log.warning("run folder %s: cannot write to it (%s); it keeps what fits", self.path, self.write_error)

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_log(run_dir: str | Path) -> tuple[list[str], FloatArray]:
    """Columns and data (rows, columns) of a run's log.csv; a partial last line is ignored (and a
    log read before its header is written has no columns and no rows)."""
    path = Path(run_dir) / LOG_NAME
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        columns = next(reader, None)
        if columns is None:
            return [], np.zeros((0, 0))
        rows = [row for row in reader if len(row) == len(columns)]
    data = np.array(rows, dtype=float) if rows else np.zeros((0, len(columns)))
    return columns, data


def read_events(run_dir: str | Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / EVENTS_NAME
    events = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut by a kill
    return events


#: the signals held back while a run folder's end, a safe stop or a recording's batch is written
HELD_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _write_summary(run_dir: Path, summary: dict[str, Any]) -> Path:
    """``summary.json`` written whole, atomically (a reader never sees half of it)."""
    path = run_dir / SUMMARY_NAME
    write_text_atomically(path, _dumps(summary, indent=2) + "\n")
    return path


def write_text_atomically(path: Path, text: str) -> None:
    """``path`` replaced by ``text`` whole, or left as it was (OSError, and no temporary file left)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def update_summary(run_dir: str | Path, keys: dict[str, Any]) -> None:
    """Add ``keys`` to a finished run's ``summary.json`` (written whole again, atomically)."""
    path = Path(run_dir) / SUMMARY_NAME
    summary = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
    summary.update(keys)
    _write_summary(Path(run_dir), summary)


@contextlib.contextmanager
def signals_deferred(raise_after: bool = False) -> Iterator[list[int]]:
    """SIGINT and SIGTERM arriving inside are recorded (the list yielded) instead of raising; with
    ``raise_after`` they are raised again once it is left, to the handlers there were before.

    A second Ctrl-C (or the SIGINT a terminal sends the whole process group) must not abort a
    safe stop half-way. Python runs signal handlers in the main thread only: outside it this does
    nothing.
    """
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return
    previous = {sig: signal.getsignal(sig) for sig in HELD_SIGNALS}
    for sig in previous:
        signal.signal(sig, lambda number, _frame: received.append(number))
    try:
        yield received
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if raise_after:
            for number in dict.fromkeys(received):
                signal.raise_signal(number)
