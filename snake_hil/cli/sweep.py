"""``snake-hil sweep``: every scenario x seed x parameter combination as independent runs, with statistics
(worker processes on this machine, or a Ray cluster with ``--address``)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from snake_hil import run_modes
from snake_hil.cli.common import EXIT_CODES, CommandError, stop_runs_on_sigterm

if TYPE_CHECKING:
    from snake_hil.sweeps.engine import SweepResult
    from snake_hil.sweeps.results import Outcome

EPILOG = """\
--set SECTION.KEY=V1,V2,...
  sets a scenario key to each value in turn; the values are a comma-separated list of TOML
  literals: numbers (2, 1.5e-3), true/false, "strings" (plain words like table1 may go unquoted),
  arrays ([0.9, 1.1]). --set may repeat: the runs are the cartesian product. Bad names or values
  are refused before anything starts. Seeds 0..N-1 set [run] seed of every run.

examples:
  local (worker processes of its own, one run per core, no network; 2 scenarios x 2 K values x 8
  seeds = 32 runs):
    snake-hil sweep scenarios/paper_n6_case1.toml scenarios/paper_n6_case2.toml \\
        --seeds 8 --mode lockstep --duration 20 --set controller.K=1.0,2.0 --out runs
  cluster (pip install 'snake-hil[sweep]'; `ray start --head` on the head node, `ray start
  --address=HEAD:6379` on the others, snake_hil installed on every node, --out on a shared file
  system; Ray's ports listen on the nodes' addresses: keep the cluster on a private network):
    snake-hil sweep scenarios/paper_n8_case*.toml --seeds 32 --set 'pitch.pattern="table1","geometric"' \\
        --address auto --out /shared/runs          # on a node of the cluster
    snake-hil sweep scenarios/paper_n6_case*.toml --seeds 32 --address ray://HEAD:10001 --out /shared/runs

output: OUT/<UTC>-sweep/ with runs/ (one run folder per run), sweep.csv (one row per run),
sweep.json (per group: count, failed, mean, std, 95 % bootstrap CI of the worst max f_i; the
Case 2 / Case 1 ratios with CI), worst_max_f.png and ratio.png.

exit status: 0 every run completed, 1 a run failed or stopped early, 2 bad input (nothing started),
130 Ctrl-C (the table of what finished is still written), 143 SIGTERM
"""


def register(sub: Any) -> None:
    local = [name for name, mode in run_modes.modes().items() if not mode.on_the_wire and not mode.plant_process]
    sweep = sub.add_parser(
        "sweep", help="run scenarios x seeds x parameter values, here or on a Ray cluster; statistics with "
                      "confidence intervals",
        description="Run every scenario x seed x --set combination as independent runs (worker processes on "
                    "this machine, or a Ray cluster with --address) and write OUT/<UTC>-sweep/ with a table of "
                    "the runs and their statistics.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sweep.add_argument("scenario", type=Path, nargs="+", help="scenario TOML files (see scenarios/)")
    sweep.add_argument("--seeds", type=int, required=True, metavar="N", help="run seeds 0..N-1 ([run] seed)")
    sweep.add_argument("--mode", choices=local, default="lockstep", help="run mode of every run (default: lockstep)")
    sweep.add_argument("--duration", type=float, help="override [run] duration [s] of every run")
    sweep.add_argument("--set", dest="sets", action="append", default=[], metavar="SECTION.KEY=V1,V2,...",
                       help="sweep a scenario key over comma-separated TOML values (repeatable; see below)")
    sweep.add_argument("--workers", type=int, metavar="K",
                       help="runs at once (here: worker processes, default and at most one per core; on a "
                            "cluster: tasks in flight, default all)")
    sweep.add_argument("--address", metavar="ADDR",
                       help="join a Ray cluster: auto (a cluster this machine is part of) or ray://HOST:10001 "
                            "(Ray Client); default: run on this machine, without Ray and without the network")
    sweep.add_argument("--out", type=Path, default=Path("runs"),
                       help="folder that receives the sweep folder (default: runs)")
    sweep.add_argument("--no-plots", action="store_true", help="skip the sweep's PNG figures")
    sweep.add_argument("--no-recording", action="store_true",
                       help="the runs write no run.mcap (each is 4-5 MB per 100 s of run)")
    sweep.set_defaults(handler=cmd_sweep)


class _Bar:
    """The progress bar on stderr: done / failed / remaining, with tqdm's elapsed time and ETA."""

    def __init__(self, total: int) -> None:
        from tqdm import tqdm

        self.total, self.done, self.failed = total, 0, 0
        self._bar = tqdm(total=total, desc="sweep", unit="run", file=sys.stderr, dynamic_ncols=True,
                         smoothing=0.1, bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}]{postfix}")
        self._postfix()

    def _postfix(self) -> None:
        self._bar.set_postfix_str(f"done {self.done}, failed {self.failed}, remaining "
                                  f"{self.total - self.done - self.failed}", refresh=False)

    def __call__(self, _index: int, outcome: Outcome) -> None:
        if outcome.failed:
            self.failed += 1
        else:
            self.done += 1
        self._postfix()
        self._bar.update(1)

    def close(self) -> None:
        self._bar.close()


def cmd_sweep(args: argparse.Namespace) -> int:
    from snake_hil.sweeps import SweepError
    from snake_hil.sweeps.plan import plan_sweep

    if args.workers is not None and args.workers < 1:
        raise CommandError(f"--workers {args.workers}: must be >= 1")
    try:
        plan = plan_sweep(args.scenario, args.seeds, args.mode, args.duration, args.sets)
    except SweepError as err:
        raise CommandError(str(err)) from None
    if not args.no_plots:
        from snake_hil.plots import ensure_backend

        ensure_backend()
    runs = len(plan.variants) * plan.seeds
    print(f"sweep: {len(plan.scenarios)} scenario(s) x {len(plan.variants) // len(plan.scenarios)} combination(s) "
          f"x {plan.seeds} seed(s) = {runs} runs, mode {plan.mode}"
          + (f", {plan.duration:g} s each" if plan.duration else ""), flush=True)
    from snake_hil.sweeps import engine
    from snake_hil.sweeps.backends import open_backend

    try:
        with open_backend(args.workers, args.address) as backend:
            stop_runs_on_sigterm()  # after ray.init, which installs its own SIGTERM handler
            print(f"running on {backend.where}", flush=True)
            bar = _Bar(runs)
            try:
                result = engine.run_sweep(plan, args.out, backend, workers=args.workers, plots=not args.no_plots,
                                          on_outcome=bar, info={"address": args.address, "cpus": backend.cpus},
                                          record=not args.no_recording)
            finally:
                bar.close()
    except ModuleNotFoundError as err:
        if err.name != "ray" and not (err.name or "").startswith("ray."):
            raise
        raise CommandError("snake-hil sweep --address needs Ray, an optional extra: pip install 'snake-hil[sweep]'"
                           ) from None
    except SweepError as err:
        raise CommandError(str(err)) from None
    report(result)
    if result.stopped is not None:
        return EXIT_CODES[result.stopped]
    return EXIT_CODES["completed"] if result.completed == len(result.outcomes) else EXIT_CODES["error"]


def _mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value * 1e3:.3f}"


def _interval(ci: tuple[float, float] | None, scale: float = 1e3, digits: int = 3) -> str:
    return "[n/a]" if ci is None else f"[{ci[0] * scale:.{digits}f}, {ci[1] * scale:.{digits}f}]"


def report(result: SweepResult) -> None:
    """The sweep folder, the counts, one line per group and per Case 2 / Case 1 ratio."""
    from snake_hil.sweeps.results import CSV_NAME, JSON_NAME

    print(f"sweep folder: {result.folder}")
    state = f" ({result.stopped}: unfinished runs cancelled)" if result.stopped else ""
    print(f"  {len(result.outcomes)} runs in {result.wall_s:.1f} s: {result.completed} completed, {result.failed} "
          f"failed, {result.cancelled} cancelled{state}")
    width = max([len(g.variant.label) for g in result.groups] + [5])
    print(f"  {'group':<{width}}  runs  done  worst max f_i [mm]: mean [95 % CI]")
    for group in result.groups:
        described = group.statistics["worst_max_f"]
        done = sum(o.completed for o in group.outcomes)
        touched = group.statistics.get("body_contacts")
        more = (f"  obstacle contacts {touched.mean:.1f} {_interval(touched.ci, 1.0, 1)}"
                if touched is not None and touched.mean is not None else "")
        print(f"  {group.variant.label:<{width}}  {len(group.outcomes):>4}  {done:>4}  "
              f"{_mm(described.mean)} {_interval(described.ci)}{more}")
    if result.ratios:
        print("  Case 2 / Case 1 of the mean worst max f_i [95 % CI]:")
        for pair in result.ratios:
            value = "n/a" if pair.ratio.value is None else f"{pair.ratio.value:.3f}"
            print(f"    {pair.label}: {value} {_interval(pair.ratio.ci, 1.0)}  "
                  f"({pair.case2.variant.name} / {pair.case1.variant.name})")
            if pair.contacts is not None:
                contacts = "n/a" if pair.contacts.value is None else f"{pair.contacts.value:.3f}"
                print(f"      obstacle contacts, Case 2 / Case 1 of the mean: {contacts} "
                      f"{_interval(pair.contacts.ci, 1.0)}")
    failures = [(spec, o) for spec, o in zip(result.plan.runs, result.outcomes, strict=True) if o.failed]
    for spec, outcome in failures[:10]:
        print(f"  run {spec.index} {spec.variant.label} seed {spec.seed}: {outcome.status}: {outcome.error}")
    if len(failures) > 10:
        print(f"  ... and {len(failures) - 10} more (sweep.csv has every error)")
    figures = ", ".join(p.name for p in result.figures)
    print(f"  table: {CSV_NAME}, statistics: {JSON_NAME}" + (f", figures: {figures}" if figures else ""))
    if result.figures_problem:
        print(f"  figures not drawn: {result.figures_problem}", file=sys.stderr)


__all__ = ["register"]
