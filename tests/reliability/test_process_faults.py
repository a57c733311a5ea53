"""Probe items 7-9: the plant process killed, `hil` killed or terminated, Ctrl-C to the process group."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
from pathlib import Path

import pytest

from snake_hil.runs import read_events, read_log
from tests.reliability.conftest import HANG_GUARD_S, SCENARIO, alive, cli, finish, rows_logged, stop_all, wait_until

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)


def first_line(process: subprocess.Popen[str], prefix: str, timeout: float = HANG_GUARD_S, within: int = 3) -> str:
    """The first of the process's first ``within`` lines of output that starts with ``prefix`` (the
    run's header line may come before it); readline returns at the output's end too."""
    assert process.stdout is not None
    seen = []
    for _ in range(within):
        ready, _, _ = select.select([process.stdout], [], [], timeout)
        line = process.stdout.readline() if ready else ""
        if line.startswith(prefix):
            return line
        seen.append(line)
        if not line:
            break
    err = stop_all(process)
    pytest.fail(f"expected a line starting {prefix!r}, got {seen!r}; stderr:\n{err[-2000:]}")


def finished_run(out: Path) -> tuple[dict, list[dict]]:
    (folder,) = list(out.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    events = read_events(folder)
    assert events[-1]["event"] == "run_end"
    assert len(read_log(folder)[1]) == summary["ticks"]  # every tick's row
    return summary, events


def test_a_killed_plant_process_is_a_bus_fault_and_the_run_ends_cleanly(tmp_path: Path) -> None:
    plant = cli("plant", "--scenario", str(SCENARIO), "--mocap-port", "0")
    controller = None
    try:
        line = first_line(plant, "plant ready")
        port = line.split("port ", 1)[1].split(" mocap ", 1)[0]
        mocap = line.split("mocap ", 1)[1].strip()
        controller = cli("run", str(SCENARIO), "--port", port, "--mocap", mocap, "--duration", "60", "--no-plots",
                         "--out", str(tmp_path))
        wait_until(lambda: rows_logged(tmp_path) > 100, "two seconds of the run", running=controller)
        os.killpg(plant.pid, signal.SIGKILL)
        code, _, err = finish(controller, timeout=HANG_GUARD_S)
    finally:
        stop_all(controller, plant)
    assert "Traceback" not in err  # today: termios.error (5, 'Input/output error'), printed twice
    summary, events = finished_run(tmp_path)
    assert summary["stop_reason"] == "safe_stop"
    assert any(e["event"] == "fault_detected" and e["fault"] == "port_lost" for e in events)
    # nothing could confirm the servos off: that is said, with its own exit status
    assert code == 5
    assert summary["servos_not_stopped"] == list(range(1, 11))
    assert "SAFE STOP INCOMPLETE" in err


@pytest.mark.parametrize("how", ["SIGTERM", "group SIGINT"])
def test_hil_stopped_by_a_signal_stops_the_robot_then_the_plant(tmp_path: Path, how: str) -> None:
    hil = cli("hil", str(SCENARIO), "--duration", "60", "--no-plots", "--out", str(tmp_path))
    try:
        plant_pid = int(first_line(hil, "plant process").split()[2].rstrip(":"))
        wait_until(lambda: rows_logged(tmp_path) > 100, "two seconds of the run", running=hil)
        if how == "SIGTERM":
            os.kill(hil.pid, signal.SIGTERM)  # today: hil died at once and orphaned the plant
        else:
            os.killpg(hil.pid, signal.SIGINT)  # what a terminal's Ctrl-C sends: today the plant died first
        code, _, err = finish(hil, timeout=HANG_GUARD_S)
    finally:
        stop_all(hil)
    assert "Traceback" not in err
    summary, _ = finished_run(tmp_path)
    assert (code, summary["stop_reason"]) == ((143, "terminated") if how == "SIGTERM" else (130, "interrupted"))
    assert summary["servos_not_stopped"] == []  # the plant outlived the safe stop
    assert sorted(summary["servos_stopped"]) == list(range(1, 11))
    wait_until(lambda: not alive(plant_pid), "the plant process to stop after the controller")


def test_a_plant_dies_with_a_killed_hil(tmp_path: Path) -> None:
    hil = cli("hil", str(SCENARIO), "--duration", "60", "--no-plots", "--out", str(tmp_path))
    plant_pid = None
    try:
        plant_pid = int(first_line(hil, "plant process").split()[2].rstrip(":"))
        wait_until(lambda: rows_logged(tmp_path) > 50, "the run to start", running=hil)
        os.kill(hil.pid, signal.SIGKILL)
        # today: PPID 1, kept running; once, deadlocked in its SIGTERM handler
        wait_until(lambda: not alive(plant_pid), "the orphaned plant to exit")
    finally:
        if plant_pid is not None and alive(plant_pid):
            os.kill(plant_pid, signal.SIGKILL)  # first: it holds hil's stderr open
        stop_all(hil)
