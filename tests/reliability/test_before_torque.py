"""Probe item 1: whatever can fail before the loop fails before torque, and the process never hangs."""

from __future__ import annotations

from pathlib import Path

import pytest

from snake_hil.ports import open_port
from tests.reliability.conftest import SCENARIO, cli, finish

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)


@pytest.mark.parametrize("where", ["under_a_file", "a_file"])
def test_an_unusable_out_folder_is_refused_before_torque_and_the_process_ends(
        chain_and_mocap, tmp_path: Path, where: str) -> None:
    bus, servos, server = chain_and_mocap()
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the run folder should go\n")
    out = blocker / "runs" if where == "under_a_file" else blocker
    process = cli("run", str(SCENARIO), "--port", bus.port, "--mocap", f"127.0.0.1:{server.command_port}",
                  "--duration", "5", "--no-plots", "--out", str(out))
    code, _, err = finish(process, timeout=60)  # today: torque on, then a hang in natnet's threads
    assert code == 2
    lines = err.strip().splitlines()
    assert lines[-1].startswith("snake-hil: error: cannot create the run folder under")
    assert "Traceback" not in err
    assert all(True not in servo.torque_history for servo in servos.values())  # torque was never enabled
    assert blocker.read_text() == "a file where the run folder should go\n"
    open_port(bus.port, 1_000_000).closePort()  # the port lock went with the process


def test_missing_figures_back_end_is_refused_before_torque(chain_and_mocap, tmp_path: Path) -> None:
    bus, servos, server = chain_and_mocap()
    blocked = tmp_path / "site"
    blocked.mkdir()
    (blocked / "matplotlib").mkdir()
    (blocked / "matplotlib" / "__init__.py").write_text("raise ImportError('matplotlib is broken here')\n")
    import os

    env = {**os.environ, "PYTHONPATH": str(blocked)}
    process = cli("run", str(SCENARIO), "--port", bus.port, "--mocap", f"127.0.0.1:{server.command_port}",
                  "--duration", "2", "--out", str(tmp_path / "runs"), env=env)
    code, _, err = finish(process, timeout=60)
    assert code == 2
    assert "cannot draw figures" in err
    assert "--no-plots" in err
    assert all(True not in servo.torque_history for servo in servos.values())
    assert not (tmp_path / "runs").exists()
