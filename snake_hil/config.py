"""Validation helpers shared by every configuration dataclass.

A dataclass checks its own fields in ``__post_init__`` and raises :class:`ConfigError` naming the
field, the value and the problem; file loaders catch it and add the file and section, so a user
sees e.g. ``scenarios/x.toml: [controller] K = -1.0: must be > 0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class ConfigError(ValueError):
    """A configuration value is invalid; carries the field name and value for loaders."""

    def __init__(self, field: str, value: Any, problem: str) -> None:
        super().__init__(f"{field} = {value!r}: {problem}")
        self.field = field
        self.value = value
        self.problem = problem


def require_positive(obj: object, *names: str) -> None:
    """Raise ConfigError for the first named attribute that is not a number > 0."""
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(name, value, "must be a number > 0")


def require_choice(obj: object, name: str, choices: Sequence[Any]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise ConfigError(name, value, f"must be one of {list(choices)}")
