"""Reading a scenario: TOML or a dict in, every key checked, a :class:`~snake_hil.scenario.Scenario` out."""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from pathlib import Path
from typing import Any

from snake_hil.config import ConfigError, read_toml_file
from snake_hil.model.geometry import ChainGeometry
from snake_hil.model.modes import enumerate_modes
from snake_hil.scenario import MAX_LINKS, MIN_LINKS, SPEC_VERSION, Scenario, ScenarioError
from snake_hil.scenario.faults import FaultSpec
from snake_hil.scenario.obstacles import ObstacleSpec
from snake_hil.scenario.sections import (
    MAX_SOLVER_ITERATIONS,
    ControllerConfig,
    PhysicsConfig,
    PitchConfig,
    RandomizeConfig,
    ReferenceConfig,
    RunConfig,
    SafetyConfig,
)
from snake_hil.scenario.sizes import check_sizes, mode_count

#: largest scenario file read (a scenario is a small text file; this bounds what a mistake can load)
MAX_FILE_BYTES = 16 * 2**20
#: longest scenario name: it names the run folder ``runs/<UTC stamp>-<name>``
MAX_NAME_LENGTH = 100
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")

SECTIONS: dict[str, type] = {
    "robot": ChainGeometry,
    "reference": ReferenceConfig,
    "controller": ControllerConfig,
    "run": RunConfig,
    "pitch": PitchConfig,
    "plant": PhysicsConfig,
    "safety": SafetyConfig,
    "randomize": RandomizeConfig,
}
_TOP_LEVEL = {"spec", "name", "description", "faults", "obstacles", *SECTIONS}


def key_of(f: dataclasses.Field[Any]) -> str:
    """A section field's key in the file: its name, or the ``key`` its metadata gives (``K``)."""
    return str(f.metadata.get("key", f.name))


#: longest value repr quoted in a message; longer ones are cut (a message stays one readable line)
_SHOWN_LENGTH = 120


def _shown(value: Any) -> str:
    """repr(value) for a message, cut to ``_SHOWN_LENGTH`` characters and kept on one line."""
    text = repr(value)
    if len(text) > _SHOWN_LENGTH:
        text = text[: _SHOWN_LENGTH - 3] + "..."
    return text


#: how a message names what a value must be
_TYPE_NAMES: dict[Any, str] = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against a field's type hint; convert TOML lists to tuples."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(options) == 1:
            return _coerce(value, options[0], where)
        for option in options:  # e.g. float | str: a number of seconds or "auto"
            try:
                return _coerce(value, option, where)
            except ScenarioError:
                continue
        raise ScenarioError(f"{where} = {_shown(value)}: must be "
                            + " or ".join(_TYPE_NAMES.get(option, str(option)) for option in options))
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where} = {_shown(value)}: must be true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where} = {_shown(value)}: must be an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{where} = {_shown(value)}: must be a number")
        if not math.isfinite(value):
            raise ScenarioError(f"{where} = {_shown(value)}: must be finite")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where} = {_shown(value)}: must be a string")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ScenarioError(f"{where} = {_shown(value)}: must be a list")
        args = typing.get_args(hint)
        item_hint = args[0]
        return tuple(_coerce(item, item_hint, f"{where}[{i}]") for i, item in enumerate(value))
    raise TypeError(f"unsupported type hint {hint}")


def _require_table(table: Any, file: str, section: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{file}: [{section}] must be a table, got {_shown(table)}")
    return table


def build_section(cls: type, table: Any, file: str, section: str) -> Any:
    """Build dataclass ``cls`` from a TOML table, rejecting unknown keys and invalid values."""
    table = _require_table(table, file, section)
    hints = typing.get_type_hints(cls)
    fields = {key_of(f): f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in fields:
            raise ScenarioError(
                f"{file}: [{section}] unknown key {key!r} (= {_shown(value)}); known keys: {', '.join(sorted(fields))}"
            )
        f = fields[key]
        kwargs[f.name] = _coerce(value, hints[f.name], f"{file}: [{section}] {key}")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        key = next((k for k, f in fields.items() if f.name == err.field), err.field)
        raise ScenarioError(f"{file}: [{section}] {key} = {_shown(err.value)}: {err.problem}") from None


def default_name(file: str) -> str:
    """The name of a scenario without ``name``: its file's stem made a valid name ("scenario" if empty)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(file).stem).lstrip(".-")[:MAX_NAME_LENGTH]
    return stem or "scenario"


def _check_name(name: Any, file: str) -> str:
    where = f"{file}: name = {_shown(name)}"
    if not isinstance(name, str):
        raise ScenarioError(f"{where}: must be a string")
    if not 1 <= len(name) <= MAX_NAME_LENGTH or not _NAME.fullmatch(name):
        given = f" ({len(name)} characters)" if len(name) > MAX_NAME_LENGTH else ""
        raise ScenarioError(
            f"{where}{given}: must be 1..{MAX_NAME_LENGTH} characters: letters, digits, '_', '.' and '-', "
            "not starting with '.' or '-' (it names the run folder)"
        )
    return name


def scenario_from_dict(data: dict[str, Any], file: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario (as from tomllib) into a :class:`Scenario`.

    Raises :class:`ScenarioError` (one line: file, key, value, problem) for anything that would
    fail later, including a run too big to build (:func:`run_sizes`); nothing is built here.
    """
    if not isinstance(data, dict):
        raise ScenarioError(f"{file}: a scenario must be a table of keys, got {_shown(data)}")
    for key in data:
        if key not in _TOP_LEVEL:
            raise ScenarioError(
                f"{file}: unknown key {key!r} (= {_shown(data[key])}); known keys: {', '.join(sorted(_TOP_LEVEL))}"
            )
    if "spec" not in data:
        raise ScenarioError(f"{file}: missing key 'spec' (this version reads spec = {SPEC_VERSION})")
    spec = data["spec"]
    if isinstance(spec, bool) or not isinstance(spec, int) or spec != SPEC_VERSION:
        kind = "" if isinstance(spec, int) and not isinstance(spec, bool) else " (an integer)"
        raise ScenarioError(f"{file}: spec = {_shown(spec)}: this version reads spec = {SPEC_VERSION}{kind}")
    name = _check_name(data["name"], file) if "name" in data else default_name(file)
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ScenarioError(f"{file}: description = {_shown(description)}: must be a string")
    for key in SECTIONS:
        if key in data:
            _require_table(data[key], file, key)
    robot = data.get("robot", {})
    if "n" not in robot:
        raise ScenarioError(f"{file}: [robot] n is required (number of links, {MIN_LINKS}..{MAX_LINKS})")
    n = _coerce(robot["n"], int, f"{file}: [robot] n")
    if not MIN_LINKS <= n <= MAX_LINKS:
        raise ScenarioError(
            f"{file}: [robot] n = {_shown(n)}: must be {MIN_LINKS}..{MAX_LINKS} (modes grow as 2^(n-1): "
            f"{mode_count(MAX_LINKS):,} modes at n = {MAX_LINKS}, the largest robot this testbed targets)"
        )
    sections = {key: build_section(cls, data.get(key, {}), file, key) for key, cls in SECTIONS.items()}
    faults_data = data.get("faults", [])
    if not isinstance(faults_data, list):
        raise ScenarioError(f"{file}: faults = {_shown(faults_data)}: must be an array of tables ([[faults]])")
    faults = tuple(build_section(FaultSpec, entry, file, f"faults #{i + 1}") for i, entry in enumerate(faults_data))
    obstacles_data = data.get("obstacles", [])
    if not isinstance(obstacles_data, list):
        raise ScenarioError(f"{file}: obstacles = {_shown(obstacles_data)}: must be an array of tables ([[obstacles]])")
    obstacles = tuple(build_section(ObstacleSpec, entry, file, f"obstacles #{i + 1}")
                      for i, entry in enumerate(obstacles_data))
    scenario = Scenario(name=name, description=description, source=file, faults=faults, obstacles=obstacles,
                        **sections)
    _check_across_sections(scenario, file)
    return scenario


def _check_across_sections(scenario: Scenario, file: str) -> None:
    n = scenario.robot.n
    ctrl, run = scenario.controller, scenario.run
    count = mode_count(n)
    for key in ("fixed_mode", "initial_mode"):
        number = getattr(ctrl, key)
        if number > count:
            raise ScenarioError(f"{file}: [controller] {key} = {number}: no such mode for n = {n} (modes 1..{count})")
    fixed = ctrl.fixed_mode
    if ctrl.case == 1 and ctrl.lift_limit and fixed not in {m.number for m in enumerate_modes(n, lift_limit=True)}:
        raise ScenarioError(f"{file}: [controller] fixed_mode = {fixed}: excluded by the lift limit for n = {n}")
    if scenario.reference.table_dt is not None and scenario.reference.table_dt > ctrl.switch_period:
        raise ScenarioError(
            f"{file}: [reference] table_dt = {scenario.reference.table_dt}: must not exceed "
            f"[controller] switch_period = {ctrl.switch_period}"
        )
    if scenario.reference.path == "live":
        for number, obstacle in enumerate(scenario.obstacles, start=1):
            if obstacle.follow_reference:
                raise ScenarioError(
                    f"{file}: [[obstacles]] #{number} follow_reference = true: with [reference] path = \"live\" the "
                    "path is not known before the run; give the corridor's points"
                )
    if run.control_period > ctrl.switch_period:
        raise ScenarioError(
            f"{file}: [run] control_rate = {run.control_rate!r}: the control period ({run.control_period!r} s) must "
            f"not exceed [controller] switch_period = {ctrl.switch_period!r}"
        )
    if scenario.plant.solver_iterations > MAX_SOLVER_ITERATIONS:
        raise ScenarioError(
            f"{file}: [plant] solver_iterations = {scenario.plant.solver_iterations}: must be <= "
            f"{MAX_SOLVER_ITERATIONS:,}"
        )
    check_sizes(scenario, file)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (raises :class:`ScenarioError`, one line)."""
    data = read_toml_file(path, "scenario file", MAX_FILE_BYTES, ScenarioError)
    return scenario_from_dict(data, str(path))


