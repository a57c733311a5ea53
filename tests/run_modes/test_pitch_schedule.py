"""``[pitch] refresh_period`` means the same in every run mode (it was ignored on the wire)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from snake_hil.run_modes.direct import run_direct
from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.scenario import load_scenario
from snake_hil.wire.wiring import default_wiring
from tests.paths import SCENARIOS


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
@pytest.mark.parametrize("mode", ["lockstep", "direct"])
def test_geometric_set_points_are_refreshed_at_the_refresh_period(tmp_path: Path, mode: str,
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    from snake_hil.control import pitch

    calls: list[int] = []
    original = pitch.geometric_setpoints

    def counted(*args: object, **kwargs: object) -> object:
        calls.append(1)
        return original(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(pitch, "geometric_setpoints", counted)
    base = load_scenario(SCENARIOS / "paper_n6_case1.toml").with_duration(2.0)  # one mode: no switches
    scenario = dataclasses.replace(base, pitch=dataclasses.replace(base.pitch, pattern="geometric",
                                                                   refresh_period=0.5))
    if mode == "lockstep":
        summary = run_lockstep(scenario, tmp_path, default_wiring(6)).summary
    else:
        summary = run_direct(scenario, tmp_path).summary
    assert summary["completed"]
    # at t = 0, 0.5, 1.0, 1.5 s (and once to place the robot) -- lockstep, realtime and robot runs used to
    # recompute them every tick: 100 times in 2 s
    assert summary["pitch_setpoint_updates"] == 4
    assert len(calls) == 4 + 1
