"""Every declared fault: the controller detects it, reacts by policy, and the log stays complete."""

import dataclasses
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import ScenarioError, load_scenario, scenario_from_dict
from snake_hil.scenario.faults import FaultSpec
from snake_hil.wire.wiring import default_wiring
from tests.paths import ROOT, SCENARIOS

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)

BASE = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(4.0)

# fault, extra fields, what the controller must detect, whether the policy ends the run
CASES = [
    ("bus_drop", {}, "bus_read", False),
    ("bus_truncate", {}, "bus_read", False),
    ("bus_corrupt", {}, "bus_read", False),
    ("bus_latency", {"value": 0.05}, "bus_read", False),
    ("bus_blackout", {}, "bus_read", False),
    ("servo_silent", {"servo": 3}, "bus_read", False),
    ("servo_overload", {"servo": 2, "duration": None}, "hardware_error", True),
    ("mocap_dropout", {}, "mocap_stale", False),
    ("mocap_freeze", {}, "mocap_stale", False),
    ("mocap_noise", {"value": 0.01}, "mocap_jump", False),
    ("mocap_latency", {"value": 0.2}, "mocap_stale", False),
    ("mocap_lost", {"duration": None}, "mocap_stale", True),
]


def run_with(fault: FaultSpec, tmp_path: Path):
    scenario = dataclasses.replace(BASE, faults=(fault,))
    return run_lockstep(scenario, tmp_path, default_wiring(scenario.robot.n))


@pytest.mark.parametrize(("kind", "extra", "detected", "stops"), CASES)
def test_fault_is_detected_handled_and_logged(tmp_path: Path, kind: str, extra: dict, detected: str,
                                              stops: bool) -> None:
    fields = {"kind": kind, "at": 1.5, "duration": 0.3, **extra}
    result = run_with(FaultSpec(**fields), tmp_path)
    events = read_events(result.run_dir)
    injected = next(e["t"] for e in events if e["event"] == "fault_injected")
    found = [e for e in events if e["event"] == "fault_detected" and e["fault"] == detected]
    assert found, f"{kind}: no {detected} detection in {[e['event'] for e in events]}"
    assert 0 <= found[0]["t"] - injected <= 0.15  # detected within a few ticks
    summary = result.summary
    if stops:
        assert summary["stop_reason"] == "safe_stop"
        assert any(e["event"] == "safe_stop" for e in events)
    else:
        assert summary["completed"]
        assert any(e["event"] == "fault_recovered" and e["fault"] == detected for e in events)
    _, data = read_log(result.run_dir)
    assert len(data) == summary["ticks"]  # nothing lost
    assert events[-1]["event"] == "run_end"


def test_a_fault_longer_than_the_bound_ends_in_a_safe_stop(tmp_path: Path) -> None:
    result = run_with(FaultSpec("bus_drop", at=1.0, duration=2.0), tmp_path)
    assert result.summary["stop_reason"] == "safe_stop"
    stop = next(e for e in read_events(result.run_dir) if e["event"] == "safe_stop")
    assert stop["fault"] == "bus_read"
    assert 1.5 <= stop["t"] <= 1.6  # 0.5 s after the fault began


def test_a_blackout_expires_the_watchdogs_and_the_controller_rearms_them(tmp_path: Path) -> None:
    result = run_with(FaultSpec("bus_blackout", at=1.5, duration=0.3), tmp_path)
    events = read_events(result.run_dir)
    expired = next(e for e in events if e["event"] == "fault_detected" and e["fault"] == "watchdog_expired")
    assert expired["servos"] == list(range(1, 11))  # every servo stopped by itself
    assert 1.8 <= expired["t"] <= 2.01  # found by the next poll after the link came back
    assert any(e["event"] == "fault_recovered" and e["fault"] == "watchdog_expired" for e in events)
    assert result.summary["completed"]
    columns, data = read_log(result.run_dir)
    t = data[:, columns.index("t")]
    phi = data[:, [columns.index(f"phi_{i}") for i in range(1, 6)]]
    after = (t > 2.1) & (t < 3.0)
    # re-armed: every joint moves again (not re-armed, they stay exactly still: expired servos refuse goals)
    assert np.ptp(phi[after], axis=0).min() > 0.005
    assert len(data) == result.summary["ticks"]


def test_random_faults_are_seeded(tmp_path: Path) -> None:
    fault = FaultSpec("bus_drop", at=0.5, duration=2.0, probability=0.05, seed=4)
    a = [e["t"] for e in read_events(run_with(fault, tmp_path / "a").run_dir) if e["event"] == "fault_detected"]
    b = [e["t"] for e in read_events(run_with(fault, tmp_path / "b").run_dir) if e["event"] == "fault_detected"]
    assert a == b
    assert len(a) >= 2  # intermittent: detected, recovered, detected again


def test_bad_fault_declarations_are_rejected() -> None:
    with pytest.raises(ScenarioError, match=r"\[faults #1\] kind = 'bus_dorp'"):
        scenario_from_dict({"spec": 1, "robot": {"n": 6}, "faults": [{"kind": "bus_dorp", "at": 1.0}]}, "f.toml")
    with pytest.raises(ScenarioError, match=r"\[faults #1\] value = None: bus_latency needs a value"):
        scenario_from_dict({"spec": 1, "robot": {"n": 6}, "faults": [{"kind": "bus_latency", "duration": 1.0}]},
                           "f.toml")
    with pytest.raises(ScenarioError, match="unknown key 'when'"):
        scenario_from_dict({"spec": 1, "robot": {"n": 6}, "faults": [{"kind": "bus_drop", "when": 1.0}]}, "f.toml")


def test_killed_controller_stops_the_servos_and_loses_at_most_a_second(tmp_path: Path) -> None:
    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
    from snake_hil.emulator.natnet.sources import ScriptedPose
    from snake_hil.run_setup import prepare
    from snake_hil.wire.wiring import default_wiring

    setup = prepare(load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(1.0))
    pose = ScriptedPose("static")
    pose.set_pose(setup.reference.sample(0.0).w_d)
    with EmulatedBus(default_wiring(6)) as bus, NatNetServer(MocapConfig(command_port=0, data_port=0), pose) as server:
        controller = subprocess.Popen(
            [sys.executable, "-m", "snake_hil.cli", "run", str(SCENARIOS / "paper_n6_case2.toml"), "--port", bus.port,
             "--mocap", f"127.0.0.1:{server.command_port}", "--out", str(tmp_path), "--no-plots"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 20
            while not all(bus.read_register(i, "Torque Enable") for i in range(1, 11)):
                assert time.monotonic() < deadline, "the controller never enabled torque"
                time.sleep(0.05)
            time.sleep(3.0)
            assert all(bus.read_register(i, "Bus Watchdog") == 5 for i in range(1, 11))  # armed: 100 ms
            os.kill(controller.pid, signal.SIGKILL)
            killed = time.monotonic()
            controller.wait(timeout=10)
            while not all(d.watchdog_expired for d in bus.devices):
                assert time.monotonic() - killed < 0.5, "the servos did not stop after the controller died"
                time.sleep(0.01)
            stopped_after = time.monotonic() - killed
            assert stopped_after < 0.3
            assert all(bus.ideal[i].goal_velocity == 0.0 for i in range(6, 11))
        finally:
            if controller.poll() is None:
                controller.kill()
                controller.wait()
    (folder,) = list(tmp_path.iterdir())
    _, data = read_log(folder)
    assert len(data) >= (3.0 - 1.0) * 50  # SIGKILL loses at most the last second
    assert not (folder / "summary.json").exists() or json.loads((folder / "summary.json").read_text())


def test_fault_spans_for_the_figures() -> None:
    from snake_hil.plots import fault_spans

    events = [{"t": 1.0, "event": "fault_detected", "fault": "bus_read"},
              {"t": 1.2, "event": "fault_detected", "fault": "mocap_stale"},
              {"t": 1.4, "event": "fault_recovered", "fault": "bus_read"},
              {"t": 2.0, "event": "fault_detected", "fault": "bus_read"},
              {"t": 2.1, "event": "mode_kept"}]
    assert fault_spans(events, 3.0) == [(1.0, 1.4, "bus_read"), (1.2, 3.0, "mocap_stale"), (2.0, 3.0, "bus_read")]


def test_a_safe_stopped_run_has_figures_and_says_why(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from snake_hil.cli import main

    scenario = tmp_path / "lost.toml"
    scenario.write_text((SCENARIOS / "paper_n6_case2.toml").read_text()
                        + '\n[[faults]]\nkind = "mocap_lost"\nat = 1.0\n')
    assert main(["hil", str(scenario), "--mode", "lockstep", "--duration", "3", "--out", str(tmp_path / "runs")]) == 3
    out = capsys.readouterr().out
    assert "stopped early (safe stop at t = 1.6" in out
    assert "mocap_stale for more than 0.5 s" in out
    assert re.search(r"faults detected: mocap_stale at 1\.(0[5-9]|1[0-5]) s", out)
    (folder,) = list((tmp_path / "runs").iterdir())
    assert all((folder / name).stat().st_size > 10_000 for name in ("f.png", "w_sigma.png", "error.png"))
    events = read_events(folder)
    assert [e["t"] for e in events] == sorted(e["t"] for e in events)  # event times never go back
