"""A recorded run as calibration data: measured w, phi, psi per tick, and the commands with their times."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from snake_hil.model.geometry import FloatArray
from snake_hil.robot.commands import COMMANDS_NAME, command_columns
from snake_hil.runs import LOG_NAME, SCENARIO_NAME, SUMMARY_NAME
from snake_hil.scenario import Scenario, ScenarioError


class RecordingError(ValueError):
    """A folder that cannot be calibrated from (the message names the folder and what is missing)."""


@dataclass(frozen=True)
class Recording:
    """One run folder's measurements and commands, as arrays (times in the run's seconds)."""

    folder: Path
    scenario: Scenario
    #: tick times (k,)
    t: FloatArray
    #: measured head pose (k, 3): what the motion capture reported at each tick
    w: FloatArray
    #: measured yaw angles (k, n-1) and pitch angles (k, n-1)
    phi: FloatArray
    psi: FloatArray
    #: per command row (m,): the tick it belongs to, when it left, how long the tick's reads took
    command_t: FloatArray
    sent: FloatArray
    read: FloatArray
    #: the commands (m, n-1) each: yaw goals [rad], yaw rates, pitch rates [rad/s]
    yaw_goal: FloatArray
    yaw_rate: FloatArray
    pitch_rate: FloatArray

    @property
    def n(self) -> int:
        return self.scenario.robot.n

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if len(self.t) else 0.0


def _table(path: Path, columns: list[str]) -> FloatArray:
    with open(path, newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None:
            raise RecordingError(f"{path}: empty")
        missing = [c for c in columns if c not in header]
        if missing:
            raise RecordingError(f"{path}: no column(s) {', '.join(missing[:4])}")
        index = [header.index(c) for c in columns]
        rows = []
        for number, row in enumerate(reader, start=2):
            try:
                rows.append([float(row[i]) for i in index])
            except (ValueError, IndexError):
                raise RecordingError(f"{path}: line {number} is not a row of numbers") from None
    out: FloatArray = np.array(rows, dtype=float).reshape(-1, len(columns))
    return out


def load_recording(folder: str | Path) -> Recording:
    """The run folder's recording (:class:`RecordingError` naming what is missing).

    Needs ``scenario.toml``, ``log.csv`` and ``commands.csv`` -- a run on the wire (lockstep, real
    time or the robot); kinematic and direct runs send no commands and are refused."""
    folder = Path(folder)
    if not folder.is_dir():
        raise RecordingError(f"{folder}: not a run folder")
    for name in (SCENARIO_NAME, LOG_NAME, COMMANDS_NAME):
        if not (folder / name).is_file():
            why = " (runs on the wire write it: lockstep, realtime, robot)" if name == COMMANDS_NAME else ""
            raise RecordingError(f"{folder}: no {name}{why}")
    try:
        scenario = Scenario.from_toml((folder / SCENARIO_NAME).read_text(encoding="utf-8"), str(folder / SCENARIO_NAME))
    except ScenarioError as err:
        raise RecordingError(str(err)) from None
    n = scenario.robot.n
    joints = range(1, n)
    log_cols = ["t", "x_h", "y_h", "theta_h"] + [f"phi_{i}" for i in joints] + [f"psi_{i}" for i in joints]
    log_rows = _table(folder / LOG_NAME, log_cols)
    commands = _table(folder / COMMANDS_NAME, command_columns(n))
    if len(log_rows) < 10 or len(commands) < 10:
        raise RecordingError(f"{folder}: {len(log_rows)} ticks: too short to calibrate from")
    if not (np.all(np.isfinite(log_rows)) and np.all(np.isfinite(commands))):
        raise RecordingError(f"{folder}: non-finite values in {LOG_NAME} or {COMMANDS_NAME}")
    summary = folder / SUMMARY_NAME
    if summary.is_file():
        info = json.loads(summary.read_text(encoding="utf-8"))
        if info.get("bus", "dynamixel") != "dynamixel":
            raise RecordingError(f"{folder}: a {info['bus']} run: calibration replays Dynamixel Protocol 2.0 commands")
    k = n - 1
    return Recording(folder=folder, scenario=scenario, t=log_rows[:, 0], w=log_rows[:, 1:4],
                     phi=log_rows[:, 4:4 + k], psi=log_rows[:, 4 + k:4 + 2 * k],
                     command_t=commands[:, 0], sent=commands[:, 1], read=commands[:, 2],
                     yaw_goal=commands[:, 3:3 + k], yaw_rate=commands[:, 3 + k:3 + 2 * k],
                     pitch_rate=commands[:, 3 + 2 * k:3 + 3 * k])
