"""The robot on emulated CiA 402 drives in lockstep: the identical controller behind the canopen
client, repeatable, and close to the same run on the Dynamixel chain."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from snake_hil.modes.lockstep import run_lockstep
from snake_hil.scenario import ScenarioError, load_scenario
from snake_hil.wire.wiring import default_wiring, load_any_wiring
from tests.paths import ROOT

CAN6 = load_any_wiring(ROOT / "bus" / "sim6_canopen.toml")


def test_the_paper_scenario_runs_on_canopen_drives_and_repeats(tmp_path: Path) -> None:
    scenario = load_scenario(ROOT / "scenarios" / "paper_n6_case2.toml").with_duration(4.0)
    first = run_lockstep(scenario, tmp_path / "a", CAN6)
    again = run_lockstep(scenario, tmp_path / "b", CAN6)
    dynamixel = run_lockstep(scenario, tmp_path / "c", default_wiring(6))
    assert first.summary["completed"], first.summary["stop_detail"]
    assert first.summary["bus_read_failures"] == 0
    assert first.summary["protocol"] == "canopen"
    assert first.summary["max_f"] == again.summary["max_f"]  # a virtual clock and settled RPDOs: repeatable
    # the same controller on another bus: the encoders' and commands' resolution differ, little else
    np.testing.assert_allclose(first.summary["max_f"], dynamixel.summary["max_f"], atol=2e-3)
    # every frame of the run, in python-can's ASC format, read back by python-can's own reader
    import can

    frames = list(can.LogReader(str(first.run_dir / "bus.asc")))
    syncs = [f for f in frames if f.arbitration_id == 0x080]
    tpdos = [f for f in frames if 0x181 <= f.arbitration_id <= 0x1FF]
    assert len(syncs) >= first.summary["ticks"]  # one per tick (and one at start-up)
    assert len(tpdos) == len(CAN6.servos) * len(syncs)  # every drive answers every SYNC
    assert all(not f.is_rx for f in syncs)
    assert all(f.is_rx for f in tpdos)
    sdo_requests = {f.arbitration_id for f in frames if 0x600 <= f.arbitration_id < 0x680}
    assert sdo_requests == {0x600 + d.id for d in CAN6.servos}
    assert any(f.arbitration_id == 0x700 + CAN6.controller_node for f in frames)  # the heartbeat the drives watch


def test_bus_faults_are_refused_on_a_canopen_chain_before_anything_starts(tmp_path: Path) -> None:
    text = (ROOT / "scenarios" / "paper_n6_case2.toml").read_text()
    path = tmp_path / "s.toml"
    path.write_text(text + '\n[[faults]]\nkind = "servo_silent"\nat = 1.0\nservo = 3\nduration = 0.5\n')
    scenario = load_scenario(path).with_duration(2.0)
    with pytest.raises(ScenarioError, match=r"faults \['servo_silent'\] act on a Dynamixel chain"):
        run_lockstep(scenario, tmp_path, CAN6)
