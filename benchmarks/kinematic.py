"""The 100 s n = 6 Case 2 kinematic run: compiled per-tick kernels against the NumPy reference.

Times the whole run as ``snake-hil run --mode kinematic --no-plots`` does it in-process -- the
reference table, the closed loop with its 50 mode decisions, the log -- taking the best of
``--repeat`` runs. The baseline, in the same process, is the same run with the controller's and
the plant's per-tick kernels replaced by the NumPy reference functions (what every tick ran
before the kernels were compiled). Also prints what numba costs a new process: its import and
the first call, which loads the cached machine code (or compiles it, the first time on a machine).
Target (issue 13): the run <= 0.5 s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.control.joint_input import joint_input_from_rows
from snake_hil.loop import run_loop
from snake_hil.model.constraints import constraint_rows_from_headings, masked_k
from snake_hil.model.geometry import ChainPose, FloatArray
from snake_hil.model.kernels import TickKernels
from snake_hil.model.kinematics import step_zoh
from snake_hil.model.support import margin_of_pose
from snake_hil.run_modes.kinematic import KinematicRobot
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 0.5

_FIRST_CALL = """
import time, json
start = time.perf_counter()
import numpy as np
from snake_hil.model.geometry import ChainGeometry
from snake_hil.model.kernels import TickKernels
imported = time.perf_counter()
kernels = TickKernels(ChainGeometry(6))
q, mask = np.zeros(8), np.ones(5)
kernels.step_zoh(q, np.zeros(5), mask, 0.02)
kernels.controller_outputs(q, mask, np.zeros(3), np.zeros(5), np.zeros((6, 2)))
print(json.dumps([imported - start, time.perf_counter() - imported]))
"""


class NumpyTickKernels(TickKernels):
    """The per-tick path as the NumPy reference functions compute it (the baseline)."""

    def step_zoh(self, q: FloatArray, u: FloatArray, mask: FloatArray, dt: float) -> FloatArray:
        return step_zoh(self.geom, q, u, mask, dt)

    def controller_outputs(self, q: FloatArray, mask: FloatArray, v: FloatArray, phi_r_dot: FloatArray,
                           points_d: FloatArray) -> tuple[FloatArray, FloatArray, float, float]:
        pose = ChainPose(self.geom, q)
        a_full, b_full = constraint_rows_from_headings(self.geom, pose.theta)
        u = joint_input_from_rows(a_full, b_full, mask, v, phi_r_dot)
        f = np.linalg.norm(pose.anterior - points_d, axis=-1)
        grounded = tuple(int(r) + 2 for r in np.flatnonzero(mask))
        return u, f, margin_of_pose(pose, grounded), float(masked_k(a_full, mask))


class NumpySetup(RunSetup):
    def controller(self) -> Any:
        controller = super().controller()
        controller._kernels = NumpyTickKernels(self.geom)
        return controller


def _run(path: Path, reference_kernels: bool, out: str) -> tuple[float, float, float]:
    scenario = load_scenario(path)
    start = time.perf_counter()
    setup = prepare(scenario)
    prepared = time.perf_counter()
    plant = KinematicRobot(setup)
    if reference_kernels:
        setup = NumpySetup(setup.scenario, setup.geom, setup.path, setup.head_start, setup.reference)
        plant._kernels = NumpyTickKernels(setup.geom)
    result = run_loop(scenario, setup, plant, out)
    return prepared - start, time.perf_counter() - start, float(max(result.summary["max_f"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    scenario = ROOT / "scenarios" / "paper_n6_case2.toml"
    first = json.loads(subprocess.run([sys.executable, "-c", _FIRST_CALL], check=True, capture_output=True,
                                      text=True).stdout)
    print(f"numba in a new process: import {first[0]:.3f} s, first kernel calls {first[1]:.3f} s")
    with tempfile.TemporaryDirectory() as out:
        results = {}
        for label, reference in (("compiled kernels", False), ("NumPy reference (baseline)", True)):
            runs = [_run(scenario, reference, out) for _ in range(args.repeat)]
            table_s = min(r[0] for r in runs)
            total_s = min(r[1] for r in runs)
            results[label] = total_s
            print(f"100 s n=6 case 2 kinematic run, {label}: {total_s:.3f} s (reference table {table_s:.3f} s, "
                  f"closed loop + log {total_s - table_s:.3f} s), {100.0 / total_s:.0f}x real time, "
                  f"max f {runs[0][2]:.6f} m")
    compiled, baseline = results["compiled kernels"], results["NumPy reference (baseline)"]
    print(f"speed-up {baseline / compiled:.2f}x; target <= {TARGET_S} s: {'met' if compiled <= TARGET_S else 'MISSED'}")


if __name__ == "__main__":
    main()
