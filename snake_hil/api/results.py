"""A finished run as a script reads it: :class:`Result` (the run folder's files, loaded).

What the CLI writes is what a result reads: ``summary.json`` as attributes, ``log.csv`` and
``plant.csv`` as numpy record arrays with named columns, ``events.jsonl`` as :class:`Event` s,
and a session's ``record.json``. Nothing is computed here that the run did not write.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.runs import GROUND_TRUTH_NAME, RECORD_NAME, read_events, read_log

__all__ = ["Event", "Result", "read_table"]


@dataclass(frozen=True)
class Event:
    """One event of a run (a line of ``events.jsonl``): its time [s], kind and fields."""

    t: float
    kind: str
    fields: Mapping[str, Any] = field(default_factory=dict)

    def matches(self, kind: str, **fields: Any) -> bool:
        """This is a ``kind`` event whose fields include ``fields`` (``fault="watchdog_expired"``)."""
        return self.kind == kind and all(self.fields.get(key) == value for key, value in fields.items())

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


def read_table(path: Path) -> np.recarray[Any, Any]:
    """A CSV of numbers with a header line (``log.csv``, ``plant.csv``) as a record array: one
    named float column per header field (``table.t``, ``table["f_1"]``); empty if only the header."""
    with path.open(encoding="utf-8") as handle:
        header = handle.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return _named(header, data)


def _named(columns: list[str], data: Any) -> np.recarray[Any, Any]:
    """Rows of floats as a record array whose fields are the columns."""
    columns = columns or ["t"]
    rows = np.asarray(data, dtype=float).reshape(-1, len(columns))
    table = np.zeros(len(rows), dtype=[(name, float) for name in columns])
    for i, name in enumerate(columns):
        table[name] = rows[:, i]
    named: np.recarray[Any, Any] = table.view(np.recarray)
    return named


class Result:
    """A run folder, read: what ``snake_hil.run`` returns and a session leaves.

    ``result.max_f``, ``result.stop_reason``, ... are the summary's keys (``summary.json``);
    ``result.log`` and ``result.ground_truth`` the per-tick tables; ``result.events`` every event.
    The files are read when first asked for."""

    def __init__(self, run_dir: str | Path, summary: Mapping[str, Any] | None = None) -> None:
        self.run_dir = Path(run_dir)
        self.summary: dict[str, Any] = dict(summary) if summary is not None else json.loads(
            (self.run_dir / "summary.json").read_text(encoding="utf-8"))
        self._log: np.recarray[Any, Any] | None = None
        self._truth: np.recarray[Any, Any] | None = None
        self._events: list[Event] | None = None

    def __getattr__(self, name: str) -> Any:
        summary = self.__dict__.get("summary", {})
        if name in summary:
            return summary[name]
        raise AttributeError(f"{type(self).__name__} has no {name!r} (nor has summary.json: "
                             f"{', '.join(sorted(summary)[:12])}, ...)")

    def __repr__(self) -> str:
        return (f"Result({str(self.run_dir)!r}, stop_reason={self.summary.get('stop_reason')!r}, "
                f"duration_s={self.summary.get('duration_s')!r})")

    @property
    def completed(self) -> bool:
        """The run ended as planned (its duration, or a script that ended it)."""
        return bool(self.summary.get("completed"))

    @property
    def log(self) -> np.recarray[Any, Any]:
        """``log.csv``: one row per control tick, columns t, x_h, ..., f_1..f_n, d, k, u_1.. by name."""
        if self._log is None:
            columns, data = read_log(self.run_dir)
            self._log = _named(columns, data)
        return self._log

    @property
    def ground_truth(self) -> np.recarray[Any, Any] | None:
        """``plant.csv`` (a simulated plant's loads, slips, contacts on the run's time axis); None
        where the run had no plant of its own (the robot)."""
        path = self.run_dir / GROUND_TRUTH_NAME
        if self._truth is None and path.is_file():
            self._truth = read_table(path)
        return self._truth

    @property
    def events(self) -> list[Event]:
        """Every event of ``events.jsonl``, in order."""
        if self._events is None:
            self._events = [Event(float(e.pop("t")), str(e.pop("event")), e) for e in read_events(self.run_dir)]
        return self._events

    def events_of(self, kind: str, **fields: Any) -> list[Event]:
        """The events of one kind (and with these fields)."""
        return [e for e in self.events if e.matches(kind, **fields)]

    @property
    def record(self) -> dict[str, Any] | None:
        """A session's test record (``record.json``): its steps, measurements and outcome; None
        for a run no script drove."""
        path = self.run_dir / RECORD_NAME
        if not path.is_file():
            return None
        record: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        return record
