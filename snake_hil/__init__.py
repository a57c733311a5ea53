"""snake_hil: a hardware-in-the-loop testbed for a wheeled snake robot.

The public API (everything else is internal, its names private by convention)::

    import snake_hil

    scenario = snake_hil.Scenario.load("scenarios/paper_n6_case2.toml").replace(run={"seed": 4})
    result = snake_hil.run(scenario, mode="lockstep", duration=10)      # a whole run, as the CLI's
    table = snake_hil.sweep([scenario], seeds=5, sets={"controller.K": [1.0, 2.0]})
    with snake_hil.session(scenario, mode="lockstep") as s:             # a run a script steps
        s.run_until(event="mode_switch", timeout=5)
        s.measure("max_f", s.run_for(2).max_f, upper=0.05)

- :class:`Scenario` -- ``load``, ``from_toml``, ``replace``, ``to_toml``: validated as files are.
- :func:`run` -> :class:`Result`; :func:`sweep` -> :class:`SweepTable`.
- :func:`session` -> :class:`Session` (``step``, ``run_for``, ``run_until``, ``inject``, ``clear``,
  ``expect``, ``measure``, ``steer``), giving :class:`State`, :class:`Segment`,
  :class:`Measurement`, :class:`Expectation`, :class:`InjectedFault`, and raising
  :class:`SessionError`, :class:`RunEndedError`, :class:`ConditionTimeoutError`.
- :class:`ScenarioError`: a scenario (file or code) that cannot run, naming the key.

The names are imported when first used, so ``import snake_hil`` (and every command) stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from snake_hil.api import (
        ConditionTimeoutError,
        Event,
        Expectation,
        InjectedFault,
        Measurement,
        Result,
        RunEndedError,
        Segment,
        Session,
        SessionError,
        State,
        SweepTable,
        run,
        session,
        sweep,
    )
    from snake_hil.scenario import Scenario, ScenarioError

__all__ = [
    "ConditionTimeoutError", "Event", "Expectation", "InjectedFault", "Measurement", "Result", "RunEndedError",
    "Scenario", "ScenarioError", "Segment", "Session", "SessionError", "State", "SweepTable", "run", "session",
    "sweep",
]

#: where each public name lives (imported on first use: PEP 562)
_HOMES = {name: "snake_hil.api" for name in __all__} | {"Scenario": "snake_hil.scenario",
                                                         "ScenarioError": "snake_hil.scenario"}


def __getattr__(name: str) -> Any:
    if name in _HOMES:
        value = getattr(importlib.import_module(_HOMES[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'snake_hil' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
