"""Runs that go wrong inside a sweep task, for the sweep tests (imported by the workers by name).

Each is a run function with the signature of a run mode's ``run``: it runs the real kinematic
mode unless its seed picks a failure.
"""

import os
import time

from snake_hil import run_modes
from snake_hil.loop import RunResult
from snake_hil.run_setup import RunSetup
from snake_hil.scenario import Scenario


def _kinematic(scenario: Scenario, setup: RunSetup, options: run_modes.RunOptions) -> RunResult:
    return run_modes.get("kinematic").run(scenario, setup, options)


def raise_or_crash(scenario: Scenario, setup: RunSetup, options: run_modes.RunOptions) -> RunResult:
    """Seed 1 raises inside the task; seed 2 kills its worker process; the others run."""
    if scenario.run.seed == 1:
        raise RuntimeError(f"injected failure of {scenario.name} seed 1")
    if scenario.run.seed == 2:
        os._exit(3)  # the worker dies mid-task, as on a segfault or the OOM killer
    return _kinematic(scenario, setup, options)


def slow_after_seed_0(scenario: Scenario, setup: RunSetup, options: run_modes.RunOptions) -> RunResult:
    """Seed 0 runs at once; every other seed first waits 20 s (long enough to be cancelled), in
    Python code as a run is (a cancelled task's KeyboardInterrupt arrives between bytecodes)."""
    if scenario.run.seed != 0:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            time.sleep(0.05)
    return _kinematic(scenario, setup, options)
