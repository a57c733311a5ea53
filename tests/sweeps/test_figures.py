"""Group labels of the sweep figures: wrapped to the tick width without losing a character."""

from __future__ import annotations

import pytest

from snake_hil.sweeps.figures import _wrapped


@pytest.mark.parametrize("label", [
    "paper_n6_case1",
    "paper_n8_case2 controller.c_s=0.1 pitch.pattern=geometric",
    'physical_n8_case2 controller.physical_conditions=["load", "friction", "lift", "lifted_slip"]',
    "x " + "a" * 50,
])
def test_labels_wrap_within_the_width_and_keep_every_character(label: str) -> None:
    wrapped = _wrapped(label, width=22)
    assert all(len(line) <= 22 for line in wrapped.split("\n"))
    assert wrapped.replace("\n", "").replace(" ", "") == label.replace(" ", "")
    # words that fit stay whole
    for word in label.split():
        if len(word) <= 22:
            assert any(word in line.split(" ") for line in wrapped.split("\n")), word
