"""``robot``: the physical robot -- ``/dev/ttyUSB0`` (or any port) and a Motive host -- on the
wall clock: the real-time mode pointed at hardware; the mode's name is what the run folder records."""

from __future__ import annotations

from snake_hil.loop import RunSteps
from snake_hil.run_modes import RunOptions
from snake_hil.run_modes.realtime import steps_with
from snake_hil.run_setup import RunSetup
from snake_hil.scenario import Scenario


def steps(scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunSteps:
    """The ``robot`` run mode (see :mod:`snake_hil.run_modes`)."""
    return steps_with(scenario, setup, options, "robot")
