"""A scenario back to TOML: every key with its value, defaults included (the run folder's scenario.toml)."""

from __future__ import annotations

import dataclasses
from typing import Any

from snake_hil.scenario import Scenario
from snake_hil.scenario.loading import SECTIONS, _key_of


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
