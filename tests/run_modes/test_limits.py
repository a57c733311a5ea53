"""The joint limits apply in every mode, the same way: one actuation stage
(snake_hil.robot.actuation) limits every command before a plant or a bus sees it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from snake_hil.cli import main
from snake_hil.runs import read_log
from tests.paths import SCENARIOS

pytestmark = pytest.mark.slow  # physics runs and a real-time HIL run

#: far below what the controller asks for in the first seconds of paper case 2 (up to 0.15 rad/s)
SPEED_LIMIT = 0.04
#: encoder resolution of the MX-64 (2 pi / 4096) and of the emulated CiA 402 drives
QUANTUM = 2 * np.pi / 4096


def limited_scenario(tmp_path: Path) -> Path:
    text = (SCENARIOS / "paper_n6_case2.toml").read_text(encoding="utf-8")
    path = tmp_path / "limited.toml"
    path.write_text(text + f"\n[safety]\nmax_joint_speed = {SPEED_LIMIT}\n", encoding="utf-8")
    return path


@pytest.mark.parametrize("mode", ["kinematic", "direct", "lockstep", "realtime"])
def test_a_command_beyond_the_joint_speed_limit_is_limited_in_every_mode(tmp_path: Path, mode: str) -> None:
    scenario = limited_scenario(tmp_path)
    if "[safety]" in (SCENARIOS / "paper_n6_case2.toml").read_text(encoding="utf-8"):
        pytest.fail("the scenario has its own [safety] table: merge the override into it")
    out = tmp_path / "runs"
    if mode == "realtime":  # the plant in its own process, on the wall clock (snake-hil hil)
        argv = ["hil", str(scenario), "--duration", "4"]
    else:
        argv = ["run", str(scenario), "--mode", mode, "--duration", "4"]
    assert main([*argv, "--out", str(out), "--no-plots", "--no-recording"]) == 0
    folder = next(out.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["completed"], summary["stop_detail"]
    columns, data = read_log(folder)
    u = data[:, [columns.index(f"u_{i}") for i in range(1, 6)]]
    phi = data[:, [columns.index(f"phi_{i}") for i in range(1, 6)]]
    assert np.abs(u).max() > 2 * SPEED_LIMIT  # the controller asks for more than the limit
    # over any second, no joint moved further than the limit allows (two encoder steps for the
    # reading's resolution; the kinematic model integrates the limited rate exactly)
    ticks = round(1.0 * summary["control_rate_hz"])
    moved = np.abs(phi[ticks:] - phi[:-ticks]).max()
    tolerance = 1e-9 if mode == "kinematic" else 2 * QUANTUM
    # the plant process paces its physics to the wall clock: on a loaded machine it lags and then
    # catches up, so 50 of the controller's ticks can span up to ~0.1 s more of the plant's motion
    # (a fresh clone's first minutes: 0.0445 rad against 0.043; the controller asks for 0.15 rad/s)
    span = 1.1 if mode == "realtime" else 1.0
    assert moved <= SPEED_LIMIT * span + tolerance, f"{mode}: a joint moved {moved:.4f} rad in 1 s"
