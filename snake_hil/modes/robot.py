"""``robot``: the physical robot -- ``/dev/ttyUSB0`` (or any port) and a Motive host -- on the
wall clock. The same code as ``realtime``; the mode's name is what the run folder records."""

from __future__ import annotations

from snake_hil.modes.realtime import run_mode

#: the ``robot`` run mode (see :mod:`snake_hil.modes`)
run = run_mode("robot")
