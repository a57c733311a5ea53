"""Cut the bus after the first mode switch: the servos' watchdog must fire and the body keep to its path.

    python examples/watchdog_sequence.py [lockstep|realtime] [OUT]
"""

import sys

import snake_hil

mode = sys.argv[1] if len(sys.argv) > 1 else "lockstep"
out = sys.argv[2] if len(sys.argv) > 2 else "runs"
with snake_hil.session("scenarios/paper_n6_case2.toml", mode=mode, duration=6.0, out=out) as s:
    s.step()  # the first decision, at t = 0
    s.run_until(event="mode_switch", timeout=5.0)  # the first switch
    s.inject("bus_blackout", duration=0.3)  # cut the bus for 0.3 s
    s.expect("fault_detected", fault="bus_read", within=0.1)  # the controller sees it at once
    s.expect("fault_detected", fault="watchdog_expired", within=0.3 + 0.2)  # the bus back, the watchdog fired
    s.measure("max_f", s.run_for(2.0).max_f, upper=0.05, unit="m")  # f stays below 5 cm
for line in [*(m.describe() for m in s.measurements), *(e.describe() for e in s.expectations)]:
    print(line)
print(f"outcome: {s.outcome}, run folder: {s.result.run_dir}")
sys.exit(0 if s.outcome == "passed" else 1)
