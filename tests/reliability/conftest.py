"""Shared pieces of the fault and bad-input probe: emulated chains that remember what their servos
were told, a NatNet host holding the head at the scenario's start, CLI processes with deadlines."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
from snake_hil.emulator.natnet.sources import ScriptedPose
from snake_hil.run_setup import prepare
from snake_hil.runs import read_log
from snake_hil.scenario import load_scenario
from snake_hil.wire.wiring import BusWiring, default_wiring
from tests.paths import ROOT, SCENARIOS

SCENARIO = SCENARIOS / "paper_n6_case2.toml"


class RecordingServo(IdealServo):
    """An ideal servo that remembers every torque-enable it was given."""

    def __init__(self) -> None:
        super().__init__()
        self.torque_history: list[bool] = []

    def set_torque(self, enabled: bool) -> None:
        self.torque_history.append(enabled)
        super().set_torque(enabled)


def recording_bus(wiring: BusWiring) -> tuple[EmulatedBus, dict[int, RecordingServo]]:
    servos = {s.id: RecordingServo() for s in wiring.servos}
    backends = {s.joint: servos[s.id] for s in wiring.servos}
    return EmulatedBus(wiring, backends=backends), servos  # type: ignore[arg-type]


def wiring_toml(wiring: BusWiring) -> str:
    lines = ["spec = 1", 'port = "sim"', f"baud = {wiring.baud}", f"protocol = {wiring.protocol}"]
    for s in wiring.servos:
        lines += ["", "[[servo]]", f"id = {s.id}", f"model = {s.model}", f'joint = "{s.joint}"',
                  f"direction = {s.direction}", f"zero_offset = {s.zero_offset}"]
    return "\n".join(lines) + "\n"


@pytest.fixture
def chain_and_mocap() -> Iterator[Callable[..., tuple[EmulatedBus, dict[int, RecordingServo], NatNetServer]]]:
    """An emulated chain on a pty (ideal, recording servos) and a NatNet host at the start pose."""
    started: list[object] = []

    def start(protocol: int = 2) -> tuple[EmulatedBus, dict[int, RecordingServo], NatNetServer]:
        bus, servos = recording_bus(default_wiring(6, protocol=protocol))
        bus.start()
        started.append(bus)
        pose = ScriptedPose("static")
        pose.set_pose(prepare(load_scenario(SCENARIO).with_duration(1.0)).reference.sample(0.0).w_d)
        server = NatNetServer(MocapConfig(command_port=0, data_port=0), pose).start()
        started.append(server)
        return bus, servos, server

    yield start
    for item in reversed(started):
        item.stop()  # type: ignore[attr-defined]


def cli(*args: str, **popen: object) -> subprocess.Popen[str]:
    """``snake-hil ARGS`` as a new user runs it, in its own session (signals reach only it)."""
    return subprocess.Popen([sys.executable, "-m", "snake_hil.cli", *args], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                            **popen)  # type: ignore[call-overload]


def finish(process: subprocess.Popen[str], timeout: float) -> tuple[int, str, str]:
    """Wait for a process (killing its whole group if it overruns); (exit status, stdout, stderr)."""
    try:
        out, err = process.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        out, err = process.communicate()
        pytest.fail(f"process did not end within {timeout} s (a hang); stderr:\n{err[-2000:]}")
    return process.returncode, out, err


#: how long a wait may take before it is called a hang: a guard, not a measure (each wait ends
#: on what the run reports, or on the process's end)
HANG_GUARD_S = 180.0


def wait_until(predicate: Callable[[], bool], what: str, *, running: subprocess.Popen[str] | None = None,
               timeout: float = HANG_GUARD_S) -> None:
    """Until ``predicate()`` holds; fails at once (with its stderr) if ``running`` ends first."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if running is not None and running.poll() is not None:
            _, err = running.communicate()
            pytest.fail(f"the process ended (status {running.returncode}) before {what}; stderr:\n{err[-2000:]}")
        if time.monotonic() > deadline:
            pytest.fail(f"no sign of {what} after {timeout:.0f} s (a hang)")
        time.sleep(0.02)


def stop_all(*processes: subprocess.Popen[str] | None) -> str:
    """Kill what is still running (its whole session) and close every pipe: no process or fd leaks.
    Returns the last process's stderr (what it said before it ended)."""
    err = ""
    for process in processes:
        if process is None:
            continue
        # the whole session, even when its leader has ended: a child left in it holds the pipes open
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(process.pid, signal.SIGKILL)
        _, err = process.communicate()
    return err or ""


def rows_logged(out: Path) -> int:
    """Ticks the run under ``out`` has logged so far (what the run reports of its progress)."""
    folders = list(out.iterdir()) if out.exists() else []
    return len(read_log(folders[0])[1]) if folders and (folders[0] / "log.csv").exists() else 0


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie (exited, not yet reaped) counts as gone
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"
