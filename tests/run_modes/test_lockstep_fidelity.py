"""Lockstep runs with a real robot's imperfections: a slow USB adapter, a motion capture's latency."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from snake_hil.api import run
from snake_hil.robot.commands import COMMANDS_NAME, command_columns
from snake_hil.scenario import load_scenario
from tests.paths import SCENARIOS


@pytest.fixture(scope="module")
def slow_adapter_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """1.5 s of Case 1 behind FTDI's default 16 ms latency timer and a 20 ms motion capture."""
    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").replace(
        run={"duration": 1.5}, plant={"latency_timer": 0.016, "mocap_latency": 0.02}, randomize={"enabled": False})
    result = run(scenario, mode="lockstep", out=tmp_path_factory.mktemp("slow"), record=False)
    return Path(result.run_dir)


def test_a_16_ms_latency_timer_neither_trips_the_watchdogs_nor_loses_a_tick(slow_adapter_run: Path) -> None:
    """Arming and re-arming the Bus Watchdog is one Sync Write: ten confirmed writes of 16 ms each
    would outlast the 100 ms watchdog of the first servos written."""
    events = [json.loads(line) for line in (slow_adapter_run / "events.jsonl").read_text().splitlines()]
    assert not [e for e in events if e.get("fault") == "watchdog_expired"]
    summary = json.loads((slow_adapter_run / "summary.json").read_text())
    assert summary["completed"]
    assert summary["ticks"] == 75


def test_commands_record_when_each_left_behind_the_slow_reads(slow_adapter_run: Path) -> None:
    with open(slow_adapter_run / COMMANDS_NAME, newline="") as handle:
        rows = list(csv.reader(handle))
    assert rows[0] == command_columns(6)
    table = np.array(rows[1:], dtype=float)
    t, sent, read = table[:, 0], table[:, 1], table[:, 2]
    assert len(t) == 75
    assert np.all(read >= 0.016)  # every Sync Read waited for the adapter's timer
    assert np.all(sent - t >= read - 1e-9)  # a command leaves after the tick's reads
    np.testing.assert_allclose(np.diff(t), 0.02)
    with open(slow_adapter_run / "log.csv", newline="") as handle:
        log = list(csv.DictReader(handle))
    assert len(log) == len(t)
