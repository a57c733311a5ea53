"""Emulated chains as ports by URL, for :func:`snake_hil.ports.open_port`.

:data:`snake_hil.ports.SCHEME_HANDLERS` names the two factories here, imported when a URL of
theirs is opened (the controller side never imports this module on its own)::

    emulated:<wiring.toml>     a new emulated chain of ideal servos in this process, on its own
                               virtual clock (protocol work without a pty or physics)
    inproc:<name>              a live in-process chain that a run mode made (lockstep): see
                               :func:`in_process_url`; each such URL is opened once
"""

from __future__ import annotations

import itertools
from collections.abc import Callable

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import ChainEmulator
from snake_hil.emulator.dynamixel.link import InProcessPort
from snake_hil.ports import PortError
from snake_hil.wire.wiring import WiringError, load_wiring

_LIVE: dict[str, Callable[[], InProcessPort]] = {}
_NAMES = itertools.count(1)


def in_process_url(chain: ChainEmulator, clock: VirtualClock, baudrate: int, name: str = "chain",
                   latency_timer: float = 0.0, on_write: Callable[[float], None] | None = None) -> str:
    """A URL (``inproc:<name>-<k>``) that opens an in-process port on ``chain`` and ``clock``
    (``latency_timer``, ``on_write``: see :class:`~snake_hil.emulator.dynamixel.link.InProcessPort`)."""
    key = f"{name}-{next(_NAMES)}"
    _LIVE[key] = lambda: InProcessPort(chain, clock, baudrate=baudrate, latency_timer=latency_timer,
                                       on_write=on_write)
    return f"inproc:{key}"


def in_process_port(rest: str, baud: int) -> InProcessPort:
    """The port of ``inproc:<rest>`` (opened once)."""
    factory = _LIVE.pop(rest, None)
    if factory is None:
        raise PortError(f"port inproc:{rest}: no such in-process chain (each in-process URL is opened once)")
    return factory()


def emulated_port(rest: str, baud: int) -> InProcessPort:
    """The port of ``emulated:<wiring.toml>``: a new chain of ideal servos on its own virtual clock."""
    try:
        bus = EmulatedBus(load_wiring(rest))
    except WiringError as err:
        raise PortError(f"port emulated:{rest}: {err}") from None
    return InProcessPort(bus.chain, VirtualClock(), baudrate=baud)

