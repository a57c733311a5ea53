"""The docs' references generated from the code, before Sphinx reads a page.

``builder-inited`` writes ``docs/_generated/*.md`` from what ``snake-hil check --keys``,
``--wiring-keys``, ``--models`` and ``--fault-kinds`` print (the same function,
:func:`snake_hil.cli.tools.reference_listing`, in Markdown) and the exit statuses; the reference
pages include them. So a key added to a section dataclass is on the site at the next build, and a
test compares the pages with the loader.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: the generated files, by name: what reference_listing gives for each
GENERATED = ("keys", "wiring-keys", "models", "fault-kinds", "exit-codes")


def write_generated(folder: Path) -> list[Path]:
    """Write every generated reference into ``folder`` (only files whose text changed, so Sphinx's
    incremental builds stay incremental); the paths."""
    from snake_hil.cli.tools import reference_listing

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name in GENERATED:
        path = folder / f"{name}.md"
        text = reference_listing(name, "markdown")
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
        written.append(path)
    return written


def cli_parser() -> Any:
    """``snake-hil``'s parser for sphinx-argparse, its epilogs as literal blocks: ``--help`` prints
    them preformatted (the sweep's examples), and as reStructuredText they would not parse."""
    import argparse
    import textwrap

    from snake_hil.cli import parser

    top = parser()

    def literal(node: argparse.ArgumentParser) -> None:
        if node.epilog:
            node.epilog = "::\n\n" + textwrap.indent(node.epilog, "   ")
        for action in node._actions:
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices.values():
                    literal(child)

    literal(top)
    return top


def _on_builder_inited(app: Any) -> None:
    write_generated(Path(app.srcdir) / "_generated")


def setup(app: Any) -> dict[str, Any]:
    app.connect("builder-inited", _on_builder_inited)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
