"""Scenario files: TOML in, validated dataclasses out, and back to TOML for the run folder.

A scenario names the robot, the reference path, the controller and the run length::

    spec = 1
    name = "paper_n6_case2"
    [robot]       n, l_f, l_b, l_g, l_w, link_masses
    [reference]   path = "serpenoid" | "points", speed, alpha, period, x0, y0, nu0, points,
                  head_start, table_dt
    [controller]  case, K, K_r, switch_period, prediction_dt, c_s, lift_limit, fixed_mode,
                  initial_mode
    [run]         duration, control_rate, yaw_command = "velocity" | "position"
    [pitch]       k_p, k_i, epsilon, pattern = "table1" | "geometric"   (plant modes)
    [plant]       time_step, solver_iterations, gravity, wheel/floor/body friction,
                  wheel_contact_stiffness, wheel_contact_damping, grounded_force_threshold, gui

Every key is optional except ``spec``; defaults are the paper's. Unknown keys, wrong types and
out-of-range values raise :class:`ScenarioError` naming the file, the key and the value, before
anything runs.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from snake_hil.config import ConfigError, require_choice, require_positive
from snake_hil.control.controller import ControllerConfig
from snake_hil.control.pitch import PitchConfig
from snake_hil.faults import FaultSpec, SafetyConfig
from snake_hil.model.geometry import ChainGeometry
from snake_hil.model.modes import enumerate_modes
from snake_hil.sim.world import PhysicsConfig

#: the scenario format version this code reads
SPEC_VERSION = 1


class ScenarioError(ValueError):
    """A scenario file cannot be used; the message names the file, key and value."""


@dataclass(frozen=True)
class ReferenceConfig:
    """The desired head path and how the head moves along it."""

    #: "serpenoid" (paper eqs. (12)-(15)) or "points" (any planar path through ``points``)
    path: str = "serpenoid"
    #: head speed along the path [m/s] (paper: s = 0.0075 t)
    speed: float = 0.0075
    #: serpenoid winding angle alpha [rad]
    alpha: float = 1.0
    #: serpenoid "period" T [1/m]
    period: float = 1.5
    #: serpenoid start point [m]
    x0: float = 0.0
    y0: float = 0.0
    #: serpenoid initial tangent angle [rad]; unset means nu(0) = alpha
    nu0: float | None = None
    #: path = "points": the path as [[x, y], ...] [m]
    points: tuple[tuple[float, float], ...] | None = None
    #: path = "points": head arc length at t = 0 [m]; unset means the least that fits the body
    head_start: float | None = None
    #: look-up table step [s]; unset means one row per control period
    table_dt: float | None = None

    def __post_init__(self) -> None:
        require_choice(self, "path", ("serpenoid", "points"))
        require_positive(self, "speed", "period")
        if self.table_dt is not None:
            require_positive(self, "table_dt")
        if self.path == "points":
            if self.points is None or len(self.points) < 3:
                raise ConfigError("points", self.points, 'path = "points" needs at least 3 points [[x, y], ...]')
            if any(len(p) != 2 for p in self.points):
                raise ConfigError("points", self.points, "every point must be [x, y]")
            if self.head_start is not None and self.head_start < 0:
                raise ConfigError("head_start", self.head_start, "must be >= 0")
        elif self.points is not None or self.head_start is not None:
            key = "points" if self.points is not None else "head_start"
            raise ConfigError(key, getattr(self, key), 'only used with path = "points"')


@dataclass(frozen=True)
class RunConfig:
    """How long and how fast a run goes."""

    #: simulated duration [s]
    duration: float = 100.0
    #: control loop rate [Hz]
    control_rate: float = 50.0
    #: how yaw joints receive u on a plant: "position" (u integrated into Goal Position, 0.088 deg
    #: resolution; the default: lower head and joint errors in lockstep and direct runs) or
    #: "velocity" (Goal Velocity, quantised to 0.229 rpm, comparable to the gait's joint rates)
    yaw_command: str = "position"

    def __post_init__(self) -> None:
        require_positive(self, "duration", "control_rate")
        require_choice(self, "yaw_command", ("velocity", "position"))
        if self.control_rate > 2000:
            raise ConfigError("control_rate", self.control_rate, "must be <= 2000 Hz")

    @property
    def control_period(self) -> float:
        return 1.0 / self.control_rate

    @property
    def ticks(self) -> int:
        """Control ticks in the run (t = 0 .. duration inclusive of t = 0, exclusive of the end)."""
        return math.ceil(self.duration * self.control_rate - 1e-9)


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
    faults: tuple[FaultSpec, ...] = ()
    description: str = ""
    spec: int = SPEC_VERSION
    source: str = ""

    def with_duration(self, duration: float) -> Scenario:
        return dataclasses.replace(self, run=dataclasses.replace(self.run, duration=duration))


_SECTIONS: dict[str, type] = {
    "robot": ChainGeometry,
    "reference": ReferenceConfig,
    "controller": ControllerConfig,
    "run": RunConfig,
    "pitch": PitchConfig,
    "plant": PhysicsConfig,
    "safety": SafetyConfig,
}
_TOP_LEVEL = {"spec", "name", "description", "faults", *_SECTIONS}


def _key_of(f: dataclasses.Field[Any]) -> str:
    return str(f.metadata.get("key", f.name))


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against a field's type hint; convert TOML lists to tuples."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(options) != 1:
            raise TypeError(f"unsupported type hint {hint}")
        return _coerce(value, options[0], where)
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(f"{where} = {value!r}: must be true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"{where} = {value!r}: must be an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"{where} = {value!r}: must be a number")
        if not math.isfinite(value):
            raise ScenarioError(f"{where} = {value!r}: must be finite")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(f"{where} = {value!r}: must be a string")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ScenarioError(f"{where} = {value!r}: must be a list")
        args = typing.get_args(hint)
        item_hint = args[0]
        return tuple(_coerce(item, item_hint, f"{where}[{i}]") for i, item in enumerate(value))
    raise TypeError(f"unsupported type hint {hint}")


def build_section(cls: type, table: Any, file: str, section: str) -> Any:
    """Build dataclass ``cls`` from a TOML table, rejecting unknown keys and invalid values."""
    if not isinstance(table, dict):
        raise ScenarioError(f"{file}: [{section}] must be a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {_key_of(f): f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in fields:
            raise ScenarioError(
                f"{file}: [{section}] unknown key {key!r} (= {value!r}); known keys: {', '.join(sorted(fields))}"
            )
        f = fields[key]
        kwargs[f.name] = _coerce(value, hints[f.name], f"{file}: [{section}] {key}")
    try:
        return cls(**kwargs)
    except ConfigError as err:
        key = next((k for k, f in fields.items() if f.name == err.field), err.field)
        raise ScenarioError(f"{file}: [{section}] {key} = {err.value!r}: {err.problem}") from None


def scenario_from_dict(data: dict[str, Any], file: str = "<scenario>") -> Scenario:
    """Validate a parsed scenario (as from tomllib) into a :class:`Scenario`."""
    for key in data:
        if key not in _TOP_LEVEL:
            raise ScenarioError(
                f"{file}: unknown key {key!r} (= {data[key]!r}); known keys: {', '.join(sorted(_TOP_LEVEL))}"
            )
    if "spec" not in data:
        raise ScenarioError(f"{file}: missing key 'spec' (this version reads spec = {SPEC_VERSION})")
    if data["spec"] != SPEC_VERSION or isinstance(data["spec"], bool):
        raise ScenarioError(f"{file}: spec = {data['spec']!r}: this version reads spec = {SPEC_VERSION}")
    name = data.get("name", Path(file).stem)
    description = data.get("description", "")
    for key, value in (("name", name), ("description", description)):
        if not isinstance(value, str):
            raise ScenarioError(f"{file}: {key} = {value!r}: must be a string")
    if not name or any(c in name for c in "/\\ \t\n"):
        raise ScenarioError(f"{file}: name = {name!r}: must be a non-empty word without spaces or slashes")
    if "robot" not in data or "n" not in data.get("robot", {}):
        raise ScenarioError(f"{file}: [robot] n is required (number of links, >= 4)")
    sections = {key: build_section(cls, data.get(key, {}), file, key) for key, cls in _SECTIONS.items()}
    faults_data = data.get("faults", [])
    if not isinstance(faults_data, list):
        raise ScenarioError(f"{file}: faults = {faults_data!r}: must be an array of tables ([[faults]])")
    faults = tuple(build_section(FaultSpec, entry, file, f"faults #{i + 1}") for i, entry in enumerate(faults_data))
    scenario = Scenario(name=name, description=description, source=file, faults=faults, **sections)
    _check_across_sections(scenario, file)
    return scenario


def _check_across_sections(scenario: Scenario, file: str) -> None:
    n = scenario.robot.n
    count = len(enumerate_modes(n))
    allowed = {m.number for m in enumerate_modes(n, scenario.controller.lift_limit)}
    for key in ("fixed_mode", "initial_mode"):
        number = getattr(scenario.controller, key)
        if number > count:
            raise ScenarioError(f"{file}: [controller] {key} = {number}: no such mode for n = {n} (modes 1..{count})")
    fixed = scenario.controller.fixed_mode
    if scenario.controller.case == 1 and fixed not in allowed:
        raise ScenarioError(f"{file}: [controller] fixed_mode = {fixed}: excluded by the lift limit for n = {n}")
    if scenario.reference.table_dt is not None and scenario.reference.table_dt > scenario.controller.switch_period:
        raise ScenarioError(
            f"{file}: [reference] table_dt = {scenario.reference.table_dt}: must not exceed "
            f"[controller] switch_period = {scenario.controller.switch_period}"
        )


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    file = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise ScenarioError(f"{file}: cannot read scenario file ({err.strerror})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ScenarioError(f"{file}: not valid TOML: {err}") from None
    return scenario_from_dict(data, file)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario as resolved (every default written out); unset optional keys are comments."""
    lines = [
        f"# resolved from {scenario.source}" if scenario.source else "# resolved scenario",
        f"spec = {scenario.spec}",
        f"name = {_toml_value(scenario.name)}",
        f"description = {_toml_value(scenario.description)}",
    ]
    for fault in scenario.faults:
        lines += ["", "[[faults]]"]
        for f in dataclasses.fields(fault):
            value = getattr(fault, f.name)
            lines.append(f"# {f.name} = (unset)" if value is None else f"{f.name} = {_toml_value(value)}")
    for section in _SECTIONS:
        obj = getattr(scenario, section)
        lines += ["", f"[{section}]"]
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            value = getattr(obj, f.name)
            key = _key_of(f)
            lines.append(f"# {key} = (unset)" if value is None else f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"
