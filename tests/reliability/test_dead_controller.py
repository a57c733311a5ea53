"""Probe item 2: a controller killed with SIGKILL leaves every servo still, in both protocols."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from tests.reliability.conftest import SCENARIO, cli, rows_logged, stop_all, wait_until, wiring_toml

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)


@pytest.mark.parametrize("protocol", [1, 2])
def test_sigkill_of_the_controller_leaves_every_joint_still(chain_and_mocap, tmp_path: Path, protocol: int) -> None:
    bus, servos, server = chain_and_mocap(protocol=protocol)
    wiring = tmp_path / "chain.toml"
    wiring.write_text(wiring_toml(bus.wiring))
    process = cli("run", str(SCENARIO), "--bus", str(wiring), "--port", bus.port,
                  "--mocap", f"127.0.0.1:{server.command_port}", "--no-plots", "--out", str(tmp_path / "runs"))
    try:
        wait_until(lambda: all(s.torque_enabled for s in servos.values()), "torque on every servo", running=process)
        # two seconds of the run: the controller moves the joints (the head is held still: its error grows)
        wait_until(lambda: rows_logged(tmp_path / "runs") > 100, "two seconds of the run", running=process)
        moving = np.array([s.present_position for s in servos.values()])
        time.sleep(0.2)
        assert np.abs(np.array([s.present_position for s in servos.values()]) - moving).max() > 1e-3
        os.kill(process.pid, signal.SIGKILL)
        at_kill = np.array([s.present_position for s in servos.values()])
        time.sleep(1.5)
        after = np.array([s.present_position for s in servos.values()])
    finally:
        stop_all(process)
    # 1.0: at most the last step (one tick at the joint speed limit); today, pitch joints in wheel mode
    # kept turning (about 0.5 rad in 7.5 s). 2.0: the Bus Watchdog (0.1 s) stops them.
    bound = 3.0 * 0.02 if protocol == 1 else 3.0 * (0.1 + 0.04)
    drift = np.abs(after - at_kill)
    assert drift.max() <= bound + 2 * np.pi / 4096, f"joints moved after the controller died: {drift.round(4)}"
    time.sleep(0.5)
    still = np.array([s.present_position for s in servos.values()])
    np.testing.assert_allclose(still, after, atol=1e-9)  # and then hold still
