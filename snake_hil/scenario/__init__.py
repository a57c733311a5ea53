"""Scenario files: TOML in, validated dataclasses out, and back to TOML for the run folder.

A scenario names the robot, the reference path, the controller and the run length::

    spec = 1
    name = "paper_n6_case2"
    [robot]
    n = 6
    [controller]
    case = 2

Every key, with its type, default, unit and meaning, is :func:`snake_hil.scenario.keys.scenario_keys`
(``snake-hil check --keys``, the docs' scenario-key reference), generated from the section
dataclasses, so this docstring lists none of them.

The sections are the dataclasses of :mod:`snake_hil.scenario.sections`: pure data, so loading a
scenario loads no controller, emulator or physics code.

Every key is optional except ``spec`` and ``[robot] n``; defaults are the paper's. Unknown keys,
wrong types and out-of-range values raise :class:`ScenarioError` naming the file, the key and the
value, before anything runs. So do scenarios whose run would be too big to build: the sizes a run
needs (control ticks, reference-table rows, path nodes, physics steps, mode-prediction samples;
:func:`run_sizes`) are computed from the keys alone and checked against the limits below, both
when a file is loaded and when :meth:`Scenario.with_duration` overrides the duration.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from snake_hil.config import ConfigError
from snake_hil.model.geometry import ChainGeometry
from snake_hil.scenario.faults import FaultSpec
from snake_hil.scenario.obstacles import ObstacleSpec
from snake_hil.scenario.sections import (
    ControllerConfig,
    PhysicsConfig,
    PitchConfig,
    RandomizeConfig,
    ReferenceConfig,
    RunConfig,
    SafetyConfig,
)

#: the scenario format version this code reads
SPEC_VERSION = 1

#: links a scenario's robot may have: the mode set grows as 2^(n-1) (32,647 modes at n = 16), and
#: 16 links is the largest robot this project targets
MIN_LINKS = 4
MAX_LINKS = 16


class ScenarioError(ValueError):
    """A scenario file cannot be used; the message names the file, key and value."""


@dataclass(frozen=True)
class Scenario:
    """A whole scenario, validated."""

    name: str
    robot: ChainGeometry
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    run: RunConfig = field(default_factory=RunConfig)
    pitch: PitchConfig = field(default_factory=PitchConfig)
    plant: PhysicsConfig = field(default_factory=PhysicsConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    randomize: RandomizeConfig = field(default_factory=RandomizeConfig)
    faults: tuple[FaultSpec, ...] = ()
    obstacles: tuple[ObstacleSpec, ...] = ()
    description: str = ""
    spec: int = SPEC_VERSION
    source: str = ""

    @classmethod
    def load(cls, path: str | Path) -> Scenario:
        """Read and validate a scenario file (:class:`ScenarioError`, one line naming the key)."""
        from snake_hil.scenario.loading import load_scenario

        return load_scenario(path)

    @classmethod
    def from_toml(cls, text: str, source: str = "<scenario>") -> Scenario:
        """A scenario from TOML text, validated as a file is (``source`` names it in errors)."""
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ScenarioError(f"{source}: not TOML: {err}") from None
        from snake_hil.scenario.loading import scenario_from_dict

        return scenario_from_dict(data, source)

    def to_toml(self) -> str:
        """The scenario as TOML with every key written out (the run folder's ``scenario.toml``);
        :meth:`from_toml` reads it back to an equal scenario."""
        from snake_hil.scenario.writing import scenario_to_toml

        return scenario_to_toml(self)

    def to_dict(self) -> dict[str, Any]:
        """The scenario as the table a file parses to, every key given (``[[faults]]`` and
        ``[[obstacles]]`` as lists of tables)."""
        import tomllib

        return tomllib.loads(self.to_toml())

    def replace(self, **changes: Any) -> Scenario:
        """This scenario with some keys changed, validated again as a file is.

        Each keyword is a section, given as a table of its keys (``controller={"K": 3}``,
        ``run={"seed": 4, "duration": 20}``: the other keys of the section are kept), or a
        top-level key (``name="mine"``, ``description=...``, ``faults=[{"kind": ..., ...}]``,
        ``obstacles=[...]``: lists replace the whole list). Raises :class:`ScenarioError` naming
        the key, as a file with that value would."""
        from snake_hil.scenario.loading import SECTIONS, scenario_from_dict

        data = self.to_dict()
        for key, value in changes.items():
            if key in SECTIONS:
                if not isinstance(value, Mapping):
                    raise ScenarioError(f"replace({key}=...): a section is given as a table of its keys, "
                                        f"e.g. {key}={{...}}")
                data[key] = {**data.get(key, {}), **value}
            elif key in ("faults", "obstacles"):
                data[key] = [dict(entry) if isinstance(entry, Mapping) else _as_table(entry) for entry in value]
            else:
                data[key] = value
        source = f"{self.source or self.name} (replaced: {', '.join(changes)})"
        return scenario_from_dict(data, source)

    def with_duration(self, duration: float, origin: str = "--duration") -> Scenario:
        """This scenario with ``[run] duration`` replaced, validated again (sizes included).

        ``origin`` names where the value came from in the error message (the CLI's ``--duration``).
        Raises :class:`ScenarioError` for a non-finite, non-positive or too long duration.
        """
        file = self.source or "<scenario>"
        from snake_hil.scenario.loading import _shown
        from snake_hil.scenario.sizes import check_sizes

        term = f"[run] duration = {_shown(duration)} ({origin})"
        if (isinstance(duration, bool) or not isinstance(duration, (int, float)) or not math.isfinite(duration)
                or not duration > 0):
            raise ScenarioError(f"{file}: {term}: must be a finite number > 0")
        try:
            run = dataclasses.replace(self.run, duration=float(duration))
        except ConfigError as err:
            raise ScenarioError(f"{file}: {term}: {err.problem}") from None
        scenario = dataclasses.replace(self, run=run)
        check_sizes(scenario, file, duration_term=term)
        return scenario


def _as_table(entry: Any) -> dict[str, Any]:
    """A fault or obstacle given as its dataclass, as the table a file would hold (unset keys left out)."""
    if dataclasses.is_dataclass(entry) and not isinstance(entry, type):
        return {key: value for key, value in dataclasses.asdict(entry).items() if value is not None}
    raise ScenarioError(f"replace(): {entry!r} is neither a table nor a fault or obstacle")


# the jobs of this package, one module each: reading, sizes, writing (imported after Scenario)
from snake_hil.scenario.loading import (  # noqa: E402
    MAX_FILE_BYTES,
    MAX_NAME_LENGTH,
    SECTIONS,
    build_section,
    default_name,
    load_scenario,
    scenario_from_dict,
)
from snake_hil.scenario.sizes import (  # noqa: E402
    MAX_PATH_NODES,
    MAX_PHYSICS_STEPS,
    MAX_PREDICTION_LINK_SAMPLES,
    MAX_TABLE_ROWS,
    MAX_TICKS,
    RunSizes,
    mode_count,
    reference_end,
    run_sizes,
)
from snake_hil.scenario.writing import scenario_to_toml  # noqa: E402

__all__ = [
    "MAX_FILE_BYTES", "MAX_LINKS", "MAX_NAME_LENGTH", "MAX_PATH_NODES", "MAX_PHYSICS_STEPS",
    "MAX_PREDICTION_LINK_SAMPLES", "MAX_TABLE_ROWS", "MAX_TICKS", "MIN_LINKS", "SECTIONS", "SPEC_VERSION",
    "RunSizes", "Scenario", "ScenarioError", "build_section", "default_name", "load_scenario", "mode_count",
    "reference_end", "run_sizes", "scenario_from_dict", "scenario_to_toml",
]
