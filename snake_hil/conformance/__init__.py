"""Conformance tools: replay a run's recorded bus traffic to a chain and report every answer that
differs from the recording -- the Dynamixel packets of ``run.mcap`` (:mod:`.dynamixel`, to any
port: an emulated chain or the robot) and the CAN frames of ``bus.asc``/``bus.blf``
(:mod:`.canopen`, to emulated CiA 402 drives). Both give a :class:`ConformanceReport`.

This is the top layer: a tool may compose the wire vocabulary, the ports and the emulators.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

from snake_hil.wire.dynamixel.describe import id_ranges

__all__ = ["ConformanceReport", "Finding", "id_ranges"]


@dataclass(frozen=True)
class Finding:
    """One answer that differs from the recording: when (the request's recorded time [s]), what
    kind of difference, which servo or node (None: unreadable bytes), and one line for people."""

    t: float
    kind: str
    servo: int | None
    text: str


class ConformanceReport(ABC):
    """What a replay sent, what it compared, and every difference from the recording; exit status
    0 when conformant, 1 when not (the ``replay`` and ``replay-can`` commands)."""

    #: notes about the replay itself (how time was kept, what was not compared)
    notes: list[str]

    @abstractmethod
    def findings(self) -> Sequence[Finding]:
        """Every difference, in the order of the recording."""

    @abstractmethod
    def lines(self, limit: int = 30) -> list[str]:
        """A short human report: what was replayed, the verdict, the first ``limit`` differences."""

    @property
    def conformant(self) -> bool:
        return not self.findings()

    @property
    def exit_status(self) -> int:
        return 0 if self.conformant else 1

    def counts(self) -> dict[str, int]:
        """Differences by kind."""
        out: dict[str, int] = {}
        for finding in self.findings():
            out[finding.kind] = out.get(finding.kind, 0) + 1
        return out
