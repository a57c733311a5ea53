"""Validation helpers shared by every configuration dataclass.

A dataclass checks its own fields in ``__post_init__`` and raises :class:`ConfigError` naming the
field, the value and the problem; file loaders catch it and add the file and section, so a user
sees e.g. ``scenarios/x.toml: [controller] K = -1.0: must be > 0``.

The keys a file may hold are documented where they are declared: each field's ``#:`` comment
above it (the form Sphinx's autodoc reads), its unit in brackets (``[m/s]``). :func:`dataclass_keys`
reads them into :class:`KeyDoc` rows -- key, type, default, unit, meaning -- so the scenario and
wiring references, ``snake-hil check --keys`` and the docs site print one source, and a test finds
a field added without its comment. Reading the comments needs the package's sources (an installed
wheel has them).
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re
import textwrap
import tomllib
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass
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


# --- the keys of a file, as its reference documents them -----------------------------------------

#: the units a ``[unit]`` in a key's comment may name (anything else in brackets is prose: a range
#: such as [-pi, pi], a table name such as [run])
UNITS = frozenset({
    "m", "s", "rad", "kg", "N", "Hz", "m/s", "rad/s", "1/s", "1/m", "N/m", "N s/m", "N m", "bit/s", "bps",
    "counts", "counts/rev", "deg", "ms", "%", "m/s^2", "1/s^2",
})
_UNIT = re.compile(r"\[([^\[\],]+)\]")


@dataclass(frozen=True)
class KeyDoc:
    """One key of a configuration file: where it goes, its type, default, unit and meaning."""

    #: the table it belongs to: "" (top level), "[reference]", "[[faults]]", "[[servo]]", ...
    table: str
    key: str
    #: "number", "integer", "true/false", "string", "list of numbers", ... ("..., optional": may be unset)
    type: str
    #: as TOML writes it; "unset" for an optional key with no default, "" for a required one
    default: str
    #: from the comment's [unit], "" for none
    unit: str
    meaning: str
    required: bool = False

    @property
    def name(self) -> str:
        """``[table] key`` as messages and the reference write it."""
        return f"{self.table} {self.key}".strip()


def attribute_comments(cls: type) -> dict[str, str]:
    """Each field's ``#:`` comment (the lines right above it, joined), by field name; a field with
    none is missing (every field has its own comment: one shared by two fields documents the first)."""
    source = textwrap.dedent(inspect.getsource(cls))
    lines = source.splitlines()
    node = ast.parse(source).body[0]
    if not isinstance(node, ast.ClassDef):
        raise TypeError(f"{cls.__name__}: not a class statement")
    comments: dict[str, str] = {}
    for statement in node.body:
        if not (isinstance(statement, ast.AnnAssign) and isinstance(statement.target, ast.Name)):
            continue
        above: list[str] = []
        row = statement.lineno - 2  # 0-based index of the line above
        while row >= 0 and lines[row].strip().startswith("#:"):
            above.insert(0, lines[row].strip()[2:].strip())
            row -= 1
        if above:
            comments[statement.target.id] = " ".join(above)
    return comments


def unit_of(comment: str) -> str:
    """The first ``[unit]`` of a comment that names a unit of :data:`UNITS` ("" if none)."""
    for match in _UNIT.finditer(comment):
        if match.group(1).strip() in UNITS:
            return match.group(1).strip()
    return ""


def type_name(hint: Any) -> str:
    """A field's type hint as a reader of the file knows it (TOML's words)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(options) > 1:  # e.g. a number of seconds or "auto"
            return " or ".join(type_name(option) for option in options)
        return f"{type_name(options[0])}, optional"
    if origin is tuple:
        args = typing.get_args(hint)
        item = args[0]
        if typing.get_origin(item) is tuple:
            return "list of [x, y]"
        if len(args) == 2 and args[1] is not Ellipsis:
            return f"[min, max] ({type_name(item)}s)"
        return f"list of {type_name(item)}s"
    return {bool: "true/false", int: "integer", float: "number", str: "string"}.get(hint, str(hint))


def toml_value(value: Any, float_format: Callable[[float], str] = repr) -> str:
    """A value as TOML writes it: exactly, by default (a run folder's scenario.toml loads back to the
    same numbers); ``float_format`` for a reader's eyes (the references' 6 significant digits)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return repr(value)
    if isinstance(value, float):
        return float_format(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(toml_value(v, float_format) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def _shown_default(value: Any) -> str:
    """A default as the references show it: "unset" for None, floats to 6 significant digits."""
    return "unset" if value is None else toml_value(value, lambda v: f"{v:.6g}")


def dataclass_keys(cls: type, table: str, *, key_of: Callable[[dataclasses.Field[Any]], str] | None = None
                   ) -> list[KeyDoc]:
    """The rows of one configuration dataclass's fields (those set by the file: ``init`` fields)."""
    hints = typing.get_type_hints(cls)
    comments = attribute_comments(cls)
    rows = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        key = key_of(f) if key_of else f.name
        comment = comments.get(f.name, "")
        if f.default is not dataclasses.MISSING:
            default = _shown_default(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = _shown_default(f.default_factory())
        else:
            default = ""
        rows.append(KeyDoc(table, key, type_name(hints[f.name]), default, unit_of(comment), comment,
                           required=default == ""))
    return rows


def format_keys(rows: Sequence[KeyDoc], style: str = "text", heading: str = "##") -> str:
    """The rows as a plain-text listing (``snake-hil check --keys``) or Markdown tables, one per table
    under a ``heading`` of that level (the docs' reference pages)."""
    out: list[str] = []
    tables: dict[str, list[KeyDoc]] = {}
    for row in rows:
        tables.setdefault(row.table, []).append(row)
    for table, members in tables.items():
        title = table or "top level"
        if style == "markdown":
            out += [f"{heading} `{title}`" if table else f"{heading} Top level", "",
                    "| key | type | default | unit | meaning |", "|---|---|---|---|---|"]
            for row in members:
                default = "**required**" if row.required and not row.default else f"`{row.default}`"
                meaning = re.sub(r"``([^`]+)``", r"`\1`", row.meaning).replace("|", "\\|").replace("<", "\\<")
                out.append(f"| `{row.key}` | {row.type} | {default} | {row.unit} | {meaning} |")
            out.append("")
        else:
            out.append(title)
            for row in members:
                default = "required" if row.required and not row.default else f"default {row.default}"
                unit = f" [{row.unit}]" if row.unit else ""
                out.append(f"  {row.key} ({row.type}{unit}; {default})")
                meaning = re.sub(r"``([^`]+)``", r"\1", row.meaning)
                out.extend(f"      {line}" for line in textwrap.wrap(meaning, 92))
            out.append("")
    return "\n".join(out).rstrip() + "\n"
