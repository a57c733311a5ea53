"""The docs' pages and their code blocks, as the tests run them (see docs/ and README.md).

A page's fenced blocks, in order: ``console`` (commands after ``$ ``, continuation lines ending in
``\\``), ``python`` (a whole script), ``toml`` (a scenario, a fragment of one, a wiring file or a
servo model), each plain or as a MyST ``{code-block}`` with options (``:caption: FILE`` writes the
block to FILE in the page's scratch folder before the commands after it run; ``:class:
needs-display``). Other fences (``text``, directives such as ``{toctree}``) are not code.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from markdown_it import MarkdownIt

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
#: the languages a test runs or loads
CODE = ("console", "python", "toml")


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # 1-based, of the fence
    language: str
    text: str
    options: dict[str, str] = field(default_factory=dict)

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"

    def commands(self) -> list[str]:
        """A console block's commands: ``$ `` lines, with their continuation lines joined."""
        commands: list[str] = []
        pending: str | None = None
        for raw in self.text.splitlines():
            line = raw.rstrip()
            if pending is not None:
                pending += " " + line.strip()
            elif line.startswith("$ "):
                pending = line[2:].strip()
            else:
                continue  # output
            if pending.endswith("\\"):
                pending = pending[:-1].rstrip()
                continue
            commands.append(pending)
            pending = None
        if pending is not None:
            raise ValueError(f"{self.where}: a command ends in a continuation")
        return commands


def pages() -> list[Path]:
    """Every page of the site (the generated references excluded) and the README."""
    found = sorted(p for p in DOCS.rglob("*.md") if not ({"_generated", "_build"} & set(p.parts)))
    return [ROOT / "README.md", *found]


_DIRECTIVE = re.compile(r"^\{code-block\}\s+(\w+)")


def blocks(page: Path) -> list[Block]:
    """The page's code blocks, in order."""
    out = []
    for token in MarkdownIt("commonmark").parse(page.read_text(encoding="utf-8")):
        if token.type != "fence" or token.map is None:
            continue
        info = token.info.strip()
        options: dict[str, str] = {}
        text = token.content
        directive = _DIRECTIVE.match(info)
        if directive:
            language = directive.group(1)
            lines = text.splitlines(keepends=True)
            while lines and lines[0].startswith(":"):
                name, _, value = lines.pop(0)[1:].partition(":")
                options[name.strip()] = value.strip()
            text = "".join(lines)
        else:
            language = info.split()[0] if info else ""
        if language in CODE:
            out.append(Block(page, token.map[0] + 1, language, text, options))
    return out
