"""The run folder's JSON files stay valid JSON whatever the run produced (NaN, inf, numpy values)."""

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from snake_hil.runs import RunFolder, RunStats, json_safe, read_events


def strict_loads(text: str) -> Any:
    """json.loads that refuses NaN, Infinity and -Infinity (as strict parsers do)."""

    def refuse(name: str) -> None:
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


@pytest.fixture
def folder(tmp_path: Path):
    with RunFolder(tmp_path, "probe", 4, "spec = 1\n") as run_folder:
        yield run_folder


def test_summary_with_nan_inf_and_numpy_values_is_strict_json(folder: RunFolder) -> None:
    stats = RunStats(4)
    stats.add_tick(0.0, np.array([0.1, 1e304, np.inf, 0.0]), np.array([np.nan, 0.0, 1.0]), np.nan, -np.inf, 1)
    stats.add_tick(0.02, np.array([np.nan, np.nan, 0.2, 0.0]), np.zeros(3), 0.1, 0.2, 2)
    summary = {
        "values": [math.nan, 1.0, math.inf, -math.inf],
        "mean": np.float64("nan"),
        "count": np.int64(7),
        "ratio": np.float32(0.5),
        "flag": np.bool_(True),
        "nested": {"a": (np.float64(np.inf), [np.array([1.0, np.nan])]), 3: {"deep": -math.inf}},
        "array": np.array([[np.nan, 2.0], [np.inf, 4.0]]),
        "ok": 1.25,
        **stats.as_dict(),
    }
    data = strict_loads(folder.write_summary(summary).read_text())
    assert data["values"] == [None, 1.0, None, None]
    assert data["max_f"] == [None, None, None, 0.0]  # np.maximum keeps NaN: a diverged run's statistics
    assert data["mean_f"][2] is None
    assert data["mean_f"][3] == 0.0
    assert data["mean"] is None
    assert data["count"] == 7
    assert data["ratio"] == 0.5
    assert data["flag"] is True
    assert data["nested"] == {"a": [None, [[1.0, None]]], "3": {"deep": None}}
    assert data["array"] == [[None, 2.0], [None, 4.0]]
    assert data["ok"] == 1.25
    assert data["min_k"] is None  # -inf


def test_events_with_non_finite_values_are_strict_json(folder: RunFolder) -> None:
    folder.event(0.0, "warning", value=math.nan, values=np.array([np.inf, 1.0]), cost={1: np.float64(-np.inf)})
    folder.event(math.nan, "odd_time")
    folder.close()
    lines = (folder.path / "events.jsonl").read_text().splitlines()
    records = [strict_loads(line) for line in lines]
    assert records[0] == {"t": 0.0, "event": "warning", "value": None, "values": [None, 1.0], "cost": {"1": None}}
    assert records[1]["t"] is None
    assert read_events(folder.path)[0]["event"] == "warning"


def test_json_safe_leaves_finite_values_alone() -> None:
    value = {"a": [1, 2.5, "x", None, True], "b": {"c": (1, 2)}}
    assert json_safe(value) == {"a": [1, 2.5, "x", None, True], "b": {"c": [1, 2]}}
    with pytest.raises(TypeError, match="not JSON serialisable"):
        json_safe({"x": object()})


def test_a_folder_whose_disk_is_full_closes_without_raising_and_says_why(folder: RunFolder) -> None:
    """Issue 31 item 6: RunFolder.close raised OSError 28 after the safe stop, and the run ended in
    a traceback without its report. Its last writes fail (here into /dev/full, a device that is
    always full), every file is closed all the same, and the reason is kept."""
    folder.write_row(0.0, [0.0] * len(folder.columns))
    folder._log.close()
    folder._log = open("/dev/full", "w", encoding="utf-8")  # noqa: SIM115 - closed by folder.close()
    folder._log.write("x" * 1000)  # buffered: the flush at the close meets the full disk
    folder.close()
    assert folder._log.closed
    assert folder._events.closed
    assert folder.write_error == "No space left on device"


def test_a_summary_that_does_not_fit_leaves_no_temporary_file(tmp_path: Path) -> None:
    from snake_hil.runs import write_text_atomically

    target = tmp_path / "summary.json"
    target.write_text("{}\n")
    (tmp_path / "summary.json.tmp").symlink_to("/dev/full")  # the temporary file's write meets a full disk
    with pytest.raises(OSError, match="No space left"):
        write_text_atomically(target, "x" * 10_000)
    assert target.read_text() == "{}\n"  # as it was
    assert not (tmp_path / "summary.json.tmp").exists()
