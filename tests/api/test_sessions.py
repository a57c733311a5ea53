"""Sessions that scripts step: deterministic lockstep, faults injected equal to faults declared,
verdicts recorded, and every way out of the script through the safe stop."""

from __future__ import annotations

import contextlib
import functools
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import snake_hil
from snake_hil.api.sessions import ConditionTimeoutError, RunEndedError, SessionError
from snake_hil.scenario import ScenarioError
from snake_hil.scenario.faults import FAULT_KINDS
from tests.paths import ROOT, SCENARIOS
from tests.recording.test_mcap_run import _read

pytestmark = pytest.mark.slow  # physics runs: not in the fast tier

CANOPEN = ROOT / "bus" / "sim6_canopen.toml"


def short(duration: float = 0.6, seed: int = 0) -> snake_hil.Scenario:
    return snake_hil.Scenario.load(SCENARIOS / "paper_n6_case2.toml").replace(run={"duration": duration, "seed": seed})


def watchdog_script(out: Path, mode: str = "lockstep") -> snake_hil.Session:
    """The issue's sequence: first switch, bus cut 0.3 s, the watchdog seen, f kept below 5 cm."""
    with snake_hil.session(short(3.5), mode=mode, out=out) as s:
        s.step()
        s.run_until(event="mode_switch", timeout=5.0)
        s.inject("bus_blackout", duration=0.3)
        s.expect("fault_detected", fault="bus_read", within=0.1)
        s.expect("fault_detected", fault="watchdog_expired", within=0.5)
        s.measure("max_f", s.run_for(0.5).max_f, upper=0.05, unit="m")
    return s


def test_a_lockstep_session_is_bit_identical_when_repeated(tmp_path: Path) -> None:
    a, b = watchdog_script(tmp_path / "a"), watchdog_script(tmp_path / "b")
    assert a.outcome == b.outcome == "passed", a.failures
    for name in ("log.csv", "record.json", "plant.csv"):
        assert (a.result.run_dir / name).read_bytes() == (b.result.run_dir / name).read_bytes(), name
    record = a.result.record
    assert record is not None
    assert [step["action"] for step in record["steps"]] == ["step", "run_until", "inject", "run_for"]
    assert [e["passed"] for e in record["expectations"]] == [True, True]
    assert record["measurements"][0]["name"] == "max_f"
    assert record["measurements"][0]["upper"] == 0.05
    events = [e.kind for e in a.result.events]
    assert events.count("script_expectation") == 2
    assert events[-2:] == ["script_end", "run_end"]
    assert a.result.stop_reason == "completed"
    assert "the script ended the run" in a.result.stop_detail


def _fields(kind: str) -> dict[str, Any]:
    """A fault of ``kind`` as a test injects it: a value where it needs one, one servo for the
    overloads (which end the run), the rest 0.3 s on every servo."""
    info = FAULT_KINDS[kind]
    fields: dict[str, Any] = {}
    if info.value is not None:
        fields["value"] = {"bus_latency": 0.02, "mocap_latency": 0.1, "mocap_noise": 0.01}.get(kind, 0.3)
    if info.open_ended:
        fields["servo"] = 3 if info.target != "mocap" else None
    else:
        fields["duration"] = 0.06 if info.target == "can" else 0.3  # a CAN fault costs its timeouts in wall time
    if kind in ("bus_drop", "can_frame_drop", "bus_corrupt"):
        fields["probability"] = 0.5  # a random stream: the injected fault must draw the declared one's
    return {k: v for k, v in fields.items() if v is not None}


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory: pytest.TempPathFactory) -> Callable[[Path | None], bytes]:
    """The log of the run the fault tests disturb, without a fault, on a bus (each run once)."""
    out = tmp_path_factory.mktemp("undisturbed")

    @functools.cache
    def log(bus: Path | None) -> bytes:
        return (snake_hil.run(short(seed=3), mode="lockstep", out=out, bus=bus, record=False).run_dir
                / "log.csv").read_bytes()

    return log


@pytest.mark.parametrize("kind", list(FAULT_KINDS))
def test_every_fault_kind_injected_equals_the_same_fault_declared(tmp_path: Path, kind: str,
                                                                  undisturbed: Callable[[Path | None], bytes]) -> None:
    """The same seed, the fault injected at 0.1 s or declared in the file with the time the session
    reports: the same log, bit for bit -- and not the log of the run without it."""
    bus = CANOPEN if FAULT_KINDS[kind].target == "can" else None
    scenario = short(seed=3)
    fields = _fields(kind)
    with snake_hil.session(scenario, mode="lockstep", out=tmp_path / "injected", bus=bus, record=False) as s:
        s.run_for(0.1)
        fault = s.inject(kind, **fields)
        with contextlib.suppress(RunEndedError):  # an overload ends the run in a safe stop
            s.run_for(1.0)
    assert fault.at is not None
    assert fault.at > 0.1
    declared = scenario.replace(faults=[{"kind": kind, "at": fault.at, **fields}])
    filed = snake_hil.run(declared, mode="lockstep", out=tmp_path / "declared", bus=bus, record=False)
    injected = s.result
    assert injected.faults_detected == filed.faults_detected
    log = (injected.run_dir / "log.csv").read_bytes()
    assert log == (filed.run_dir / "log.csv").read_bytes()
    assert log != undisturbed(bus), f"{kind} changed nothing"
    assert [e.kind for e in injected.events_of("fault_injected")] == ["fault_injected"]


def test_a_cleared_fault_equals_a_declared_one_of_that_length(tmp_path: Path) -> None:
    scenario = short()
    with snake_hil.session(scenario, mode="lockstep", out=tmp_path / "s", record=False) as s:
        s.run_for(0.1)
        fault = s.inject("mocap_dropout")  # until cleared
        s.run_for(0.2)
        s.clear(fault)
        s.run_for(1.0)
    assert fault.at is not None
    checks = round(0.2 / s.dt)  # the injector's checks it was active for
    declared = scenario.replace(faults=[{"kind": "mocap_dropout", "at": fault.at, "duration": (checks - 0.5) * s.dt}])
    filed = snake_hil.run(declared, mode="lockstep", out=tmp_path / "f", record=False)
    assert (s.result.run_dir / "log.csv").read_bytes() == (filed.run_dir / "log.csv").read_bytes()
    kinds = [e.kind for e in s.result.events if e.kind.startswith("fault_")]
    assert "fault_cleared" in kinds


def test_a_failed_measurement_is_recorded_not_raised(tmp_path: Path) -> None:
    with snake_hil.session(short(), mode="lockstep", out=tmp_path, record=False) as s:
        tight = s.measure("max_f", s.run_for(0.4).max_f, upper=1e-6, unit="m")
        loose = s.measure("ticks", s.ticks, lower=20, upper=20)
        never = s.expect("safe_stop", within=0.1)
    assert not tight
    assert loose
    assert not never
    assert s.outcome == "failed"
    assert not s.passed
    assert s.failures[0].startswith("max_f = ")
    assert "limits [-, 1e-06]: FAILED" in s.failures[0]
    record = json.loads((s.result.run_dir / "record.json").read_text())
    assert record["outcome"] == "failed"
    assert len(record["failed"]) == 2
    assert math.isclose(record["measurements"][0]["value"], tight.value)


def test_a_script_that_raises_ends_the_run_through_the_safe_stop(tmp_path: Path) -> None:
    class ScriptBugError(Exception):
        pass

    s = snake_hil.session(short(), mode="lockstep", out=tmp_path)

    def script() -> None:
        with s:
            s.run_for(0.3)
            raise ScriptBugError("the script's own mistake")

    with pytest.raises(ScriptBugError):
        script()
    result = s.result
    assert result.stop_reason == "error"
    assert "ScriptBugError: the script's own mistake" in result.stop_detail
    assert result.servos_not_stopped == []
    assert len(result.servos_stopped) == 10
    assert {"log.csv", "events.jsonl", "summary.json", "record.json", "run.mcap", "plant.csv"} <= {
        p.name for p in result.run_dir.iterdir()}
    assert result.record is not None
    assert result.record["outcome"] == "error"
    assert result.events[-1].kind == "run_end"
    logged = [data for _, data in _read(result.run_dir / "run.mcap")[1]["/log"]]
    assert any(b"script_step" in data for data in logged)  # the test record in the recording's /log too
    assert any(b"script_end" in data and b"ScriptBugError" in data for data in logged)


def test_ctrl_c_in_a_script_is_an_interrupted_run(tmp_path: Path) -> None:
    s = snake_hil.session(short(), mode="lockstep", out=tmp_path, record=False)

    def script() -> None:
        with s:
            s.run_for(0.1)
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        script()
    assert s.result.stop_reason == "interrupted"
    assert s.outcome == "interrupted"


def test_a_safe_stop_under_the_script_ends_its_steps(tmp_path: Path) -> None:
    """A blackout longer than [safety] safe_stop_after: the run stops itself; the next step says so."""
    with snake_hil.session(short(3.0), mode="lockstep", out=tmp_path, record=False) as s:
        s.inject("bus_blackout", duration=2.0)
        with pytest.raises(RunEndedError, match="safe stop"):
            s.run_for(2.5)
    assert s.result.stop_reason == "safe_stop"
    assert s.outcome == "error"
    assert s.result.record is not None
    assert s.result.record["stop_reason"] == "safe_stop"


def test_run_until_times_out_with_its_condition_named(tmp_path: Path) -> None:
    with snake_hil.session(short(), mode="lockstep", out=tmp_path, record=False) as s:
        with pytest.raises(ConditionTimeoutError, match=r"far_away: not met within 0\.2 s"):
            s.run_until(lambda state: state.w[0] > 10.0, timeout=0.2, description="far_away")
        state = s.run_until(lambda state: state.t >= 0.3, timeout=1.0)
    assert state.met
    assert math.isclose(state.end, 0.3)
    assert s.steps[-1]["met"] is True


def test_what_a_mode_cannot_do_is_refused_clearly(tmp_path: Path) -> None:
    with snake_hil.session(short(), mode="kinematic", out=tmp_path, record=False) as s:
        with pytest.raises(SessionError, match="no emulated wire"):
            s.inject("bus_drop", duration=0.1)
        with pytest.raises(SessionError, match="no live path"):
            s.steer(0.1, 0.0)
        s.step()
    with snake_hil.session(short(), mode="lockstep", out=tmp_path, record=False) as s:
        with pytest.raises(ScenarioError, match="no such fault kind"):
            s.inject("bus_gremlins")
        with pytest.raises(ScenarioError, match="bus_latency needs a value"):
            s.inject("bus_latency", duration=0.1)
        with pytest.raises(ScenarioError, match="act on a CANopen chain"):
            s.inject("can_bus_off", duration=0.1)
        with pytest.raises(ScenarioError, match="servo"):
            s.inject("bus_drop", duration=0.1, servo=42)
        with pytest.raises(SessionError, match="step"):
            _ = s.state
    with pytest.raises(SessionError, match="needs port"):
        snake_hil.session(short(), mode="robot")
    with pytest.raises(SessionError, match="has not started"):
        snake_hil.session(short(), mode="lockstep").close()
    with pytest.raises(ScenarioError, match="duration"):
        snake_hil.session(short(), duration=-1.0)


def test_a_script_steers_a_live_path_with_its_checks(tmp_path: Path) -> None:
    live = snake_hil.Scenario.load(SCENARIOS / "live_udp_n6_case2.toml").replace(
        reference={"live_source": "script"}, run={"duration": 6.0})
    with snake_hil.session(live, mode="kinematic", out=tmp_path, record=False) as s:
        x, y, heading = (float(v) for v in s.step().w)
        for _ in range(8):
            x, y = x + 0.01 * math.cos(heading), y + 0.01 * math.sin(heading)
            s.steer(x, y)
            s.run_for(0.5)
        s.steer(x + 5.0, y)  # 5 m in half a second: a jump, refused
        s.run_for(0.5)
    result = s.result
    assert result.completed
    assert result.live_targets_accepted == 8
    assert result.live_targets_rejected == {"jump": 1}
    assert [e["reason"] for e in result.events_of("live_input_rejected")] == ["jump"]
    assert [step["action"] for step in s.steps].count("steer") == 9


def test_a_live_path_from_a_script_is_refused_outside_a_session(tmp_path: Path) -> None:
    live = snake_hil.Scenario.load(SCENARIOS / "live_udp_n6_case2.toml").replace(reference={"live_source": "script"})
    with pytest.raises(ScenarioError, match="only a Python session steers the head"):
        snake_hil.run(live, mode="kinematic", out=tmp_path)


def test_a_realtime_session_that_raises_confirms_every_servo_off_on_the_pty(tmp_path: Path) -> None:
    """The plant in its own process, the servos on a pty, the wall clock: an exception in the
    script after a fault was injected ends the run through the safe stop, the folder complete."""
    s = snake_hil.session(short(3.0), mode="realtime", out=tmp_path)

    def script() -> None:
        with s:
            s.run_for(0.5)
            s.inject("mocap_noise", duration=0.2, value=0.002)
            s.run_for(0.3)
            _ = 1 / 0

    with pytest.raises(ZeroDivisionError):
        script()
    result = s.result
    assert result.mode == "realtime"
    assert result.stop_reason == "error"
    assert result.servos_not_stopped == []
    assert sorted(result.servos_stopped) == list(range(1, 11))
    assert result.ground_truth is not None
    assert len(result.ground_truth) > 10
    assert {"log.csv", "events.jsonl", "summary.json", "record.json", "run.mcap"} <= {
        p.name for p in result.run_dir.iterdir()}
    assert result.record is not None
    assert result.record["error"] == "ZeroDivisionError: division by zero"
