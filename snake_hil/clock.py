"""Clocks passed to everything that needs time: the wall clock for real time, a virtual one otherwise."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds since an arbitrary origin."""
        ...


class WallClock:
    """Monotonic wall time."""

    def now(self) -> float:
        return time.monotonic()


class VirtualClock:
    """Time that moves only when told to (lockstep and in-process links)."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = start

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"time cannot go back (dt = {dt})")
        self._t += dt

    def advance_to(self, t: float) -> None:
        if t > self._t:
            self._t = t
