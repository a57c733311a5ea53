"""A parameter study as a script: how often the mode may switch (Delta T) against the worst
tracking error, over seeds of the randomized plant (PyBullet, 5 s each), mean and 95 % interval.

    python examples/parameter_study.py [OUT]
"""

import statistics
import sys

import snake_hil

out = sys.argv[1] if len(sys.argv) > 1 else "runs"
SEEDS, T_975 = 3, 4.303  # Student's t, 2 degrees of freedom: three seeds give wide intervals; run more to decide
base = snake_hil.Scenario.load("scenarios/paper_n6_case2.toml").replace(
    run={"duration": 5.0}, randomize={"enabled": True})
print(f"{'Delta T [s]':>11} {'switches':>8} {'worst max f [mm]':>17} {'95 % interval [mm]':>20}")
for period in (1.0, 2.0, 4.0):
    runs = [snake_hil.run(base.replace(controller={"switch_period": period}, run={"seed": seed}), mode="direct",
                          out=out, record=False) for seed in range(SEEDS)]
    worst = [1e3 * max(r.max_f) for r in runs]
    mean, half = statistics.mean(worst), T_975 * statistics.stdev(worst) / SEEDS**0.5
    switches = statistics.mean(r.mode_switches for r in runs)
    print(f"{period:11.1f} {switches:8.1f} {mean:17.2f} {f'[{mean - half:.2f}, {mean + half:.2f}]':>20}")
