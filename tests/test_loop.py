"""The kinematic runner: run folder contents, interrupted runs, and Case 2 beating Case 1."""

import json
from pathlib import Path

import numpy as np
import pytest

from snake_hil.run_modes.kinematic import run_kinematic
from snake_hil.runs import log_columns, read_events, read_log
from snake_hil.scenario import load_scenario
from tests.paths import SCENARIOS

REQUIRED_SUMMARY = {"case", "n", "duration_s", "max_f", "mean_f", "min_d", "min_k", "modes_used", "rms_e",
                    "loop_hz", "deadline_misses"}


def test_run_folder_is_complete(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(8.0)
    result = run_kinematic(scenario, tmp_path)
    folder = result.run_dir
    assert folder.parent == tmp_path
    assert folder.name.endswith("-paper_n6_case2")
    assert {p.name for p in folder.iterdir()} >= {"scenario.toml", "log.csv", "events.jsonl", "summary.json"}
    summary = json.loads((folder / "summary.json").read_text())
    assert set(summary) >= REQUIRED_SUMMARY
    assert summary["completed"] is True
    assert summary["n"] == 6
    assert summary["case"] == 2
    assert len(summary["max_f"]) == len(summary["mean_f"]) == 6
    columns, data = read_log(folder)
    assert columns == log_columns(6)
    assert len(data) == 400 == summary["ticks"]  # 8 s at 50 Hz, one row per tick
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.02, atol=1e-9)
    f = data[:, [columns.index(f"f_{i}") for i in range(1, 7)]]
    np.testing.assert_allclose(f.max(axis=0), summary["max_f"], rtol=1e-6, atol=1e-12)
    assert summary["min_d"] == pytest.approx(data[:, columns.index("d")].min(), rel=1e-6)
    sigma = data[:, columns.index("sigma")].astype(int)
    assert sorted(set(sigma.tolist())) == summary["modes_used"]
    events = read_events(folder)
    assert events[0]["event"] == "run_start"
    assert events[-1]["event"] == "run_end"
    decisions = [e for e in events if e["event"] in ("mode_switch", "mode_kept")]
    assert [e["t"] for e in decisions] == [0.0, 2.0, 4.0, 6.0]
    switches = [e for e in decisions if e["from"] != e["to"]]
    assert len(switches) == summary["mode_switches"] + (1 if sigma[0] != 1 else 0)
    assert load_scenario(folder / "scenario.toml").controller == scenario.controller


def test_interrupted_run_still_leaves_a_valid_folder(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").with_duration(10.0)

    def stop_at_3s(t: float, _out: object) -> None:
        if t >= 3.0:
            raise KeyboardInterrupt

    result = run_kinematic(scenario, tmp_path, progress=stop_at_3s)
    summary = json.loads((result.run_dir / "summary.json").read_text())
    assert summary["completed"] is False
    assert summary["stop_reason"] == "interrupted"
    _, data = read_log(result.run_dir)
    assert len(data) == summary["ticks"] == 151  # ticks 0 .. 3.0 s, the last one logged before the stop
    assert read_events(result.run_dir)[-1]["event"] == "run_end"


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_case2_reduces_the_tracking_error_of_case1(tmp_path: Path) -> None:
    results = {}
    for case in (1, 2):
        scenario = load_scenario(SCENARIOS / f"paper_n6_case{case}.toml").with_duration(30.0)
        results[case] = run_kinematic(scenario, tmp_path).summary
    case1, case2 = results[1], results[2]
    assert max(case2["max_f"]) < 0.7 * max(case1["max_f"])
    assert sum(case2["mean_f"]) < sum(case1["mean_f"])
    assert case1["modes_used"] == [1]
    assert len(case2["modes_used"]) > 2
    assert case2["min_d"] > 0  # statically stable throughout
    assert case2["min_k"] > load_scenario(SCENARIOS / "paper_n6_case2.toml").controller.c_s


def test_the_loop_walks_a_robot_through_its_lifecycle_in_order(tmp_path: Path) -> None:
    """configure -> open_records -> record_packets -> activate -> (measure, apply) per tick ->
    deactivate -> summary, each called explicitly (snake_hil.robot.interface), nothing probed for."""
    from snake_hil.loop import run_loop
    from snake_hil.run_modes.kinematic import KinematicRobot
    from snake_hil.run_setup import prepare

    calls: list[str] = []

    class Recorded(KinematicRobot):
        def configure(self, events, controller):  # type: ignore[no-untyped-def]
            calls.append("configure")

        def open_records(self, run_dir):  # type: ignore[no-untyped-def]
            assert run_dir.is_dir()
            calls.append("open_records")

        def record_packets(self, sink):  # type: ignore[no-untyped-def]
            calls.append("record_packets" if sink is None else "record_packets(sink)")

        def activate(self):  # type: ignore[no-untyped-def]
            calls.append("activate")

        def measure(self):  # type: ignore[no-untyped-def]
            calls.append("measure")
            return super().measure()

        def apply(self, t, dt, out):  # type: ignore[no-untyped-def]
            calls.append("apply")
            super().apply(t, dt, out)

        def deactivate(self):  # type: ignore[no-untyped-def]
            calls.append("deactivate")

        def summary(self):  # type: ignore[no-untyped-def]
            calls.append("summary")
            return {}

    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").with_duration(0.06)
    setup = prepare(scenario)
    result = run_loop(scenario, setup, Recorded(setup), tmp_path, record=False)
    assert result.summary["completed"]
    assert calls == ["configure", "open_records", "record_packets", "activate",
                     "measure", "apply", "measure", "apply", "measure", "apply", "deactivate", "summary"]


@pytest.mark.parametrize("wall_clock", [True, False])
def test_a_wall_clock_loop_ticks_with_the_collector_frozen(tmp_path: Path, wall_clock: bool) -> None:
    """On the wall clock every tick runs with what existed at the start frozen out of the garbage
    collector (snake_hil.scheduling.collector_frozen); a lockstep-like loop leaves it alone."""
    import gc

    from snake_hil.loop import run_loop
    from snake_hil.run_modes.kinematic import KinematicRobot
    from snake_hil.run_setup import prepare

    frozen: list[int] = []

    class Paced(KinematicRobot):
        @property
        def wall_clock(self) -> bool:
            return wall_clock

        def measure(self):  # type: ignore[no-untyped-def]
            frozen.append(gc.get_freeze_count())
            return super().measure()

    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").with_duration(0.06)
    setup = prepare(scenario)
    before = gc.get_freeze_count()
    run_loop(scenario, setup, Paced(setup), tmp_path, record=False)
    assert frozen
    assert all((count > before) == wall_clock for count in frozen)
    assert gc.get_freeze_count() == before


@pytest.mark.slow
def test_a_ctrl_c_between_two_ticks_still_ends_through_the_safe_stop(tmp_path: Path) -> None:
    """A signal's KeyboardInterrupt can land in whichever frame runs -- here in the driver's, right
    after the loop yielded a tick, outside the loop's own handling: the driver throws it into the
    loop, which stops the robot and completes the folder (lockstep: every servo confirmed off)."""
    from snake_hil.loop import LoopProgress, RunSteps, run_to_end
    from snake_hil.run_modes.lockstep import lockstep_steps
    from snake_hil.wire.wiring import default_wiring

    class SignalBetweenTicks(RunSteps):
        def __init__(self, inner: RunSteps) -> None:
            self.inner = inner
            self.ticks = 0

        @property
        def alive(self) -> bool:
            return self.inner.alive

        def __next__(self) -> LoopProgress:
            progress = next(self.inner)
            self.ticks += 1
            if self.ticks == 20:
                raise KeyboardInterrupt  # as if SIGINT arrived here
            return progress

        def throw(self, error: BaseException) -> LoopProgress:
            return self.inner.throw(error)

    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(2.0)
    steps = SignalBetweenTicks(lockstep_steps(scenario, tmp_path, default_wiring(6), record=False))
    result = run_to_end(steps)
    assert result.summary["stop_reason"] == "interrupted"
    assert result.summary["servos_not_stopped"] == []
    assert sorted(result.summary["servos_stopped"]) == list(range(1, 11))
    assert read_events(result.run_dir)[-1]["event"] == "run_end"
    assert "head_slip_events" in result.summary  # the mode's own ending (its ground truth summary) ran too
