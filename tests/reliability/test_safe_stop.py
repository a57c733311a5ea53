"""Probe item 3: the safe stop treats every servo on its own, retries, and says which it could not stop."""

from __future__ import annotations

from pathlib import Path

import pytest
import serial

from snake_hil.cli import EXIT_NOT_STOPPED, main
from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.emulator.dynamixel.link import InProcessPort
from snake_hil.ports import register_scheme
from snake_hil.robot.dynamixel import DynamixelChain
from snake_hil.runs import read_events
from snake_hil.wire.dynamixel.protocol import Decoder
from snake_hil.wire.wiring import default_wiring
from tests.paths import SCENARIOS


class FlakyPort(InProcessPort):
    """An in-process port whose writes to chosen servo IDs raise, as a disturbed USB adapter does."""

    def __init__(self, *args: object, failing: dict[int, int], **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.failing = failing  # servo ID -> how many more packets to it raise (-1: always)
        self._decoder = Decoder(2)

    def writePort(self, packet: object) -> int:  # noqa: N802 - SDK API
        for item in Decoder(2).feed(bytes(packet)):  # type: ignore[arg-type]
            left = self.failing.get(getattr(item, "id", -1), 0)
            if left:
                self.failing[item.id] = left - 1 if left > 0 else left
                raise serial.SerialException("device reports readiness to read but returned no data")
        return int(super().writePort(packet))


_PREPARED: list[FlakyPort] = []
register_scheme("flaky", lambda _rest, _baud: _PREPARED.pop())  # a transport of this test's own


def started_chain(failing: dict[int, int] | None = None) -> tuple[EmulatedBus, DynamixelChain, FlakyPort]:
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    port = FlakyPort(bus.chain, VirtualClock(), failing={})
    _PREPARED.append(port)
    chain = DynamixelChain(bus.wiring, "flaky:disturbed-adapter", 6, yaw_command="position")
    chain.open()
    chain.start()
    chain.arm_watchdog(0.1)
    port.failing.update(failing or {})
    return bus, chain, port


def test_a_servo_that_raises_once_is_retried_and_every_servo_stops() -> None:
    bus, chain, _ = started_chain({3: 1})
    report = chain.stop()
    assert report.complete
    assert report.not_stopped == ()
    assert sorted(report.stopped) == list(range(1, 11))
    assert all(bus.read_register(i, "Torque Enable") == 0 for i in range(1, 11))
    assert all(bus.read_register(i, "Bus Watchdog") == 0 for i in range(1, 11))  # disarmed once off


def test_a_servo_that_cannot_be_reached_is_reported_and_the_rest_still_stop() -> None:
    bus, chain, _ = started_chain({3: -1})  # today: the first exception ended the stop for IDs 3..10
    report = chain.stop()
    assert report.not_stopped == (3,)
    assert sorted(report.stopped) == [1, 2, 4, 5, 6, 7, 8, 9, 10]
    assert [bus.read_register(i, "Torque Enable") for i in range(1, 11)] == [0, 0, 1, 0, 0, 0, 0, 0, 0, 0]
    # ID 3 keeps its watchdog armed: it stops by itself once the controller is silent
    assert bus.read_register(3, "Bus Watchdog") == 5
    assert "servo(s) [3] could not be confirmed torque off" in report.detail


def test_a_silent_servo_makes_the_run_exit_with_its_own_status(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                                ) -> None:
    scenario = tmp_path / "silent.toml"
    scenario.write_text((SCENARIOS / "paper_n6_case2.toml").read_text()
                        + '\n[[faults]]\nkind = "servo_silent"\nservo = 3\nat = 1.0\nduration = 10.0\n')
    code = main(["run", str(scenario), "--mode", "lockstep", "--duration", "3", "--no-plots",
                 "--out", str(tmp_path / "runs")])
    assert code == EXIT_NOT_STOPPED
    err = capsys.readouterr().err
    assert "SAFE STOP INCOMPLETE: servo(s) [3]" in err
    (folder,) = list((tmp_path / "runs").iterdir())
    events = read_events(folder)
    assert events[-1]["event"] == "run_end"
    assert events[-1]["servos_not_stopped"] == [3]
    assert any(e["event"] == "safe_stop_incomplete" for e in events)
