"""A scenario back to TOML: every key with its value, defaults included (the run folder's scenario.toml)."""

from __future__ import annotations

import dataclasses

from snake_hil.config import toml_value
from snake_hil.scenario import Scenario
from snake_hil.scenario.loading import SECTIONS, key_of


def scenario_to_toml(scenario: Scenario) -> str:
    """The scenario as resolved (every default written out); unset optional keys are comments."""
    lines = [
        f"# resolved from {scenario.source}" if scenario.source else "# resolved scenario",
        f"spec = {scenario.spec}",
        f"name = {toml_value(scenario.name)}",
        f"description = {toml_value(scenario.description)}",
    ]
    for table, entries in (("faults", scenario.faults), ("obstacles", scenario.obstacles)):
        for entry in entries:
            lines += ["", f"[[{table}]]"]
            for f in dataclasses.fields(entry):
                value = getattr(entry, f.name)
                lines.append(f"# {f.name} = (unset)" if value is None else f"{f.name} = {toml_value(value)}")
    for section in SECTIONS:
        obj = getattr(scenario, section)
        lines += ["", f"[{section}]"]
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            value = getattr(obj, f.name)
            key = key_of(f)
            lines.append(f"# {key} = (unset)" if value is None else f"{key} = {toml_value(value)}")
    return "\n".join(lines) + "\n"
