"""``snake-hil --help``: the wall time of the command line's start, against what it used to load.

Per round, interleaved so a busy machine slows all alike: the interpreter alone (``python -c
pass``), ``snake-hil --help`` and ``snake-hil run --help`` as a user types them (the console
script), and the baseline -- a process that imports what building the parser imported before the
command modules loaded their libraries on use (``snake_hil.loop``, ``robot.io``, ``run_setup``,
``scenario``, ``plots``: scipy and numba with them). Prints the median and quartiles over the rounds,
and each command's ratio to the baseline. Target: ``snake-hil --help`` <= 0.5 s.
Usage: python benchmarks/cli_help.py [--rounds 15]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

#: what the parser's construction imported before the command modules imported on use
BEFORE = ("import snake_hil.loop, snake_hil.robot.io, snake_hil.run_setup, snake_hil.scenario, snake_hil.plots, "
          "snake_hil.robot.live, snake_hil.robot.chain, snake_hil.run_modes")


def wall(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15)
    args = parser.parse_args()
    script = shutil.which("snake-hil", path=str(Path(sys.executable).parent)) or "snake-hil"
    commands = {
        "python -c pass": [sys.executable, "-c", "pass"],
        "snake-hil --help": [script, "--help"],
        "snake-hil run --help": [script, "run", "--help"],
        "baseline: the old import set": [sys.executable, "-c", BEFORE],
    }
    for command in commands.values():  # warm the file cache (and numba's cache) once
        wall(command)
    times: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(args.rounds):
        for name, command in commands.items():
            times[name].append(wall(command))
    baseline = statistics.median(times["baseline: the old import set"])
    print(f"wall time over {args.rounds} rounds: median [quartiles], and the median's ratio to the baseline")
    for name, values in times.items():
        q1, median, q3 = statistics.quantiles(values, n=4)
        print(f"  {name:32s} {median:6.3f} s [{q1:.3f}, {q3:.3f}]   {median / baseline:5.2f}x")
    verdict = "met" if statistics.median(times["snake-hil --help"]) <= 0.5 else "MISSED"
    print(f"target snake-hil --help <= 0.5 s: {verdict}")


if __name__ == "__main__":
    main()
