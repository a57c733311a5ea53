"""Mode enumeration, numbering and the lift limit against brute force."""

from itertools import product
from math import comb

import pytest

from snake_hil.model.modes import ModeSet, enumerate_modes


@pytest.mark.parametrize("n", range(4, 13))
def test_count_is_paper_eq_2(n: int) -> None:
    assert len(enumerate_modes(n)) == sum(comb(n - 1, j) for j in range(3, n))


def test_paper_counts() -> None:
    assert len(enumerate_modes(6)) == 16
    assert len(enumerate_modes(8)) == 99
    assert len(enumerate_modes(8, lift_limit=True)) == 67


def test_numbering_of_design_md() -> None:
    modes = enumerate_modes(6)
    assert [m.number for m in modes] == list(range(1, 17))
    assert modes[0].grounded == (2, 3, 4, 5, 6)
    assert [m.grounded for m in modes[1:6]] == [(2, 3, 4, 5), (2, 3, 4, 6), (2, 3, 5, 6), (2, 4, 5, 6), (3, 4, 5, 6)]
    assert modes[6].grounded == (2, 3, 4)
    assert modes[15].grounded == (4, 5, 6)  # the paper's mode 16: only the rear three links grounded
    sizes = [len(m.grounded) for m in modes]
    assert sizes == sorted(sizes, reverse=True)


@pytest.mark.parametrize("n", [5, 6, 8, 10])
def test_lift_limit_matches_brute_force(n: int) -> None:
    expected = set()
    for bits in product((0, 1), repeat=n - 1):  # 1 = grounded, links 2..n
        if sum(bits) < 3:
            continue
        wheels = "0" + "".join(map(str, bits))  # the head is wheel-less
        if "000" in wheels:
            continue
        expected.add(tuple(i + 2 for i, b in enumerate(bits) if b))
    limited = enumerate_modes(n, lift_limit=True)
    assert {m.grounded for m in limited} == expected
    full = {m.grounded: m.number for m in enumerate_modes(n)}
    assert all(full[m.grounded] == m.number for m in limited)  # numbers are kept


def test_mode_set_masks_and_lookup() -> None:
    modes = ModeSet.for_robot(6)
    assert modes.masks.shape == (16, 5)
    assert modes.masks[0].tolist() == [1, 1, 1, 1, 1]
    assert modes.masks[15].tolist() == [0, 0, 1, 1, 1]
    assert modes.by_number(16).grounded == (4, 5, 6)
    assert modes.by_number(16).lifted(6) == (2, 3)
    with pytest.raises(KeyError):
        modes.by_number(17)
