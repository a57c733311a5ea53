"""Steer the head from a script: targets on a left bend, 1 cm apart every 0.5 s (2 cm/s).

    python examples/live_steering.py [lockstep|realtime] [OUT]
"""

import math
import sys

import snake_hil

mode = sys.argv[1] if len(sys.argv) > 1 else "lockstep"
out = sys.argv[2] if len(sys.argv) > 2 else "runs"
scenario = snake_hil.Scenario.load("scenarios/live_udp_n6_case2.toml").replace(
    reference={"live_source": "script"}, run={"duration": 12.0})
worst = 0.0
with snake_hil.session(scenario, mode=mode, out=out) as s:
    x, y, heading = (float(v) for v in s.step().w)  # start where the head is, as it points
    for _ in range(20):
        heading += 0.04  # a left bend of radius 0.25 m
        x, y = x + 0.01 * math.cos(heading), y + 0.01 * math.sin(heading)
        s.steer(x, y)  # the head is there live_delay (1 s) after
        worst = max(worst, s.run_for(0.5).max_f)
    s.measure("max_f", worst, upper=0.1, unit="m")  # a live path's usual range (an S-curve over UDP: 0.08 m)
    s.measure("targets_refused", sum(e.kind == "live_input_rejected" for e in s.events), upper=0)
for measurement in s.measurements:
    print(measurement.describe())
print(f"outcome: {s.outcome}, {s.result.live_targets_accepted} targets accepted, run folder: {s.result.run_dir}")
sys.exit(0 if s.outcome == "passed" else 1)
