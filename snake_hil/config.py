"""Validation helpers shared by every configuration dataclass.

A dataclass checks its own fields in ``__post_init__`` and raises :class:`ConfigError` naming the
field, the value and the problem; file loaders catch it and add the file and section, so a user
sees e.g. ``scenarios/x.toml: [controller] K = -1.0: must be > 0``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from pathlib import Path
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


def require_at_most(obj: object, limit: float, unit: str, *names: str) -> None:
    """Raise ConfigError for the first named attribute above ``limit`` (a plausibility bound)."""
    for name in names:
        value = getattr(obj, name)
        if value is not None and value > limit:
            raise ConfigError(name, value, f"must be <= {limit} {unit}".rstrip())


def require_within(obj: object, low: float, high: float, shown: str, *names: str) -> None:
    """Raise ConfigError for the first named attribute (unless None) outside [low, high]; ``shown``
    is how the range reads in the message, e.g. ``"[-pi, pi]"`` or ``"[-1000, 1000] m"``."""
    for name in names:
        value = getattr(obj, name)
        if value is not None and not low <= value <= high:
            raise ConfigError(name, value, f"must be in {shown}")


def require_choice(obj: object, name: str, choices: Sequence[Any]) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise ConfigError(name, value, f"must be one of {list(choices)}")


def decode_problem(raw: bytes, err: UnicodeDecodeError) -> str:
    """Where a file stops being UTF-8, for a one-line message: byte value, line and column (1-based)."""
    line = raw.count(b"\n", 0, err.start) + 1
    column = err.start - (raw.rfind(b"\n", 0, err.start) + 1) + 1
    return f"byte 0x{raw[err.start]:02x} at line {line}, column {column}: {err.reason}"


def read_toml_file(path: str | Path, what: str, max_bytes: int, error: type[Exception]) -> dict[str, Any]:
    """A TOML file of at most ``max_bytes``, UTF-8; anything else raises ``error`` with one line
    naming the file (``what`` says what it should have been, e.g. "scenario file")."""
    path = Path(path)
    try:
        with path.open("rb") as handle:
            raw = handle.read(max_bytes + 1)
    except OSError as err:
        raise error(f"{path}: cannot read {what} ({err.strerror or err})") from None
    if len(raw) > max_bytes:
        raise error(f"{path}: larger than {max_bytes // 2**20} MiB: not a {what}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise error(f"{path}: not UTF-8 text ({decode_problem(raw, err)})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: not valid TOML: {err}") from None
    except RecursionError:  # tomllib recurses per nested array or inline table
        raise error(f"{path}: not valid TOML: arrays or tables nested too deep") from None
