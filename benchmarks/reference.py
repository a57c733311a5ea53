"""The online reference's cost per tick against the offline table's, n = 6..16.

For each n, on the paper's serpenoid (100 s at 50 Hz, the head at 7.5 mm/s):

- ``table``: building the look-up table the paper precomputes (one row per control tick, the
  vectorised bisection of :func:`snake_hil.reference.placement.reference_table`), per row, and one
  table sample per tick in the run;
- ``online``: :class:`snake_hil.reference.online.OnlineReference` sampled once per tick (the
  incremental placement: every chord warm-started from the last tick), on the path announced in
  full (``[reference] online = true``) and on a live path that grows by one streamed target every
  0.25 s (``path = "live"``: the node appended, the last tangent revised);
- ``horizon``: one mode decision's reference samples (81 times over Delta T = 2 s), online.

Each figure is the best of ``--repeats`` in this process; the worst difference between the two
references over the run is printed too (the target: the same phi_d within 1e-6 rad). Target
(issue 15): online <= 1 ms per tick at n = 16.

Usage: python benchmarks/reference.py [--repeats 3] [--n 6 8 12 16]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from snake_hil.reference.online import ConstantSpeed, GrowingPath, LivePath, OnlineReference
from snake_hil.reference.paths import SerpenoidParams, serpenoid_path, serpenoid_range
from snake_hil.reference.placement import reference_table

LINK = 0.176
SPEED = 0.0075
DURATION = 100.0
TICK = 0.02


def best(repeats: int, work) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--n", type=int, nargs="+", default=[6, 8, 12, 16])
    args = parser.parse_args()
    ticks = np.arange(int(DURATION / TICK) + 1) * TICK
    t_end = DURATION + 2.0
    print(f"{'n':>3} {'table build':>12} {'table/tick':>11} {'online/tick':>12} {'live/tick':>10} "
          f"{'horizon':>9} {'online/table':>13} {'max |dphi_d|':>13}")
    for n in args.n:
        path = serpenoid_path(SerpenoidParams(), *serpenoid_range(n, LINK, SPEED * t_end))
        table = reference_table(path, n, LINK, 0.0, SPEED, t_end, TICK)
        build = best(args.repeats, lambda: reference_table(path, n, LINK, 0.0, SPEED, t_end, TICK))  # noqa: B023

        def sample_table() -> None:
            for t in ticks:
                table.sample(float(t))  # noqa: B023

        def sample_online() -> None:
            online = OnlineReference(GrowingPath.from_path(path), ConstantSpeed(0.0, SPEED), n, LINK, t_end)  # noqa: B023
            for t in ticks:
                online.sample(float(t))

        def sample_live() -> None:
            start = GrowingPath.from_path(path, s_to=0.0)  # noqa: B023
            live = LivePath(start)
            online = OnlineReference(live.path, live.schedule, n, LINK, t_end)  # noqa: B023
            feed = iter(np.arange(1, int(t_end / 0.25) + 1) * 0.25)
            next_at = next(feed)
            for t in ticks:
                if t >= next_at - 1.5:  # a target announced 1.5 s ahead, every 0.25 s
                    point = path.position(np.array([SPEED * next_at]))[0]  # noqa: B023
                    live.add(float(t), float(next_at), float(point[0]), float(point[1]))
                    next_at = next(feed, math.inf)
                online.sample(float(t))

        table_ticks = best(args.repeats, sample_table) / len(ticks)
        online_ticks = best(args.repeats, sample_online) / len(ticks)
        live_ticks = best(args.repeats, sample_live) / len(ticks)
        reference = OnlineReference(GrowingPath.from_path(path), ConstantSpeed(0.0, SPEED), n, LINK, t_end)
        worst = max(float(np.abs(reference.sample(float(t)).phi_d - table.sample(float(t)).phi_d).max())
                    for t in ticks)
        horizon_times = 50.0 + np.linspace(0.0, 2.0, 81)
        horizon = best(args.repeats, lambda: reference.sample(horizon_times))  # noqa: B023
        print(f"{n:>3} {build:>10.3f} s {table_ticks * 1e3:>8.4f} ms {online_ticks * 1e3:>9.4f} ms "
              f"{live_ticks * 1e3:>7.4f} ms {horizon * 1e3:>6.2f} ms {online_ticks / table_ticks:>12.1f}x "
              f"{worst:>13.2e}")
    print(f"table build: {len(ticks)} rows; per tick: one sample at each of the run's {len(ticks)} ticks")


if __name__ == "__main__":
    main()
