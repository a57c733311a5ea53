"""Physics check of the paper's controller on the PyBullet plant (no bus yet), lockstep.

Runs Case 1 and Case 2 for n = 6 (100 s) with the controller on the plant's servo interface and w
from ground truth, as fast as possible, with the yaw joints commanded by velocity and by position;
prints max/mean f_i, sideslip of the loaded wheels of grounded links as a fraction of head speed,
modes used and the real-time factor, then the real-time factor for n = 8. The kinematic run of the
same scenario is printed beside it as the baseline the physics should approach, and Case 2 once
more with 150 solver iterations (friction converges better; slower).

Targets (issue 3): Case 2 below Case 1; mean sideslip < 2 % of forward speed; real-time factor
>= 10 for n = 8 with the servo model in the loop.
Usage: python benchmarks/plant_paper.py [--duration 100] [--rtf-duration 20]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path
from typing import Any

from snake_hil.run_modes.direct import run_direct
from snake_hil.run_modes.kinematic import run_kinematic
from snake_hil.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]


def _scenario(name: str, duration: float, yaw_command: str, solver_iterations: int | None = None) -> Scenario:
    scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml").with_duration(duration)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, yaw_command=yaw_command))
    if solver_iterations is not None:
        scenario = dataclasses.replace(scenario, plant=dataclasses.replace(scenario.plant,
                                                                           solver_iterations=solver_iterations))
    return scenario


def _line(label: str, s: dict[str, Any]) -> str:
    f_max = ", ".join(f"{v:.4f}" for v in s["max_f"])
    f_mean = ", ".join(f"{v:.4f}" for v in s["mean_f"])
    text = f"{label}\n    max f [{f_max}]\n    mean f [{f_mean}]"
    text += f"\n    modes {s['modes_used']} ({s['mode_switches']} switches)"
    if "lift_mismatch_fraction" in s:
        slip, p95 = 100 * (s["sideslip_mean"] or 0), 100 * (s["sideslip_p95"] or 0)
        text += (f"\n    sideslip mean {slip:.2f} %, p95 {p95:.1f} % "
                 f"of the wheels' forward speed; commanded mode not met on {100 * s['lift_mismatch_fraction']:.1f} % "
                 f"of ticks; {s['head_slip_events']} head slides")
    text += f"\n    real-time factor {s['realtime_factor']:.1f}"
    return text


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=100.0)
    parser.add_argument("--rtf-duration", type=float, default=20.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as out:
        results: dict[tuple[int, str], dict[str, Any]] = {}
        for case in (1, 2):
            name = f"paper_n6_case{case}"
            base = run_kinematic(_scenario(name, args.duration, "velocity"), out).summary
            print(_line(f"n=6 case {case} kinematic (baseline)", base))
            for yaw in ("velocity", "position"):
                summary = run_direct(_scenario(name, args.duration, yaw), out).summary
                results[(case, yaw)] = summary
                print(_line(f"n=6 case {case} PyBullet, yaw by {yaw}", summary))
        for yaw in ("velocity", "position"):
            c1, c2 = max(results[(1, yaw)]["max_f"]), max(results[(2, yaw)]["max_f"])
            m1, m2 = sum(results[(1, yaw)]["mean_f"]), sum(results[(2, yaw)]["mean_f"])
            print(f"yaw by {yaw}: case 2 / case 1 worst max f = {c2 / c1:.2f}, sum of mean f = {m2 / m1:.2f} "
                  f"({'below' if c2 < c1 else 'NOT below'})")
        accurate = run_direct(_scenario("paper_n6_case2", args.duration, "position", 150), out).summary
        print(_line("n=6 case 2 PyBullet, yaw by position, 150 solver iterations (accuracy vs speed)", accurate))
        for n in (6, 8):
            summary = run_direct(_scenario(f"paper_n{n}_case2", args.rtf_duration, "position"), out).summary
            rtf = summary["realtime_factor"]
            verdict = "" if n != 8 else f"  target >= 10: {'met' if rtf >= 10 else 'MISSED'}"
            print(f"real-time factor n={n} case 2 (servo model in the loop): {rtf:.1f}{verdict}")


if __name__ == "__main__":
    main()
