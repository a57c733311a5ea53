"""The robot contract (snake_hil.robot.chain): the lifecycle outline and the feedback plausibility
every bus inherits, tested once on a chain whose bus is a list of angles (the base class is the
thing under test; both real buses are tested through their emulators in test_feedback_plausibility)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from snake_hil.robot.chain import (
    CHAIN_CLIENTS,
    ChainError,
    ChainLimits,
    FeedbackCheck,
    JointChain,
    JointCommand,
    RawReading,
    chain_class,
)
from snake_hil.wire.wiring import default_wiring


class ListChain(JointChain):
    """A chain whose 'bus' is an array of angles the test sets; it records what it was sent."""

    bus = "list"

    def __init__(self, n: int = 6, **kwargs: Any) -> None:
        super().__init__(default_wiring(n), n, **kwargs)
        self.angles: np.ndarray | None = np.zeros(2 * (n - 1))
        self.stamp: float | None = None
        self.sent: list[JointCommand] = []
        self.calls: list[str] = []
        self.refuse_stop: set[int] = set()

    @classmethod
    def for_wiring(cls, wiring: Any, n: int, url: str = "", **kwargs: Any) -> ListChain:
        return cls(n)

    def open(self, keep_startup: bool = False) -> None:
        self.calls.append("open")

    def check(self) -> dict[int, int]:
        return {s.id: s.model for s in self.servos}

    def close(self) -> None:
        self.calls.append("close")

    def describe(self) -> list[str]:
        return []

    def _configure(self) -> None:
        self.calls.append("configure")

    def _activate(self) -> None:
        self.calls.append("activate")

    def _read_joints(self) -> RawReading:
        return RawReading(None if self.angles is None else self.angles.copy(), 0 if self.angles is not None else 3,
                          self.stamp)

    def _send(self, command: JointCommand) -> bool:
        self.sent.append(command)
        self.yaw_goal_sent = command.yaw_goal
        return True

    def _stop_servo(self, servo: Any) -> bool:
        self.calls.append(f"stop {servo.id}")
        return servo.id not in self.refuse_stop


def test_start_configures_then_holds_at_the_first_reading_then_activates() -> None:
    chain = ListChain()
    chain.angles = np.linspace(-0.5, 0.5, 10)
    reading = chain.start()
    assert chain.calls == ["configure", "activate"]
    assert chain.torque_enabled
    hold = chain.sent[0]  # goals where the joints are, before torque
    np.testing.assert_array_equal(hold.yaw_goal, reading.phi)
    assert not hold.yaw_rate.any()
    assert not hold.pitch_rate.any()


def test_the_safe_stop_holds_then_stops_every_servo_and_names_the_ones_it_could_not() -> None:
    chain = ListChain()
    chain.start()
    chain.refuse_stop = {4}
    report = chain.stop(attempts=2)
    assert report.not_stopped == (4,)
    assert report.stopped == tuple(i for i in range(1, 11) if i != 4)
    assert chain.calls.count("stop 4") == 2  # retried
    assert "[4]" in report.detail
    assert not chain.sent[-1].yaw_rate.any()  # the hold went first
    assert chain.torque_enabled  # servo 4 may still have torque


def test_a_step_beyond_the_speed_limit_is_held_and_counted_never_passed_on() -> None:
    chain = ListChain(limits=ChainLimits(max_speed=3.0, feedback_margin=0.1), dt=0.02)
    chain.start()
    chain.angles = chain.angles + 0.15  # 3 rad/s x 0.02 s + 0.1 = 0.16: plausible
    assert chain.read().ok
    good = chain.last_reading
    chain.angles[2] += 2.9  # a forged jump
    reading = chain.read()
    assert not reading.ok
    assert reading.implausible.startswith("step: joint 2")
    np.testing.assert_array_equal(reading.phi, good.phi)  # the last good values, held
    assert chain.implausible_readings == 1
    assert chain.read_failures == 1
    assert chain.feedback.refused == {"step": 1}


def test_a_non_finite_value_is_refused() -> None:
    chain = ListChain()
    chain.start()
    chain.angles[7] = np.nan
    reading = chain.read()
    assert not reading.ok
    assert reading.implausible.startswith("non_finite: joint 7")


def test_a_reading_older_than_the_last_is_refused() -> None:
    chain = ListChain()
    chain.start()
    chain.stamp = 10.0
    assert chain.read().ok
    chain.stamp = 9.99
    reading = chain.read()
    assert not reading.ok
    assert reading.implausible.startswith("stale")
    chain.stamp = 10.02
    assert chain.read().ok


def test_missed_periods_allow_a_longer_step() -> None:
    check = FeedbackCheck(ChainLimits(max_speed=1.0, feedback_margin=0.01), dt=0.1)
    check.reset(np.zeros(2))
    assert check.problem(np.array([0.2, 0.0])).startswith("step")  # 0.2 > 1 x 0.1 + 0.01 after one period
    for _ in range(2):
        check.missed()
    assert check.problem(np.array([0.2, 0.0])) == ""  # four periods since the last good one: 0.41 allowed


def test_failed_reads_return_the_last_good_values_and_count() -> None:
    chain = ListChain()
    chain.start()
    chain.angles = None
    reading = chain.read()
    assert not reading.ok
    assert reading.failures == 3
    assert reading.implausible == ""
    assert chain.read_failures == 1
    assert chain.implausible_readings == 0


def test_buses_are_found_by_the_wirings_bus_value() -> None:
    """One line per bus type (snake_hil.buses) gives its wiring reader, client and devices."""
    from snake_hil.buses import BUS_TYPES, imported
    from snake_hil.emulator.devices import DEVICE_SIDES, EmulatedDevices

    assert set(CHAIN_CLIENTS) == set(DEVICE_SIDES) == set(BUS_TYPES) == {"dynamixel", "canopen"}
    for name, bus in BUS_TYPES.items():
        assert callable(imported(bus.wiring))
        assert issubclass(chain_class(name), JointChain)
        assert chain_class(name).bus == name
        devices = imported(bus.devices)
        assert issubclass(devices, EmulatedDevices)
        assert devices.bus == name
    assert chain_class("dynamixel").bus == "dynamixel"
    assert chain_class("canopen").bus == "canopen"
    with pytest.raises(ChainError, match="no chain client for bus 'profibus'"):
        chain_class("profibus")
