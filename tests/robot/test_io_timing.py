"""Real-time bookkeeping of WiredRobot: deadline misses are counted, and the first ones are events
that say where their tick's time went; the hardware poll spreads its two reads over two ticks."""

from pathlib import Path

import pytest

from snake_hil.loop import run_loop
from snake_hil.robot import io
from snake_hil.robot.io import WallPacer
from snake_hil.run_modes.lockstep import lockstep_io
from snake_hil.run_setup import prepare
from snake_hil.runs import read_events
from snake_hil.scenario import load_scenario
from snake_hil.wire.wiring import default_wiring
from tests.paths import SCENARIOS


class RunningLateClock:
    """A wall clock that moves ``step`` seconds at every reading: every tick ends past its deadline."""

    def __init__(self, step: float) -> None:
        self.step = step
        self.t = 0.0

    def now(self) -> float:
        self.t += self.step
        return self.t


def test_every_late_tick_is_counted_and_the_first_ones_say_where_the_time_went(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").with_duration(2.5)  # 125 ticks
    setup = prepare(scenario)
    robot = lockstep_io(scenario, setup, default_wiring(6))
    robot.pacer = WallPacer(RunningLateClock(0.04))  # one reading a tick: 40 ms of clock per 20 ms tick
    result = run_loop(scenario, setup, robot, tmp_path)
    summary = result.summary
    assert summary["ticks"] == 125
    assert summary["deadline_misses"] == 125
    assert summary["deadline_misses_while_deciding"] == 0  # Case 1 never decides
    misses = [e for e in read_events(result.run_dir) if e["event"] == "deadline_miss"]
    assert len(misses) == io.MAX_DEADLINE_MISS_EVENTS  # the rest are only counted
    assert [m["last"] for m in misses].count(True) == 1
    assert misses[-1]["last"]
    lateness = [m["late_ms"] for m in misses]
    assert lateness == sorted(lateness)  # each tick later than the one before
    assert lateness[0] > 2.0
    assert summary["deadline_miss_worst_ms"] >= lateness[-1]
    for miss in misses:
        assert miss["read_ms"] > 0
        assert miss["write_ms"] > 0
        assert miss["control_ms"] >= 0
    # the poll: Hardware Error Status on the ticks at 0, 0.2, ... s, Bus Watchdog at 0.1, 0.3, ... s
    polled = {round(m["tick_t"], 2) for m in misses if m["poll_ms"] > 0}
    assert {0.0, 0.1, 0.2, 0.3, 0.4} <= polled
    assert not polled & {0.02, 0.04, 0.12, 0.22}


@pytest.mark.parametrize("poll", [0.02, 0.01])
def test_a_poll_as_fast_as_the_loop_alternates_the_two_reads(tmp_path: Path, poll: float) -> None:
    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").with_duration(0.4)
    scenario = scenario.__class__(**{**scenario.__dict__,
                                     "safety": scenario.safety.__class__(**{**scenario.safety.__dict__,
                                                                             "hardware_poll": poll})})
    setup = prepare(scenario)
    robot = lockstep_io(scenario, setup, default_wiring(6))
    calls: list[str] = []
    errors, watchdogs = robot.chain.hardware_errors, robot.chain.expired_watchdogs
    robot.chain.hardware_errors = lambda: calls.append("errors") or errors()  # type: ignore[method-assign]
    robot.chain.expired_watchdogs = lambda: calls.append("watchdog") or watchdogs()  # type: ignore[method-assign]
    run_loop(scenario, setup, robot, tmp_path)
    assert len(calls) == 20  # one poll on each of the 20 ticks, never two
    assert calls[:4] == ["errors", "watchdog", "errors", "watchdog"]
    assert calls.count("errors") == calls.count("watchdog") == 10  # neither is starved
