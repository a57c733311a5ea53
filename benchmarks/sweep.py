"""Sweep speed-up on this machine: the same 16-run sweep on the local pool with 1 worker and with
every core, and on a local Ray instance with every core (the backend local sweeps used before).

paper_n6_case2 x 16 seeds, lockstep, 20 s simulated each (about 3 s of wall time per run on the
2-core test machine). Each backend is started once and timed (its start-up), then warmed up with one
short run per worker (a worker's first task imports the simulator), so no timed sweep pays for
that. Reported: each backend's start-up, each sweep's wall time (first task submitted to the last
outcome written, tables included, no figures), the speed-up of all workers over one, and the pool
against Ray. The sweeps run the same seeds, so their results must agree run for run (lockstep runs
are deterministic given the seed): checked too. Target: speed-up >= 1.7 on 2 cores.

Usage: python benchmarks/sweep.py [--seeds 16] [--duration 20] [--workers N] [--no-ray]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

from snake_hil.sweeps.backends import SweepBackend
from snake_hil.sweeps.engine import SweepResult, run_sweep
from snake_hil.sweeps.local_pool import LocalPool
from snake_hil.sweeps.plan import plan_sweep

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_n6_case2.toml"


def timed_sweep(backend: SweepBackend, seeds: int, duration: float, workers: int | None, out: Path) -> SweepResult:
    plan = plan_sweep([SCENARIO], seeds, "lockstep", duration)
    result = run_sweep(plan, out, backend, workers=workers, plots=False, record=False)
    failed = [o for o in result.outcomes if not o.completed]
    if failed:
        raise SystemExit(f"{len(failed)} run(s) did not complete: {failed[0].status}: {failed[0].error}")
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=16)
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="worker processes / Ray CPUs")
    parser.add_argument("--no-ray", action="store_true", help="only the local pool")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory(prefix="sweep-bench-") as tmp:
        out = Path(tmp)
        start = time.perf_counter()
        with LocalPool(args.workers) as pool:
            timed_sweep(pool, args.workers, 1.0, None, out)  # the workers start and warm up here
            pool_startup = time.perf_counter() - start
            one = timed_sweep(pool, args.seeds, args.duration, 1, out)
            every = timed_sweep(pool, args.seeds, args.duration, None, out)
        per_run = sum(o.wall_s or 0.0 for o in one.outcomes) / len(one.outcomes)
        print(f"{args.seeds} runs of {SCENARIO.stem}, lockstep, {args.duration:g} s simulated each "
              f"({per_run:.2f} s of wall time per run with 1 worker)")
        print(f"  local pool start-up and warm-up: {pool_startup:.2f} s ({args.workers} workers)")
        print(f"  local pool, 1 worker:            {one.wall_s:7.2f} s")
        print(f"  local pool, {args.workers} workers:           {every.wall_s:7.2f} s   "
              f"speed-up {one.wall_s / every.wall_s:.2f}x (target >= 1.7x on 2 cores)")
        same = all(a.worst_max_f == b.worst_max_f for a, b in zip(one.outcomes, every.outcomes, strict=True))
        if not args.no_ray:
            from snake_hil.sweeps.ray_cluster import RayCluster

            session = tempfile.mkdtemp(prefix="ray-", dir="/tmp")
            try:
                start = time.perf_counter()
                with RayCluster(None, local_for_tests=args.workers, temp_dir=session) as cluster:
                    timed_sweep(cluster, args.workers, 1.0, None, out)
                    ray_startup = time.perf_counter() - start
                    on_ray = timed_sweep(cluster, args.seeds, args.duration, None, out)
            finally:
                shutil.rmtree(session, ignore_errors=True)
            print(f"  Ray start-up and warm-up:        {ray_startup:.2f} s")
            print(f"  Ray, {args.workers} CPUs:                  {on_ray.wall_s:7.2f} s   "
                  f"local pool / Ray: {every.wall_s / on_ray.wall_s:.2f}")
            same &= all(a.worst_max_f == b.worst_max_f for a, b in zip(one.outcomes, on_ray.outcomes, strict=True))
        print(f"  results identical run for run (same seeds): {'yes' if same else 'NO'}")


if __name__ == "__main__":
    main()
