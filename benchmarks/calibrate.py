"""Calibration against a synthetic truth (issue 35): does ``snake-hil calibrate`` recover a test robot?

The test robot is the plant with hidden values away from the defaults (rolling resistance 3x,
lateral tyre compliance 2x, motion-capture latency 20 ms, USB latency timer 16 ms; no
randomisation, the emulators' noises on). The benchmark records 60 s of a scenario on it in
lockstep (the fitted recording) and 60 s at another seed (held out), calibrates the nominal plant
from the first, and prints:

- the wall time of the whole calibration (recording excluded; target <= 10 min on 2 cores) and the
  plants evaluated;
- each key: nominal, fitted, its interval, the hidden value and fitted / hidden (target: the
  determined keys within 15 %);
- the mean window prediction error before and after, on the fitted recording (target: 5x lower)
  and on the held-out one (target: 3x lower), and the error of the hidden values themselves (the
  floor the noise and the unmeasured states leave).

``--scenario``: the recorded scenario (default the paper's Case 1, n = 6; ``calibration_n6`` is the
recommended calibration run, four times faster); ``--budget``: CMA-ES's evaluations (default 150).
Do not run anything else on the machine meanwhile: the time is a figure.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from snake_hil.api import run
from snake_hil.calibration import calibrate, load_recording
from snake_hil.calibration.fitting import Evaluator, window_errors
from snake_hil.calibration.prediction import windows_of
from snake_hil.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
HIDDEN = {"rolling_resistance": 0.06, "tyre_lateral_compliance": 6e-4, "mocap_latency": 0.02, "latency_timer": 0.016}


def record(scenario: Scenario, seed: int, out: Path) -> Path:
    robot = scenario.replace(run={"duration": 60.0, "seed": seed}, plant=HIDDEN, randomize={"enabled": False})
    return Path(run(robot, mode="lockstep", out=out, record=False).run_dir)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper_n6_case1.toml"))
    parser.add_argument("--budget", type=int, default=150)
    parser.add_argument("--workers", type=int, default=None)
    args = parser.parse_args()
    scenario = Scenario.load(args.scenario)
    with tempfile.TemporaryDirectory(prefix="snake_hil_calibrate_") as scratch:
        start = time.perf_counter()
        fitted_run, held_run = record(scenario, 0, Path(scratch) / "fit"), record(scenario, 1, Path(scratch) / "held")
        print(f"recorded 2 x 60 s of {scenario.name} on the test robot in {time.perf_counter() - start:.0f} s")
        recording, held = load_recording(fitted_run), load_recording(held_run)
        result = calibrate([recording], list(HIDDEN), budget=args.budget, workers=args.workers,
                           nominal=scenario.plant, held_out=[held])
        print(f"calibration: {result.wall_s:.0f} s ({result.wall_s / 60:.1f} min, target <= 10), "
              f"{result.evaluations} plants on {result.where}")
        print(f"  {'key':<24} {'nominal':>9} {'fitted':>9} {'interval':>22} {'hidden':>9} {'fitted/hidden':>13}")
        for key in result.keys:
            value = "-" if key.value is None else f"{key.value:.4g}"
            interval = "-" if key.interval is None else f"[{key.interval[0]:.4g}, {key.interval[1]:.4g}]"
            ratio = "-" if key.value is None else f"{key.value / HIDDEN[key.key]:.3f}"
            print(f"  {key.key:<24} {key.nominal:>9.4g} {value:>9} {interval:>22} {HIDDEN[key.key]:>9.4g} "
                  f"{ratio:>13}  {key.how}{' (' + key.reason + ')' if key.reason else ''}")
        truth = Evaluator([recording], result.windows, 0).residuals([HIDDEN])[0]
        floor = float(np.mean(window_errors(truth))) if truth is not None else float("nan")
        held_windows = windows_of([held], 2.0)
        print(f"  window error, fitted recording: {result.error_before.mean():.3f} -> {result.error_after.mean():.3f} "
              f"(x{result.improvement:.2f}; target x5); the hidden values: {floor:.3f}")
        if result.held_out_improvement is not None:
            print(f"  window error, held out ({len(held_windows)} windows, {len(result.held_out_windows)} scored): "
                  f"{result.held_out_before.mean():.3f} -> {result.held_out_after.mean():.3f} "
                  f"(x{result.held_out_improvement:.2f}; target x3)")


if __name__ == "__main__":
    main()
