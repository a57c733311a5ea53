"""Probe item 4: every command that opens a port takes the same exclusive lock."""

from __future__ import annotations

import pytest

from snake_hil.cli import main
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.ports import PortBusyError, open_port
from snake_hil.robot.dynamixel import DynamixelChain
from snake_hil.wire.wiring import default_wiring
from tests.reliability.conftest import SCENARIO, cli, finish


def test_scan_refuses_a_port_a_controller_holds(capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatedBus(default_wiring(6)) as bus:
        controller = DynamixelChain(bus.wiring, bus.port, 6)
        controller.open()
        try:
            assert main(["scan", "--port", bus.port]) == 2  # today: the scan ran and disturbed the run
            assert f"port {bus.port} is busy" in capsys.readouterr().err
        finally:
            controller.close()
        assert main(["scan", "--port", bus.port]) == 0  # released
        assert "10 servo(s)" in capsys.readouterr().out


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_a_scan_holds_the_port_against_a_second_scan_and_a_controller() -> None:
    with EmulatedBus(default_wiring(6)) as bus:
        first = open_port(bus.port, 1_000_000)  # what `scan` takes while it pings
        try:
            second = cli("scan", "--port", bus.port)
            code, out, err = finish(second, timeout=30)
            assert code == 2
            assert "is busy" in err
            assert "servo(s)" not in out
            with pytest.raises(PortBusyError):
                DynamixelChain(bus.wiring, bus.port, 6).open()
        finally:
            first.closePort()


def test_dry_run_and_scan_agree_on_the_lock(capsys: pytest.CaptureFixture[str]) -> None:
    with EmulatedBus(default_wiring(6)) as bus:
        held = open_port(bus.port, 1_000_000)
        try:
            assert main(["run", str(SCENARIO), "--port", bus.port, "--dry-run"]) == 2
            assert "is busy" in capsys.readouterr().err
        finally:
            held.closePort()
