"""Retries for the exchanges before torque: a slow machine or a robot just powered up misses one.

A real servo that was powered on a moment ago, or an emulated one whose process the machine has
not scheduled yet, may miss its first PING or the first sync read. Before torque is on nothing
moves, so such an exchange is tried again -- up to :attr:`StartupRetry.attempts` times within
:attr:`StartupRetry.within` seconds -- and every retry is counted (the run's summary shows
``startup_retries``). A servo that is really absent still fails, with the last try's reason.

Not for exchanges under torque: a missed read there is the safety policy's (hold, then stop).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

from snake_hil.clock import Clock, WallClock

log = logging.getLogger(__name__)

T = TypeVar("T")


class TransientMissError(Exception):
    """One try of an exchange got no usable answer; another try may."""


@dataclass
class StartupRetry:
    """Up to ``attempts`` tries of each start-up exchange, spread over ``within`` seconds."""

    attempts: int = 3
    within: float = 1.0
    clock: Clock = field(default_factory=WallClock)
    sleep: Callable[[float], None] = time.sleep
    #: retries so far, by what was retried (``ping``, ``read``, ``write``, ...)
    retries: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.attempts < 1 or self.within < 0:
            raise ValueError(f"StartupRetry: attempts >= 1 and within >= 0 (got {self.attempts}, {self.within})")

    @property
    def total(self) -> int:
        return sum(self.retries.values())

    def describe(self) -> str:
        """``3 tries within 1 s``, for the message of an exchange that missed every try."""
        return f"{self.attempts} tries within {self.within:g} s"

    def run(self, kind: str, what: str, attempt: Callable[[], T]) -> T:
        """``attempt()`` until it returns; it raises :class:`TransientMissError` for a miss worth
        another try (any other exception ends it at once). The last miss is raised again."""
        gap = self.within / (self.attempts - 1) if self.attempts > 1 else 0.0
        for tried in range(1, self.attempts + 1):
            started = self.clock.now()
            try:
                return attempt()
            except TransientMissError as miss:
                if tried == self.attempts:
                    raise
                self.retries[kind] = self.retries.get(kind, 0) + 1
                log.info("start-up: %s missed (%s); trying again (%d of %d)", what, miss, tried + 1, self.attempts)
                self.sleep(max(0.0, started + gap - self.clock.now()))
        raise AssertionError("unreachable")  # pragma: no cover
