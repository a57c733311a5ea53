"""``snake-hil calibrate``: fit the plant's ``[plant]`` keys to recorded runs (:mod:`snake_hil.calibration`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from snake_hil.cli.common import CommandError

EPILOG = """\
keys: rolling_resistance, bearing_friction, spinning_friction, tyre_lateral_compliance,
  tyre_relaxation_length, backlash, position_gain_scale, mocap_latency, mocap_jitter, com_offset,
  mass_scale (fitted), latency_timer (measured from the recorded read times)

examples:
  record on the robot (docs: how-to "Calibrate the plant"), then:
    snake-hil calibrate runs/2026-12-24T101500-calibration_n6 \\
        --fit rolling_resistance,tyre_lateral_compliance,mocap_latency,latency_timer --out calibrated
  score the result on another recording:
    snake-hil calibrate runs/A --held-out runs/B --fit tyre_lateral_compliance --out calibrated

output: OUT/plant.toml (the determined keys, to paste into a scenario's [plant]), OUT/report.md,
OUT/calibration.json, OUT/windows.png and OUT/errors.png

exit status: 0 done, 2 bad input (nothing evaluated), 130 Ctrl-C
"""


def register(sub: Any) -> None:
    calibrate = sub.add_parser(
        "calibrate", help="fit the plant's [plant] keys to recorded runs (multiple shooting, CMA-ES)",
        description="Fit [plant] keys to recorded run folders: each window of the recordings starts the plant at "
                    "the measured state and replays the recorded commands; CMA-ES minimises the prediction error "
                    "of w, phi and psi over the windows (worker processes here, or a Ray cluster with --address). "
                    "Keys the recordings cannot determine are refused, with the reason.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    calibrate.add_argument("run", type=Path, nargs="+", help="run folders recorded on the wire (lockstep, "
                                                              "realtime or robot): log.csv and commands.csv")
    calibrate.add_argument("--fit", required=True, metavar="KEY[,KEY...]", help="the [plant] keys to fit (see below)")
    calibrate.add_argument("--out", type=Path, required=True, help="folder for the results (created)")
    calibrate.add_argument("--budget", type=int, default=120, metavar="N",
                           help="candidate plants CMA-ES may evaluate (default 120; the checks add 2 + 4 x keys)")
    calibrate.add_argument("--window", type=float, default=2.0, metavar="S", help="window length [s] (default 2)")
    calibrate.add_argument("--skip", type=float, default=3.0, metavar="S",
                           help="leave out each recording's first S seconds (its start-up; default 3)")
    calibrate.add_argument("--windows", type=int, default=12, metavar="K",
                           help="windows used, spread over the recordings (default 12; 0: all)")
    calibrate.add_argument("--nominal", type=Path, metavar="SCENARIO",
                           help="start from this scenario's [plant] (default: the first run's)")
    calibrate.add_argument("--held-out", type=Path, action="append", default=[], metavar="RUN",
                           help="a run folder scored before and after, not fitted (repeatable)")
    calibrate.add_argument("--workers", type=int, metavar="K",
                           help="evaluations at once: worker processes here (default one per core; 0: in this "
                                "process), tasks in flight on a cluster")
    calibrate.add_argument("--address", metavar="ADDR",
                           help="evaluate on a Ray cluster (auto, or ray://HOST:10001); default: this machine, "
                                "without Ray and without the network")
    calibrate.add_argument("--seed", type=int, default=0, help="the optimiser's and the bootstrap's seed")
    calibrate.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    calibrate.set_defaults(handler=cmd_calibrate)


def cmd_calibrate(args: argparse.Namespace) -> int:
    from snake_hil.calibration import CalibrationError, calibrate, load_recording
    from snake_hil.calibration.fitting import parse_keys
    from snake_hil.calibration.recording import RecordingError
    from snake_hil.calibration.report import write_report
    from snake_hil.scenario import Scenario, ScenarioError

    try:
        keys = parse_keys(args.fit)
        if args.workers is not None and args.workers < 0:
            raise CalibrationError(f"--workers {args.workers}: must be >= 0")
        if args.windows < 0 or args.window <= 0 or args.skip < 0:
            raise CalibrationError("--window must be > 0, --windows and --skip >= 0")
        recordings = [load_recording(folder) for folder in args.run]
        held_out = [load_recording(folder) for folder in args.held_out]
        nominal = Scenario.load(args.nominal).plant if args.nominal else None
    except (CalibrationError, RecordingError, ScenarioError) as err:
        raise CommandError(str(err)) from None
    if not args.no_plots:
        from snake_hil.plots import ensure_backend

        ensure_backend()
    from tqdm import tqdm

    bar = tqdm(desc="calibrate", unit="plant", file=sys.stderr, dynamic_ncols=True)

    def progress(done: int, total: int) -> None:
        bar.total = total
        bar.update(done - bar.n)

    try:
        result = calibrate(recordings, keys, budget=args.budget, window=args.window,
                           max_windows=args.windows or None, skip=args.skip, workers=args.workers, address=args.address,
                           nominal=nominal, held_out=held_out, seed=args.seed, progress=progress)
    except CalibrationError as err:
        raise CommandError(str(err)) from None
    finally:
        bar.close()
    paths = write_report(result, args.out, plots=not args.no_plots)
    print(f"calibration of {len(recordings)} recording(s), {len(result.windows)} windows, {result.evaluations} "
          f"plants in {result.wall_s:.0f} s on {result.where}")
    width = max(len(k.key) for k in result.keys)
    for key in result.keys:
        if key.value is None:
            print(f"  {key.key:<{width}}  refused: {key.reason}")
            continue
        interval = f" [{key.interval[0]:.4g}, {key.interval[1]:.4g}]" if key.interval else ""
        note = "" if key.determined else f"  ({key.reason})"
        print(f"  {key.key:<{width}}  {key.nominal:.4g} -> {key.value:.4g}{interval}  {key.how}{note}")
    print(f"  prediction error: {result.error_before.mean():.3f} -> {result.error_after.mean():.3f} "
          f"(x{result.improvement:.2f} lower)")
    if result.held_out_improvement is not None:
        print(f"  held out: {result.held_out_before.mean():.3f} -> {result.held_out_after.mean():.3f} "
              f"(x{result.held_out_improvement:.2f} lower)")
    print("  " + ", ".join(str(p) for p in paths))
    return 0


__all__ = ["register"]
