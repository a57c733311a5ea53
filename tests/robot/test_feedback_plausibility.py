"""Feedback plausibility through both buses: a forged position (a Present Position reply with a
valid CRC on the Dynamixel link, a TPDO1 on the CAN wire) is refused, held and reported -- the
controller never sees it and the joint is never driven from it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import load_scenario
from snake_hil.scenario.faults import FaultSpec
from snake_hil.wire.wiring import default_wiring, load_any_wiring
from tests.paths import ROOT

pytestmark = pytest.mark.slow  # physics runs

BASE = load_scenario(ROOT / "scenarios" / "paper_n6_case2.toml").with_duration(3.0)
WIRINGS = {"dynamixel": ("bus_position_forged", default_wiring(6)),
           "dynamixel-1.0": ("bus_position_forged", default_wiring(6, protocol=1)),
           "canopen": ("can_position_forged", load_any_wiring(ROOT / "bus" / "sim6_canopen.toml"))}


@pytest.mark.parametrize("bus", list(WIRINGS))
def test_a_forged_position_is_held_and_reported_never_driven(tmp_path: Path, bus: str) -> None:
    kind, wiring = WIRINGS[bus]
    fault = FaultSpec(kind, at=1.5, duration=0.2, servo=3, value=1.0)  # yaw3 reads 1 rad off
    result = run_lockstep(dataclasses.replace(BASE, faults=(fault,)), tmp_path, wiring)
    summary = result.summary
    assert summary["completed"], summary["stop_detail"]
    events = read_events(result.run_dir)
    found = [e for e in events if e["event"] == "fault_detected" and e["fault"] == "feedback_implausible"]
    assert found
    assert 1.5 <= found[0]["t"] <= 1.5 + 0.03
    assert found[0]["reason"].startswith("step: joint 2 moved 1.0")  # yaw3 is joint index 2
    assert any(e["event"] == "fault_recovered" and e["fault"] == "feedback_implausible" for e in events)
    assert not [e for e in events if e["event"] == "fault_detected" and e["fault"] == "bus_read"]
    # every forged reading refused: 0.2 s at 50 Hz (one tick either side for where the window falls)
    assert 9 <= summary["implausible_readings"] <= 11
    columns, data = read_log(result.run_dir)
    phi3 = data[:, columns.index("phi_3")]
    assert np.abs(np.diff(phi3)).max() < 0.05  # the controller never saw the jump
    t = data[:, columns.index("t")]
    before, after = phi3[t < 1.5][-1], phi3[t >= 1.75][0]
    # the first genuine reading after the hold finds the joint where it was held: never driven from
    # the forged angle (the controller would have turned it at up to 3 rad/s for 0.2 s)
    assert abs(after - before) < 0.03


def test_a_forged_present_position_on_the_pty_is_refused_by_the_client(dxl_bus) -> None:
    """The same check on a real pty, the chain client alone: a status packet with a valid CRC whose
    Present Position is 1 rad off is refused and the last good angles are kept."""
    from snake_hil.emulator.faults import BusPositionForged
    from snake_hil.robot.chain import ChainLimits
    from snake_hil.robot.dynamixel import DynamixelChain

    chain = DynamixelChain(dxl_bus.wiring, dxl_bus.port, 6, limits=ChainLimits(), dt=0.02)
    chain.open()
    try:
        chain.check()
        start = chain.start()
        assert chain.read().ok
        forged = BusPositionForged(FaultSpec("bus_position_forged", at=0.0, duration=1.0, servo=3, value=1.0),
                                   dxl_bus, None)
        forged.active = True
        dxl_bus.chain.reply_filter = forged.on_status
        reading = chain.read()
        assert not reading.ok
        assert reading.implausible.startswith("step: joint 2 moved 1.0")
        np.testing.assert_allclose(reading.phi, start.phi, atol=2 * np.pi / 4096)
        assert chain.implausible_readings == 1
        dxl_bus.chain.reply_filter = None
        assert chain.read().ok  # the genuine answer again
    finally:
        chain.stop()
        chain.close()
