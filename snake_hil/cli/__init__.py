"""The ``snake-hil`` command: one module per command group, sharing :mod:`snake_hil.cli.common`.

- :mod:`snake_hil.cli.run`: ``run`` (any run mode), ``hil`` (plant process + controller), ``compare``
- :mod:`snake_hil.cli.drive`: ``drive`` (the head steered by the keyboard in the PyBullet GUI)
- :mod:`snake_hil.cli.sweep`: ``sweep``
- :mod:`snake_hil.cli.calibrate`: ``calibrate`` (the plant fitted to recorded runs)
- :mod:`snake_hil.cli.emulators`: ``bus serve``, ``mocap serve``, ``plant``
- :mod:`snake_hil.cli.tools`: ``scan``, ``check``, ``modes``, ``urdf``, ``layout``, ``plot``, ``trace``, ``replay``,
  ``replay-can``

Errors in the input (scenario keys, wiring, a busy port, a silent mocap host, paths that do not
fit the body) print one line naming the problem and exit with status 2 before anything moves.
Every way a run ends has its own exit status (:data:`~snake_hil.cli.common.EXIT_CODES`).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence

from snake_hil.cli import calibrate, drive, emulators, run, sweep, tools
from snake_hil.cli.common import (
    EXIT_CODES,
    EXIT_EPILOG,
    EXIT_NOT_STOPPED,
    EXIT_USAGE,
    CommandError,
    user_errors,
)

__all__ = ["EXIT_CODES", "EXIT_NOT_STOPPED", "EXIT_USAGE", "main"]

#: the command groups, in the order of ``snake-hil --help``
GROUPS = (run, drive, sweep, calibrate, emulators, tools)


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(
        prog="snake-hil",
        description="Hardware-in-the-loop testbed for the wheeled snake robot's path-tracking controller.",
        epilog=EXIT_EPILOG,
    )
    top.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = top.add_subparsers(dest="command", required=True)
    for group in GROUPS:
        group.register(sub)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.handler(args))
    except CommandError as err:
        print(f"snake-hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as interrupt:
        loop = sys.modules.get("snake_hil.loop")  # a SIGTERM is raised only where the loop is loaded
        if loop is not None and isinstance(interrupt, loop.Terminated):
            print("snake-hil: terminated", file=sys.stderr)
            return EXIT_CODES["terminated"]
        print("snake-hil: interrupted", file=sys.stderr)
        return EXIT_CODES["interrupted"]
    except BrokenPipeError:  # the reader of stdout went away (`snake-hil modes 16 | head`): stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # nor complain when Python flushes stdout at exit
        return 0
    except Exception as err:
        from snake_hil.wire.dynamixel import ModelFileError  # raised by loading the models: no import of them here

        if not isinstance(err, ModelFileError) and not isinstance(err, user_errors()):
            raise
        print(f"snake-hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
