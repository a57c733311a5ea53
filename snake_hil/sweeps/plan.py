"""What a sweep runs: the ``--set`` parameters, every scenario variant and one task per run.

Everything is validated here, before a sweep folder exists or a worker starts: the mode, the
seeds, the ``--set`` syntax and names, and every scenario variant -- the scenario file with the
parameter values of one combination and ``--duration`` written into its TOML data, validated by the
scenario loader (:func:`~snake_hil.scenario.scenario_from_dict`) and prepared once
(:func:`~snake_hil.run_setup.prepare`: paths the body does not fit are refused here). A run is a
variant and a seed; the worker rebuilds its scenario from the variant's data with ``[run] seed``
set, so a task carries plain data only.

``--set`` syntax: ``section.key=v1,v2,...`` -- the values are a comma-separated list of TOML
literals, read as the items of a TOML array: numbers (``2``, ``1.5e-3``), ``true`` / ``false``,
strings in double quotes (``"table1"``; plain words such as ``table1`` may go unquoted when every
value is one), arrays (``[0.9, 1.1]``). ``--set`` may repeat; the runs are the cartesian product of
its value lists.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from snake_hil import run_modes
from snake_hil.config import read_toml_file
from snake_hil.reference.paths import PlacementError
from snake_hil.run_setup import prepare
from snake_hil.scenario import MAX_FILE_BYTES, SECTIONS, Scenario, ScenarioError, scenario_from_dict
from snake_hil.sweeps import SweepError

#: most seeds and most runs of one sweep (a sweep is a few thousand runs; this bounds a typo)
MAX_SEEDS = 100_000
MAX_RUNS = 100_000
#: a value that may be given unquoted: a plain word (not a TOML keyword)
_BARE_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_.+-]*")
_TOML_WORDS = {"true", "false", "inf", "nan"}
#: keys a sweep sets itself
_RESERVED = {("run", "seed"): "the seeds come from --seeds (seed = 0..N-1)"}


def format_value(value: Any) -> str:
    """A parameter value as written in labels and sweep.csv: strings bare, the rest as JSON/TOML."""
    return value if isinstance(value, str) else json.dumps(value)


@dataclass(frozen=True)
class Parameter:
    """One ``--set``: a scenario key and the values it takes."""

    section: str
    key: str
    values: tuple[Any, ...]

    @property
    def name(self) -> str:
        return f"{self.section}.{self.key}"


def _section_keys(section: str) -> list[str]:
    cls = SECTIONS[section]
    return sorted(str(f.metadata.get("key", f.name)) for f in dataclasses.fields(cls) if f.init)


def parse_values(text: str, where: str) -> tuple[Any, ...]:
    """The values of one ``--set``: a comma-separated list of TOML literals (plain words unquoted)."""
    if "\n" in text or "\r" in text:
        raise SweepError(f"{where}: values must be on one line")
    try:
        parsed = tomllib.loads(f"v = [{text}]")
        problem = None if set(parsed) == {"v"} else "text after the values"
    except tomllib.TOMLDecodeError as err:
        problem = str(err)
    except RecursionError:
        raise SweepError(f"{where}: values nested too deep") from None
    if problem is None:
        values = list(parsed["v"])
    else:
        words = [item.strip() for item in text.split(",")]
        if not all(_BARE_WORD.fullmatch(w) and w not in _TOML_WORDS for w in words):
            raise SweepError(
                f"{where}: values must be a comma-separated list of TOML literals (numbers, true/false, "
                f'"strings", [arrays]): {problem}'
            )
        values = words
    if not values:
        raise SweepError(f"{where}: no values")
    for i, value in enumerate(values):
        if value in values[:i]:
            raise SweepError(f"{where}: the value {format_value(value)} is given twice")
    return tuple(values)


def parse_set(text: str) -> Parameter:
    """``section.key=v1,v2,...`` -> :class:`Parameter`; raises :class:`SweepError` naming it.

    The section and key must exist in the scenario schema; whether each value suits the key is
    checked when the variants are built (:func:`plan_sweep`)."""
    where = f"--set {text}" if len(text) <= 100 else f"--set {text[:97]}..."
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not values.strip():
        raise SweepError(f"{where}: expected section.key=v1,v2,... (e.g. controller.K=1.0,2.0)")
    section, dot, key = name.partition(".")
    if not dot or not section or not key or "." in key:
        raise SweepError(f"{where}: the name must be section.key (e.g. controller.K)")
    if section not in SECTIONS:
        raise SweepError(f"{where}: unknown section [{section}]; sections: {', '.join(SECTIONS)}")
    known = _section_keys(section)
    if key not in known:
        raise SweepError(f"{where}: unknown key [{section}] {key!r}; known keys: {', '.join(known)}")
    if (section, key) in _RESERVED:
        raise SweepError(f"{where}: {_RESERVED[section, key]}")
    return Parameter(section, key, parse_values(values, where))


@dataclass(frozen=True)
class Variant:
    """A scenario with the values of one parameter combination: one group of runs (one per seed)."""

    index: int
    #: the scenario file
    source: str
    name: str
    case: int
    n: int
    #: (section.key, value) of every --set, in the order given
    settings: tuple[tuple[str, Any], ...]
    #: the scenario as TOML data with the settings and --duration written in (not [run] seed)
    data: Mapping[str, Any]

    @property
    def parameters(self) -> dict[str, Any]:
        return dict(self.settings)

    @property
    def settings_label(self) -> str:
        return " ".join(f"{name}={format_value(value)}" for name, value in self.settings)

    @property
    def label(self) -> str:
        return f"{self.name} {self.settings_label}".strip()

    def run_data(self, seed: int) -> dict[str, Any]:
        """The scenario data of this variant's run with ``seed``."""
        data = copy.deepcopy(dict(self.data))
        data.setdefault("run", {})["seed"] = seed
        return data


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: a variant and a seed."""

    index: int
    variant: Variant
    seed: int

    @property
    def folder_name(self) -> str:
        """The folder under ``runs/`` that receives this run's folder."""
        group = f"-g{self.variant.index}" if self.variant.settings else ""
        return f"{self.index:04d}-{self.variant.name}{group}-seed{self.seed}"


@dataclass(frozen=True)
class SweepPlan:
    """Every run of a sweep, validated."""

    mode: str
    seeds: int
    duration: float | None
    parameters: tuple[Parameter, ...]
    variants: tuple[Variant, ...]
    scenarios: tuple[str, ...]

    @property
    def runs(self) -> list[RunSpec]:
        """Variant by variant, seed 0..N-1 within each."""
        specs = itertools.product(self.variants, range(self.seeds))
        return [RunSpec(i, variant, seed) for i, (variant, seed) in enumerate(specs)]

    def as_dict(self) -> dict[str, Any]:
        return {
            "scenarios": list(self.scenarios),
            "mode": self.mode,
            "seeds": self.seeds,
            "duration_s": self.duration,
            "parameters": {p.name: list(p.values) for p in self.parameters},
            "runs": len(self.variants) * self.seeds,
        }


def _check_mode(name: str) -> run_modes.RunMode:
    try:
        mode = run_modes.get(name)
    except KeyError as err:
        raise SweepError(f"--mode {name}: {err.args[0]}") from None
    if mode.on_the_wire or mode.plant_process:
        local = ", ".join(m.name for m in run_modes.modes().values() if not m.on_the_wire and not m.plant_process)
        what = "runs against a robot on the wire" if mode.on_the_wire else "starts a plant process of its own"
        raise SweepError(f"--mode {name}: {what}; a sweep runs {local}")
    return mode


def _with_settings(data: dict[str, Any], settings: Sequence[tuple[Parameter, Any]]) -> dict[str, Any]:
    data = copy.deepcopy(data)
    for parameter, value in settings:
        table = data.setdefault(parameter.section, {})
        if isinstance(table, dict):  # not a table: the loader names the file's mistake
            table[parameter.key] = copy.deepcopy(value)
    return data


def _load(path: Path) -> tuple[dict[str, Any], Scenario]:
    data = read_toml_file(path, "scenario file", MAX_FILE_BYTES, ScenarioError)
    return data, scenario_from_dict(data, str(path))


def plan_sweep(scenarios: Sequence[str | Path], seeds: int, mode: str, duration: float | None = None,
               sets: Sequence[str] = ()) -> SweepPlan:
    """Validate a sweep and build every variant (the loader and ``prepare`` on each, once).

    Raises :class:`SweepError`, :class:`~snake_hil.scenario.ScenarioError` or
    :class:`~snake_hil.reference.paths.PlacementError` with one line naming the file, the key,
    the value and the ``--set`` it came from."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or not 1 <= seeds <= MAX_SEEDS:
        raise SweepError(f"--seeds {seeds}: must be an integer 1..{MAX_SEEDS:,}")
    run_mode = _check_mode(mode)
    parameters = tuple(parse_set(text) for text in sets)
    names = [p.name for p in parameters]
    for i, name in enumerate(names):
        if name in names[:i]:
            raise SweepError(f"--set {name} is given twice (give every value in one --set)")
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise SweepError(f"--duration {duration}: must be a finite number of seconds > 0")
        if "run.duration" in names:
            raise SweepError("--duration and --set run.duration: give one of them")
    if not scenarios:
        raise SweepError("no scenario given")
    bases: list[tuple[Path, dict[str, Any], Scenario]] = []
    for path in map(Path, scenarios):
        data, scenario = _load(path)
        for other_path, _, other in bases:
            if other.name == scenario.name:
                raise SweepError(f"{path}: scenario name {scenario.name!r} is also the name of {other_path} "
                                 "(names label the sweep's groups; give each scenario once)")
        bases.append((path, data, scenario))
    combinations = list(itertools.product(*(p.values for p in parameters)))
    total = len(bases) * len(combinations) * seeds
    if total > MAX_RUNS:
        raise SweepError(f"{len(bases)} scenario(s) x {len(combinations)} combination(s) x {seeds} seed(s) = "
                         f"{total:,} runs (limit {MAX_RUNS:,})")
    variants: list[Variant] = []
    for path, base, _ in bases:
        for combination in combinations:
            settings = list(zip(parameters, combination, strict=True))
            given = " ".join(f"--set {p.name}={format_value(v)}" for p, v in settings)
            variants.append(_variant(len(variants), path, base, settings, given, duration, run_mode))
    return SweepPlan(mode, seeds, duration, parameters, tuple(variants), tuple(str(p) for p, _, _ in bases))


def _variant(index: int, path: Path, base: dict[str, Any], settings: list[tuple[Parameter, Any]], given: str,
             duration: float | None, run_mode: run_modes.RunMode) -> Variant:
    data = _with_settings(base, settings)
    origin = f" ({given})" if given else ""
    try:
        scenario = scenario_from_dict(data, str(path))
        if duration is not None:
            scenario = scenario.with_duration(duration)
            data.setdefault("run", {})["duration"] = float(duration)
    except ScenarioError as err:
        raise ScenarioError(f"{err}{origin}") from None
    if scenario.reference.path == "live":  # the runs would also fight over one live port
        raise SweepError(f"{path}: [reference] path = \"live\"{origin}: a sweep compares runs on a path known "
                         "before they start; live targets are one operator's run (use snake-hil run, hil or drive)")
    if run_mode.physics and scenario.plant.gui:
        raise ScenarioError(f"{path}: [plant] gui = true{origin}: a sweep's workers draw no window; "
                            "set gui = false")
    try:
        prepare(scenario)
    except PlacementError as err:
        raise PlacementError(f"{err}{origin}") from None
    return Variant(index, str(path), scenario.name, scenario.controller.case, scenario.robot.n,
                   tuple((p.name, v) for p, v in settings), data)


__all__ = ["MAX_RUNS", "MAX_SEEDS", "Parameter", "RunSpec", "SweepPlan", "Variant", "format_value", "parse_set",
           "parse_values", "plan_sweep"]
