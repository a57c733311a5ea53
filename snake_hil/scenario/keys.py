"""Every key a scenario file may hold, with type, default, unit and meaning: the reference that
``snake-hil check --keys`` prints and the docs site's scenario-key page shows.

The rows come from the section dataclasses (:mod:`snake_hil.scenario.sections` and the others the
loader reads, :data:`~snake_hil.scenario.loading.SECTIONS`) and their ``#:`` comments
(:mod:`snake_hil.config`), so the reference is the loader's own list; the three top-level keys
are the loader's too, written out here.
"""

from __future__ import annotations

from snake_hil.config import KeyDoc, dataclass_keys
from snake_hil.scenario import MAX_LINKS, MIN_LINKS, SPEC_VERSION
from snake_hil.scenario.faults import FaultSpec
from snake_hil.scenario.loading import MAX_NAME_LENGTH, SECTIONS, key_of
from snake_hil.scenario.obstacles import ObstacleSpec

#: the scenario's own keys, above its sections (scenario_from_dict reads them)
TOP_LEVEL_KEYS = (
    KeyDoc("", "spec", "integer", "", "", f"the scenario format version; this version reads spec = {SPEC_VERSION}",
           required=True),
    KeyDoc("", "name", "string", "the file's name", "",
           f"names the run folder (runs/<UTC time>-<name>): 1..{MAX_NAME_LENGTH} characters of letters, digits, "
           "'_', '.' and '-', not starting with '.' or '-'"),
    KeyDoc("", "description", "string", '""', "", "free text, kept in the run folder's scenario.toml"),
)

#: the arrays of tables ([[faults]], [[obstacles]]): as many entries as the scenario needs
ARRAYS = {"faults": FaultSpec, "obstacles": ObstacleSpec}


def scenario_keys() -> list[KeyDoc]:
    """Every key, table by table, in the loader's order: top level, the sections, the arrays."""
    rows = list(TOP_LEVEL_KEYS)
    for section, cls in SECTIONS.items():
        section_rows = dataclass_keys(cls, f"[{section}]", key_of=key_of)
        if section == "robot":  # the one required key of a section
            section_rows = [row if row.key != "n" else KeyDoc(
                row.table, row.key, row.type, "", row.unit,
                f"{row.meaning}; a scenario's robot has {MIN_LINKS}..{MAX_LINKS} links", required=True)
                for row in section_rows]
        rows += section_rows
    for array, cls in ARRAYS.items():
        rows += dataclass_keys(cls, f"[[{array}]]")
    return rows
