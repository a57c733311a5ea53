"""Contact modes: which wheeled links touch the ground (paper eq. (2), numbering of DESIGN.md).

A mode is a set of grounded links among 2..n (link 1, the head, never has wheels) with at least
three members, so that A_sigma can have full column rank. The count is
``N_m = sum_{j=3}^{n-1} C(n-1, j)``: 16 modes for n = 6, 99 for n = 8.

Numbering: mode 1 has every wheeled link grounded; then the modes follow by decreasing number of
grounded links, and within one size in lexicographic order of their sorted grounded link
numbers. For n = 6: mode 2 = {2,3,4,5}, mode 6 = {3,4,5,6}, mode 7 = {2,3,4}, mode 16 = {4,5,6}.

Lift limit (the paper's n = 8 case, 67 modes): a pitch joint can only hold up so much of the
body, so every mode with three or more consecutive wheel-less links is excluded, the head
counted as wheel-less. The remaining modes keep their numbers from the full enumeration, so a
mode number names the same grounded set whether or not the limit is applied.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from itertools import combinations

import numpy as np
from numpy.typing import NDArray

#: minimum number of grounded links of a mode (paper: n - m_sigma >= 3)
MIN_GROUNDED = 3
#: lift limit: this many consecutive wheel-less links (head included) are not allowed
LIFT_LIMIT_RUN = 3


@dataclass(frozen=True)
class Mode:
    """One contact mode: its number and its grounded links (1-based, sorted)."""

    number: int
    grounded: tuple[int, ...]

    def lifted(self, n: int) -> tuple[int, ...]:
        """Wheeled links (2..n) that are lifted in this mode."""
        return tuple(i for i in range(2, n + 1) if i not in self.grounded)


def longest_wheelless_run(n: int, grounded: tuple[int, ...]) -> int:
    """Longest run of consecutive wheel-less links 1..n, the head (always wheel-less) counted."""
    longest = run = 0
    for link in range(1, n + 1):
        run = 0 if link in grounded else run + 1
        longest = max(longest, run)
    return longest


def enumerate_modes(n: int, lift_limit: bool = False) -> list[Mode]:
    """All modes of an n-link snake in DESIGN.md order, optionally with the lift limit."""
    if n < 4:
        raise ValueError(f"modes need n >= 4 links, got {n}")
    wheeled = list(range(2, n + 1))
    modes: list[Mode] = []
    number = 0
    for size in range(len(wheeled), MIN_GROUNDED - 1, -1):
        for grounded in combinations(wheeled, size):
            number += 1
            if lift_limit and longest_wheelless_run(n, grounded) >= LIFT_LIMIT_RUN:
                continue
            modes.append(Mode(number, grounded))
    return modes


@dataclass(frozen=True)
class ModeSet:
    """The modes a controller may choose from, with their grounded masks for batched math."""

    n: int
    modes: tuple[Mode, ...]

    @classmethod
    def for_robot(cls, n: int, lift_limit: bool = False) -> ModeSet:
        return cls(n, tuple(enumerate_modes(n, lift_limit)))

    def __len__(self) -> int:
        return len(self.modes)

    @cached_property
    def numbers(self) -> NDArray[np.int64]:
        return np.array([m.number for m in self.modes], dtype=np.int64)

    @cached_property
    def masks(self) -> NDArray[np.float64]:
        """(modes, n - 1) array: 1.0 where wheeled link r + 2 is grounded."""
        out = np.zeros((len(self.modes), self.n - 1))
        for row, mode in enumerate(self.modes):
            out[row, [g - 2 for g in mode.grounded]] = 1.0
        return out

    @cached_property
    def _numbers_by_grounded(self) -> dict[tuple[int, ...], int]:
        return {mode.grounded: mode.number for mode in self.modes}

    def number_of(self, grounded: tuple[int, ...]) -> int:
        """The number of the mode that grounds exactly ``grounded`` (sorted); KeyError if none here."""
        try:
            return self._numbers_by_grounded[grounded]
        except KeyError:
            raise KeyError(f"no mode grounds {grounded} in this mode set (n={self.n})") from None

    @cached_property
    def _rows_by_number(self) -> dict[int, int]:
        return {mode.number: row for row, mode in enumerate(self.modes)}

    def by_number(self, number: int) -> Mode:
        return self.modes[self.index_of(number)]

    def index_of(self, number: int) -> int:
        try:
            return self._rows_by_number[number]
        except (KeyError, TypeError):
            raise KeyError(f"mode {number} is not in this mode set (n={self.n}, {len(self)} modes)") from None


def grounded_mask(n: int, grounded: tuple[int, ...]) -> NDArray[np.float64]:
    """Mask over wheeled links 2..n (shape (n - 1,)) for a grounded set."""
    mask = np.zeros(n - 1)
    mask[[g - 2 for g in grounded]] = 1.0
    return mask
