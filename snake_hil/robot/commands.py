"""``commands.csv``: what the controller sent each tick and when it left, beside ``log.csv``.

One row per control tick of a run on the wire (lockstep, real time, the robot): the tick's time
``t``; ``sent``, the run's time when the command was written (after the tick's reads: on the
robot it includes the USB adapter's latency timer); ``read``, how long the tick's reads took on
the run's clock; then the limited command as the bus client encoded it: the yaw goals [rad] (of
position-commanded yaw joints; else the integrated goals), the yaw rates and the pitch rates
[rad/s]. With ``log.csv``'s measured w, phi, psi this is what ``snake-hil calibrate`` replays.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import IO

from snake_hil.model.geometry import FloatArray

#: the file's name in a run folder
COMMANDS_NAME = "commands.csv"


def command_columns(n: int) -> list[str]:
    """The columns of commands.csv for an n-link robot, in order."""
    yaw = range(1, n)
    return (["t", "sent", "read"] + [f"yaw_goal_{i}" for i in yaw] + [f"yaw_rate_{i}" for i in yaw]
            + [f"pitch_rate_{i}" for i in range(2, n + 1)])


class CommandRecord:
    """Appends one row per tick to a run folder's commands.csv (flushed with each row)."""

    def __init__(self, run_dir: Path, n: int) -> None:
        self._file: IO[str] | None = open(run_dir / COMMANDS_NAME, "w", newline="", encoding="utf-8")  # noqa: SIM115
        self._writer = csv.writer(self._file)
        self._writer.writerow(command_columns(n))

    def write(self, t: float, sent: float, read: float, yaw_goal: FloatArray, yaw_rate: FloatArray,
              pitch_rate: FloatArray) -> None:
        if self._file is None:
            return
        self._writer.writerow([repr(float(t)), repr(float(sent)), repr(float(read))]
                              + [repr(float(v)) for v in yaw_goal] + [repr(float(v)) for v in yaw_rate]
                              + [repr(float(v)) for v in pitch_rate])
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
