"""Scenario files: TOML in, validated dataclasses out, and back to TOML for the run folder.

A scenario names the robot, the reference path, the controller and the run length::

    spec = 1
    name = "paper_n6_case2"
    [robot]       n, l_f, l_b, l_g, l_w, link_masses
    [reference]   path = "serpenoid" | "points" | "live", speed, alpha, period, x0, y0, nu0, points,
                  head_start, table_dt, online, live_source, live_listen, live_delay, live_timeout,
                  live_max_speed, live_spacing, live_turn_curvature
    [controller]  case, K, K_r, switch_period, prediction_dt, c_s, lift_limit, fixed_mode,
                  initial_mode
    [run]         duration, control_rate, yaw_command = "velocity" | "position"
    [pitch]       k_p, k_i, epsilon, pattern = "table1" | "geometric", refresh_period  (plant modes)
    [plant]       time_step, solver_iterations, gravity, wheel/floor/body friction,
                  wheel_contact_stiffness, wheel_contact_damping, grounded_force_threshold, gui
    [safety]      safe_stop_after, bus_watchdog, hardware_poll, mocap_jump, max_joint_speed,
                  yaw_limit, pitch_limit
    [[faults]]    kind, at, duration, servo, probability, value, seed   (see scenario.faults)
    [[obstacles]] kind = "box" | "cylinder" | "corridor", at, size, yaw, radius, height, points,
                  follow_reference, width, wall_height, wall_thickness, friction, label
                  (see scenario.obstacles; the plant builds them, the controller never sees them)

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
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.config import ConfigError, read_toml_file
from snake_hil.model.geometry import ChainGeometry
from snake_hil.model.modes import MIN_GROUNDED, enumerate_modes
from snake_hil.reference.paths import (
    DEFAULT_NODE_SPACING,
    points_node_count,
    serpenoid_node_count,
    serpenoid_range,
)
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

#: the scenario format version this code reads
SPEC_VERSION = 1

#: links a scenario's robot may have: the mode set grows as 2^(n-1) (32,647 modes at n = 16), and
#: 16 links is the largest robot this project targets
MIN_LINKS = 4
MAX_LINKS = 16
#: largest scenario file read (a scenario is a small text file; this bounds what a mistake can load)
MAX_FILE_BYTES = 16 * 2**20
#: longest scenario name: it names the run folder ``runs/<UTC stamp>-<name>``
MAX_NAME_LENGTH = 100
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")

# Size limits, checked before anything is built (measured on the 2-core test machine; see README).
#: control ticks of one run (log.csv rows): 2.8 h at 50 Hz; log.csv stays below ~0.7 GB at n = 16
MAX_TICKS = 500_000
#: rows of the reference look-up table: ~2.7 kB each at n = 16 while it is built (~370 MB, 7 s)
MAX_TABLE_ROWS = 100_000
#: nodes of the tabulated path (0.5 mm apart: 250 m of path): ~0.35 kB each while built (~200 MB)
MAX_PATH_NODES = 500_000
#: PyBullet steps of one plant run (50,000 s at the default 200 Hz)
MAX_PHYSICS_STEPS = 10_000_000
#: modes x prediction samples x links of one mode decision (Case 2): ~3 B each with the pruned
#: search (2.2 B measured at n = 14 and 16; ~60 MB at the limit), which also keeps one decision
#: near 1 s on 2 cores (n = 16 at the default prediction_dt: 5.7e6, ~0.3 s)
MAX_PREDICTION_LINK_SAMPLES = 20_000_000
_BYTES_PER_PREDICTION_LINK_SAMPLE = 3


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

    def with_duration(self, duration: float, origin: str = "--duration") -> Scenario:
        """This scenario with ``[run] duration`` replaced, validated again (sizes included).

        ``origin`` names where the value came from in the error message (the CLI's ``--duration``).
        Raises :class:`ScenarioError` for a non-finite, non-positive or too long duration.
        """
        file = self.source or "<scenario>"
        term = f"[run] duration = {_shown(duration)} ({origin})"
        if (isinstance(duration, bool) or not isinstance(duration, (int, float)) or not math.isfinite(duration)
                or not duration > 0):
            raise ScenarioError(f"{file}: {term}: must be a finite number > 0")
        try:
            run = dataclasses.replace(self.run, duration=float(duration))
        except ConfigError as err:
            raise ScenarioError(f"{file}: {term}: {err.problem}") from None
        scenario = dataclasses.replace(self, run=run)
        _check_sizes(scenario, file, duration_term=term)
        return scenario


@dataclass(frozen=True)
class RunSizes:
    """What a run of a scenario will build, computed from its keys alone (nothing is built).

    Floats, because an absurd scenario can ask for more than any integer type should hold.
    """

    #: control ticks (rows of log.csv)
    ticks: float
    #: rows of the reference look-up table ((duration + switch_period) / table_dt, + 1)
    table_rows: float
    #: nodes of the tabulated path, and its length [m] (serpenoid: tabulated range; points: polyline)
    path_nodes: float
    path_length: float
    #: PyBullet steps of a plant run (ticks x steps per control period)
    physics_steps: float
    #: one mode decision (Case 2; 0 in Case 1): modes predicted, samples per mode (2 N + 1 for N
    #: RK4 steps over the switching period), and modes x samples x links (what its memory scales with)
    prediction_modes: int
    prediction_samples: float
    prediction_link_samples: float


def mode_count(n: int, lift_limit: bool = False) -> int:
    """Number of modes of an n-link robot (DESIGN.md), without listing them unless the lift limit applies."""
    if lift_limit:
        return len(enumerate_modes(n, lift_limit=True))
    return sum(math.comb(n - 1, j) for j in range(MIN_GROUNDED, n))


def _ceil(value: float) -> float:
    """ceil(value - 1e-9) as the builders compute it, staying a float for huge values."""
    return float(np.ceil(value - 1e-9))


def reference_end(scenario: Scenario) -> float:
    """The last time of the reference table: duration + switch period, up to a whole table step."""
    t_end = scenario.run.duration + scenario.controller.switch_period
    dt = scenario.reference.table_dt or scenario.run.control_period
    covered = dt * float(np.ceil(t_end / dt - 1e-9))  # a float: sizes are checked after this
    return covered if covered > t_end + 1e-9 else t_end


def run_sizes(scenario: Scenario) -> RunSizes:
    """The sizes a run of ``scenario`` needs, with the same formulas as the code that builds them."""
    run, ref, ctrl, geom = scenario.run, scenario.reference, scenario.controller, scenario.robot
    ticks = _ceil(run.duration * run.control_rate)
    t_end = run.duration + ctrl.switch_period
    table_dt = ref.table_dt or run.control_period
    table_rows = 0.0 if ref.online or ref.path == "live" else _ceil(t_end / table_dt) + 1.0
    if ref.path == "live":  # at most one node per live_spacing of the fastest head the targets allow
        path_length = ref.live_max_speed * run.duration
        path_nodes = _ceil(path_length / ref.live_spacing) + 2.0
    elif ref.path == "serpenoid":
        s_min, s_max = serpenoid_range(geom.n, geom.link_length, ref.speed * reference_end(scenario))
        path_nodes = serpenoid_node_count(s_min, s_max, DEFAULT_NODE_SPACING)
        path_length = s_max - s_min
    else:
        assert ref.points is not None
        points = np.asarray(ref.points, dtype=float)
        path_nodes = points_node_count(points, DEFAULT_NODE_SPACING)
        path_length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    physics_steps = ticks * max(1.0, _ceil(run.control_period / scenario.plant.time_step))
    if ctrl.case == 2:
        modes = mode_count(geom.n, ctrl.lift_limit)
        samples = 2.0 * max(1.0, float(np.round(ctrl.switch_period / ctrl.prediction_dt))) + 1.0
    else:
        modes, samples = 0, 0.0
    return RunSizes(ticks, table_rows, path_nodes, path_length, physics_steps, modes, samples,
                    modes * samples * geom.n)


def _count(value: float) -> str:
    """A count for a message: 102,000,001 or, beyond what is worth spelling out, 5e+301."""
    return f"{int(value):,}" if value < 1e15 else f"{value:.3g}"


def _check_sizes(scenario: Scenario, file: str, duration_term: str | None = None) -> None:
    """Reject a scenario whose run would be too big to build or to finish (see the MAX_* limits)."""
    run, ref, ctrl, geom = scenario.run, scenario.reference, scenario.controller, scenario.robot
    sizes = run_sizes(scenario)
    duration = duration_term or f"[run] duration = {run.duration!r}"
    rate = f"[run] control_rate = {run.control_rate!r}"
    period = f"[controller] switch_period = {ctrl.switch_period!r}"
    if sizes.ticks > MAX_TICKS:
        raise ScenarioError(
            f"{file}: {duration} with {rate}: the run would have {_count(sizes.ticks)} control ticks "
            f"(limit {MAX_TICKS:,}); shorten the run or lower the control rate"
        )
    if sizes.table_rows > MAX_TABLE_ROWS:
        if ref.table_dt is not None:
            step, advice = f"[reference] table_dt = {ref.table_dt!r}", "raise table_dt"
        else:
            step = f"{rate} (table_dt unset: one row per control period)"
            advice = "set [reference] table_dt (e.g. 0.02)"
        raise ScenarioError(
            f"{file}: {step} with {duration} and {period}: the reference table would have "
            f"{_count(sizes.table_rows)} rows (limit {MAX_TABLE_ROWS:,}); {advice} or shorten the run"
        )
    if sizes.path_nodes > MAX_PATH_NODES:
        spacing = (f"{DEFAULT_NODE_SPACING * 1e3:g} mm spacing (limit {MAX_PATH_NODES:,} nodes, "
                   f"{MAX_PATH_NODES * DEFAULT_NODE_SPACING:g} m)")
        if ref.path == "serpenoid":
            back = -serpenoid_range(geom.n, geom.link_length, 0.0)[0]
            raise ScenarioError(
                f"{file}: [reference] speed = {ref.speed!r} with {duration} and {period}: the serpenoid path "
                f"would be {sizes.path_length:,.1f} m long ({back:.3f} m behind the start for [robot] n = {geom.n}, "
                f"the head's travel and one link ahead), {_count(sizes.path_nodes)} nodes at {spacing}; "
                "lower the speed or shorten the run"
            )
        if ref.path == "live":
            raise ScenarioError(
                f"{file}: [reference] live_spacing = {ref.live_spacing!r} with live_max_speed = {ref.live_max_speed!r} "
                f"and {duration}: the live path could grow to {_count(sizes.path_nodes)} nodes (limit "
                f"{MAX_PATH_NODES:,}); raise live_spacing or shorten the run"
            )
        raise ScenarioError(
            f"{file}: [reference] points: the path would have {_count(sizes.path_nodes)} nodes "
            f"({sizes.path_length:,.1f} m of polyline at {spacing}); give a shorter path"
        )
    if sizes.physics_steps > MAX_PHYSICS_STEPS:
        raise ScenarioError(
            f"{file}: [plant] time_step = {scenario.plant.time_step!r} with {duration} and {rate}: the physics "
            f"would take {_count(sizes.physics_steps)} steps (limit {MAX_PHYSICS_STEPS:,}); raise time_step or "
            "shorten the run"
        )
    if sizes.prediction_link_samples > MAX_PREDICTION_LINK_SAMPLES:
        megabytes = sizes.prediction_link_samples * _BYTES_PER_PREDICTION_LINK_SAMPLE / 1e6
        raise ScenarioError(
            f"{file}: [robot] n = {geom.n} with [controller] case = 2, lift_limit = "
            f"{'true' if ctrl.lift_limit else 'false'}, prediction_dt = {ctrl.prediction_dt!r} and switch_period = "
            f"{ctrl.switch_period!r}: each mode decision would predict {sizes.prediction_modes:,} modes at "
            f"{_count(sizes.prediction_samples)} samples ({_count(sizes.prediction_link_samples)} link-samples, "
            f"about {megabytes:,.0f} MB; limit {MAX_PREDICTION_LINK_SAMPLES:,}); set lift_limit = true, "
            "raise prediction_dt, use fewer links or case = 1"
        )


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


def _key_of(f: dataclasses.Field[Any]) -> str:
    return str(f.metadata.get("key", f.name))


#: longest value repr quoted in a message; longer ones are cut (a message stays one readable line)
_SHOWN_LENGTH = 120


def _shown(value: Any) -> str:
    """repr(value) for a message, cut to ``_SHOWN_LENGTH`` characters and kept on one line."""
    text = repr(value)
    if len(text) > _SHOWN_LENGTH:
        text = text[: _SHOWN_LENGTH - 3] + "..."
    return text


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
    fields = {_key_of(f): f for f in dataclasses.fields(cls) if f.init}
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
    _check_sizes(scenario, file)


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file (raises :class:`ScenarioError`, one line)."""
    data = read_toml_file(path, "scenario file", MAX_FILE_BYTES, ScenarioError)
    return scenario_from_dict(data, str(path))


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
    for table, entries in (("faults", scenario.faults), ("obstacles", scenario.obstacles)):
        for entry in entries:
            lines += ["", f"[[{table}]]"]
            for f in dataclasses.fields(entry):
                value = getattr(entry, f.name)
                lines.append(f"# {f.name} = (unset)" if value is None else f"{f.name} = {_toml_value(value)}")
    for section in SECTIONS:
        obj = getattr(scenario, section)
        lines += ["", f"[{section}]"]
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            value = getattr(obj, f.name)
            key = _key_of(f)
            lines.append(f"# {key} = (unset)" if value is None else f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"
