"""What the simulated robot really did, tick by tick: the plant's ground truth (``plant.csv``).

Per row (one per control tick, or per control period in the plant process): the time, the head
tip's velocity on the floor, a 52-bit prefix of the plant's state hash (equal rows, equal state:
the determinism check), how many body parts touch the floor, and per wheeled link i = 2..n the
normal load on its two wheels [N], its larger sideways speed at a wheel contact [m/s] (what the no-sideslip
constraint forbids), its mean forward wheel speed [m/s], and whether it touches the floor (a
wheel above the grounded-force threshold); and per link i = 1..n its contact with the obstacles:
normal force [N], deepest penetration [m] and the force-weighted contact point (x, y) [m] (nan
when it touches none). Nothing here knows the controller: whether the truth
matches the commanded mode is worked out afterwards from the run's log
(:mod:`snake_hil.ground_truth`).
"""

from __future__ import annotations

from pathlib import Path
from typing import IO, Any

import numpy as np

from snake_hil.runs import GROUND_TRUTH_NAME

__all__ = ["GROUND_TRUTH_NAME", "OBSTACLE_COLUMNS", "GroundTruthRecorder", "ground_truth_columns"]

#: per link, its contact with the obstacles: normal force, penetration, contact point x and y
OBSTACLE_COLUMNS = ("obst_force", "obst_pen", "obst_x", "obst_y")


def ground_truth_columns(n: int) -> list[str]:
    links = range(2, n + 1)
    return (["t", "head_vx", "head_vy", "state_hash", "body_contacts"] + [f"load_{i}" for i in links]
            + [f"slip_{i}" for i in links] + [f"fwd_{i}" for i in links] + [f"touch_{i}" for i in links]
            + [f"{what}_{i}" for what in OBSTACLE_COLUMNS for i in range(1, n + 1)])


class GroundTruthRecorder:
    """Appends the plant's ground truth to a CSV file; flushed at least once a second of rows."""

    def __init__(self, plant: Any, path: str | Path, flush_every: float = 1.0) -> None:
        self.plant = plant
        self.n = plant.robot.n
        self.path = Path(path)
        self._file: IO[str] = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - closed by close()
        self._file.write(",".join(ground_truth_columns(self.n)) + "\n")
        self._flush_every = flush_every
        self._last_flush = -np.inf
        self.rows = 0
        #: the last row's state, for the run's recording (:class:`snake_hil.recording.mcap_run.PlantTruth`'s fields)
        self.last: dict[str, Any] | None = None

    def record(self, t: float) -> None:
        """One row for the plant's state now, stamped ``t``."""
        plant = self.plant
        forces, body_contacts = plant.floor_contacts()
        sideways, forward = plant.wheel_velocities()
        load = forces.sum(axis=1)
        slip = np.abs(sideways).max(axis=1)
        fwd = forward.mean(axis=1)
        touch = (forces > plant.physics.grounded_force_threshold).any(axis=1)
        head = plant.head_velocity()
        position, orientation = plant.head_pose_3d()
        self.last = {"head_position": position, "head_orientation": orientation, "phi": plant.joint_angles(),
                     "psi": plant.pitch_angles(), "load": load, "slip": slip, "forward": fwd, "touching": touch}
        digest = int(plant.state_hash()[:13], 16)
        values = ",".join(f"{v:.6g}" for v in (*load, *slip, *fwd))
        flags = ",".join("1" if v else "0" for v in touch)
        obstacles = ",".join("nan" if not np.isfinite(v) else "0" if v == 0 else f"{v:.6g}"
                             for v in plant.obstacle_contacts().T.ravel())
        self._file.write(f"{t:.9g},{head[0]:.6g},{head[1]:.6g},{digest},{body_contacts},{values},{flags},"
                         f"{obstacles}\n")
        self.rows += 1
        if t - self._last_flush >= self._flush_every:
            self._file.flush()
            self._last_flush = t

    def close(self) -> None:
        if not self._file.closed:
            self._file.flush()
            self._file.close()
