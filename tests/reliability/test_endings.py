"""Probe items 15 and 16: divergence is not completion, every ending has its own exit status, and
the smaller things a run should say before it starts."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from snake_hil.cli import EXIT_CODES, main
from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.run_modes.realtime import run_on_wire
from snake_hil.run_setup import prepare
from snake_hil.runs import read_events
from snake_hil.scenario import ScenarioError, load_scenario
from snake_hil.scenario.faults import FaultSpec
from snake_hil.wire.wiring import default_wiring
from tests.paths import SCENARIOS

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)


def strict_json(path: Path) -> dict:
    def refuse(constant: str) -> None:
        raise AssertionError(f"{path.name} holds {constant}: not valid JSON")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_a_diverging_run_stops_as_diverged_with_valid_json(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A plant whose state goes non-finite (the kinematic model, its head pose NaN from t = 1 s: the
    limits of the actuation stage keep even an unstable gain from running away, so the run mode of
    this test makes the divergence)."""
    from snake_hil import run_modes
    from snake_hil.loop import run_loop
    from snake_hil.run_modes.kinematic import KinematicRobot

    class DivergingPlant(KinematicRobot):
        def measure(self):  # type: ignore[no-untyped-def]
            w, phi, psi = super().measure()
            return (w * np.nan if self.ticks > 50 else w), phi, psi

        def apply(self, t, dt, out):  # type: ignore[no-untyped-def]
            self.ticks += 1
            super().apply(t, dt, out)

    def run(scenario, setup, options):  # type: ignore[no-untyped-def]
        plant = DivergingPlant(setup)
        plant.ticks = 0
        return run_loop(scenario, setup, plant, options.out, options.progress, options.record)

    mode = run_modes.RunMode("diverging", "a test's plant that diverges", run)
    monkeypatch.setitem(run_modes._MODES, "diverging", mode)
    code = main(["run", str(SCENARIOS / "paper_n6_case1.toml"), "--mode", "diverging", "--duration", "20",
                 "--out", str(tmp_path / "runs")])
    assert code == EXIT_CODES["diverged"] == 4  # today: "completed": true, then a TypeError in the report
    out = capsys.readouterr().out
    assert "stopped early (diverged: non-finite or runaway state" in out
    (folder,) = list((tmp_path / "runs").iterdir())
    summary = strict_json(folder / "summary.json")
    assert summary["completed"] is False
    assert summary["stop_reason"] == "diverged"
    assert summary["ticks"] < 20 * 50
    assert read_events(folder)[-1]["event"] == "run_end"


def test_an_unstable_gain_is_held_by_the_joint_limits(tmp_path: Path) -> None:
    """K = 1e6 diverged before the limits applied in the kinematic mode; now every joint rate is
    clipped to the speed limit and the run completes, the error bounded."""
    scenario = tmp_path / "unstable.toml"
    scenario.write_text((SCENARIOS / "paper_n6_case1.toml").read_text().replace("K = 2.0", "K = 1e6"))
    assert "K = 1e6" in scenario.read_text()
    code = main(["run", str(scenario), "--duration", "20", "--out", str(tmp_path / "runs"), "--no-plots"])
    assert code == 0
    (folder,) = list((tmp_path / "runs").iterdir())
    summary = strict_json(folder / "summary.json")
    assert summary["completed"] is True
    assert max(summary["max_f"]) < 1.0
    from snake_hil.runs import read_log

    columns, data = read_log(folder)
    phi = data[:, [columns.index(f"phi_{i}") for i in range(1, 6)]]
    assert np.abs(np.diff(phi, axis=0)).max() <= 3.0 * 0.02 + 1e-8  # 3 rad/s x 20 ms (the log has 9 digits)


def test_a_safe_stop_has_its_own_exit_status(tmp_path: Path) -> None:
    scenario = tmp_path / "lost.toml"
    scenario.write_text((SCENARIOS / "paper_n6_case2.toml").read_text()
                        + '\n[[faults]]\nkind = "mocap_lost"\nat = 1.0\n')
    code = main(["run", str(scenario), "--mode", "lockstep", "--duration", "3", "--no-plots",
                 "--out", str(tmp_path / "runs")])
    assert code == EXIT_CODES["safe_stop"] == 3  # today: 130, the same as Ctrl-C
    assert len(set(EXIT_CODES.values())) == len(EXIT_CODES)


def test_the_exit_statuses_are_documented(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    statuses = ("0 completed", "3 safe stop", "4 diverged", "5 the safe stop could not", "130 Ctrl-C", "143 SIGTERM")
    for status in statuses:
        assert status in " ".join(text.split())


def test_a_fault_on_a_servo_that_is_not_on_the_bus_is_refused(tmp_path: Path) -> None:
    base = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(2.0)
    with pytest.raises(ValueError, match=r"must be a servo ID 0\.\.252"):
        FaultSpec("servo_silent", at=1.0, duration=1.0, servo=999)
    scenario = dataclasses.replace(base, faults=(FaultSpec("servo_silent", at=1.0, duration=1.0, servo=42),))
    with pytest.raises(ScenarioError, match=r"faults #1 servo\] = 42: no servo with this ID in .*IDs \[1, 2,"):
        run_lockstep(scenario, tmp_path, default_wiring(scenario.robot.n))
    assert not list(tmp_path.iterdir())  # refused before anything started


def test_a_robot_left_in_another_posture_is_reported_before_it_moves(chain_and_mocap, tmp_path: Path,
                                                                    caplog: pytest.LogCaptureFixture) -> None:
    bus, servos, server = chain_and_mocap()
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(0.5)
    setup = prepare(scenario)
    phi_d = setup.reference.sample(0.0).phi_d
    left = phi_d + np.array([0.0, 0.0, 0.4, 0.0, 0.0])  # where a previous run left yaw3
    for i, angle in enumerate(left, start=1):
        servos[i]._position = float(angle)
    result = run_on_wire(scenario, tmp_path, bus.port, f"127.0.0.1:{server.command_port}", bus.wiring,
                             setup=setup)
    events = read_events(result.run_dir)
    mismatch = next(e for e in events if e["event"] == "start_posture_mismatch")
    assert mismatch["worst_joint"] == "yaw3"
    assert mismatch["deviation_rad"] == pytest.approx(0.4, abs=0.01)
    assert re.search(r"starts 0\.40\d rad from the scenario's initial posture at yaw3 \(1 of 5", caplog.text)
    for i, angle in enumerate(phi_d, start=1):  # and from the right posture, nothing is said
        servos[i]._position = float(angle)
    caplog.clear()
    again = run_on_wire(scenario, tmp_path, bus.port, f"127.0.0.1:{server.command_port}", bus.wiring,
                            setup=setup)
    assert not any(e["event"] == "start_posture_mismatch" for e in read_events(again.run_dir))
