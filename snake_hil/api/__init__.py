"""The public Python API: scenarios in code, whole runs and sweeps, and sessions that scripts step.

Re-exported at the top (``import snake_hil``): see :mod:`snake_hil` for the list. This package is
the top layer beside the CLI; a session in robot mode loads no emulator or simulator code.
"""

from __future__ import annotations

from snake_hil.api.results import Event, Result
from snake_hil.api.running import SweepTable, run, sweep
from snake_hil.api.sessions import (
    ConditionTimeoutError,
    Expectation,
    InjectedFault,
    Measurement,
    RunEndedError,
    Segment,
    Session,
    SessionError,
    State,
    session,
)

__all__ = [
    "ConditionTimeoutError", "Event", "Expectation", "InjectedFault", "Measurement", "Result", "RunEndedError",
    "Segment", "Session", "SessionError", "State", "SweepTable", "run", "session", "sweep",
]
