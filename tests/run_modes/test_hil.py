"""End to end: real-time HIL across processes, lockstep in one process, Ctrl-C safe stop."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from snake_hil.cli import main
from snake_hil.runs import read_events, read_log
from tests.paths import ROOT, SCENARIOS

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)


def check_run(folder: Path, seconds: float) -> dict:
    summary = json.loads((folder / "summary.json").read_text())
    columns, data = read_log(folder)
    ticks = round(seconds * 50)
    assert summary["completed"] is True
    assert len(data) == summary["ticks"] == ticks  # a row for every tick
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.02, atol=1e-9)
    f1 = data[:, columns.index("f_1")]
    assert f1.max() < 0.03  # the head error stays bounded
    sigma = data[:, columns.index("sigma")]
    assert len(set(sigma.tolist())) >= 2  # case 2 switches modes
    assert any(e["event"] == "mode_switch" for e in read_events(folder))
    return summary


def assert_paced(summary: dict) -> None:
    """The loop ran on the wall clock at its rate, never ahead of it, and counted what it missed: how
    close to 50 Hz it kept on this machine is a figure for benchmarks, not a test (the machine is shared)."""
    assert summary["realtime_factor"] <= 1.02  # never faster than the wall clock
    assert 0 < summary["loop_hz"] <= 1.02 * summary["control_rate_hz"]
    assert 0 <= summary["deadline_misses"] <= summary["ticks"]
    assert summary["ticks"] == round(summary["duration_s"] * summary["control_rate_hz"])


def test_realtime_hil_across_processes(tmp_path: Path) -> None:
    code = main(["hil", str(SCENARIOS / "paper_n6_case2.toml"), "--duration", "12", "--out", str(tmp_path),
                 "--no-plots"])
    assert code == 0
    (folder,) = list(tmp_path.iterdir())
    summary = check_run(folder, 12)
    assert summary["mode"] == "realtime"
    # the plant process's ground truth, on the run's time axis, beside the controller's log
    from snake_hil.ground_truth import read_ground_truth

    _, truth = read_ground_truth(folder)
    assert abs(len(truth) - summary["ticks"]) <= 3
    assert 0 <= truth[0, 0] < 0.03
    assert truth[-1, 0] == pytest.approx(12.0, abs=0.05)
    assert 0 <= summary["lift_mismatch_fraction"] <= 1
    assert summary["sideslip_mean"] is not None
    assert_paced(summary)
    # a sync read that times out is retried on the next tick (the safety policy): counted, never more than one a tick
    assert 0 <= summary["bus_read_failures"] <= summary["ticks"]
    # on the wall clock every decision is started ahead in a worker, by the lead measured before
    # the clock started (decision_lead = "auto"), and applied at t_k
    assert summary["decision_timing"] == "ahead"
    lead, probe = summary["decision_lead_s"], summary["decision_probe_s"]
    assert probe > 0
    assert lead == pytest.approx(math.ceil(max(0.1, 2.5 * probe + 0.04) / 0.02 - 1e-9) * 0.02)
    decisions = [e for e in read_events(folder) if e["event"] in ("mode_switch", "mode_kept")]
    assert [e["t"] for e in decisions] == pytest.approx([0.0, 2.0, 4.0, 6.0, 8.0, 10.0], abs=1e-9)
    assert all(e["decided"] == "ahead" and len(e["predicted_cost"]) == summary["mode_count"] for e in decisions)
    assert decisions[0]["started_t"] == 0.0  # made before the clock started, the robot at rest
    for event in decisions[1:]:
        assert event["started_t"] == pytest.approx(event["t"] - lead, abs=1e-9)
        # the model predicted the measured state at t_k to within what the lead's physics drift gives
        assert event["prediction_error"]["head_m"] < 0.01


def test_realtime_hil_on_canopen_drives_across_processes(tmp_path: Path) -> None:
    """The plant process serves CiA 402 drives on a loopback udp_multicast group of its own, paced
    to the wire's bitrate; the controller's canopen client drives them from this process, and a
    drive that goes bus-off for 0.4 s in the plant process is lost, stopped and re-armed (node lost
    takes 0.3 s of missed heartbeats counted in ticks: 0.4 s leaves room for a slow loop)."""
    scenario = tmp_path / "bus_off.toml"
    scenario.write_text((SCENARIOS / "paper_n6_case2.toml").read_text()
                        + '\n[[faults]]\nkind = "can_bus_off"\nservo = 2\nat = 4.0\nduration = 0.4\n')
    code = main(["hil", str(scenario), "--bus", str(ROOT / "bus" / "sim6_canopen.toml"),
                 "--duration", "7", "--out", str(tmp_path / "runs"), "--no-plots"])
    assert code == 0
    (folder,) = list((tmp_path / "runs").iterdir())
    summary = check_run(folder, 7)
    events = read_events(folder)
    detected = [e for e in events if e["event"] == "fault_detected"]
    recovered = {e["fault"] for e in events if e["event"] == "fault_recovered"}
    # (a loaded machine may add a stale mocap frame or two: those are not this test's)
    assert {"bus_read", "node_lost", "watchdog_expired"} <= {e["fault"] for e in detected} == recovered
    assert next(e for e in detected if e["fault"] == "node_lost")["nodes"] == [2]
    # the plant's fault counts from the run's t = 0, which the controller tells it: not from the
    # plant's own start (a start-up of 4 s on a loaded machine put the bus-off inside the set-up)
    lost_at = next(e for e in detected if e["fault"] == "node_lost")["t"]  # 3 heartbeats after the bus-off
    assert 4.0 < lost_at <= 4.0 + 1.0
    assert summary["can_error_frames"] == 32  # the drive's error flags before it went bus-off
    assert summary["can_communication_emcys"] == 1  # and its EMCY 0x8140 when it was back
    assert 0 < summary["can_bus_load_mean"] <= summary["can_bus_load_peak"] < 1
    assert (summary["mode"], summary["protocol"]) == ("realtime", "canopen")
    assert_paced(summary)
    # a missing TPDO (none within 0.6 control periods) is retried on the next tick (the safety policy):
    # counted, at most one a tick. How many depends on the machine's load, not on the code: 0 of 300
    # alone, 9-25 of 300 in loaded suites, 59 of 350 with two CPU hogs (the drives' thread shares the
    # plant process with the physics); the bus-off itself adds up to 20
    assert 0 < summary["bus_read_failures"] <= summary["ticks"]
    # tracking through the faults: 17-27 mm on rigid tyres without backlash; the default plant's
    # creeping tyres and gear play add a few millimetres (32 mm measured)
    assert max(summary["max_f"]) < 0.04


def test_lockstep_runs_the_same_controller_on_its_own_time(tmp_path: Path) -> None:
    code = main(["hil", str(SCENARIOS / "paper_n6_case2.toml"), "--mode", "lockstep", "--duration", "12",
                 "--out", str(tmp_path), "--no-plots"])
    assert code == 0
    (folder,) = list(tmp_path.iterdir())
    summary = check_run(folder, 12)
    assert summary["mode"] == "lockstep"
    # time stops while the controller and the plant compute: no deadline, a decision made at its switch
    # (how much faster than real time it runs is a figure of benchmarks/lockstep.py)
    assert summary["deadline_misses"] == 0
    assert summary["decision_timing"] == "at_switch"
    assert summary["ticks"] == 600


def test_ctrl_c_stops_the_robot_and_leaves_a_complete_folder(tmp_path: Path) -> None:
    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
    from snake_hil.emulator.natnet.sources import ScriptedPose
    from snake_hil.run_modes.realtime import run_on_wire
    from snake_hil.run_setup import prepare
    from snake_hil.scenario import load_scenario
    from snake_hil.wire.wiring import default_wiring

    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(5.0)
    setup = prepare(scenario)
    pose = ScriptedPose("static")
    pose.set_pose(setup.reference.sample(0.0).w_d)
    with EmulatedBus(default_wiring(6)) as bus, NatNetServer(MocapConfig(command_port=0, data_port=0), pose) as server:

        def interrupt(t: float, _out: object) -> None:
            if t >= 1.0:
                assert all(bus.read_register(i, "Torque Enable") == 1 for i in range(1, 11))
                raise KeyboardInterrupt

        result = run_on_wire(scenario, tmp_path, bus.port, f"127.0.0.1:{server.command_port}",
                                 default_wiring(6), progress=interrupt, setup=setup)
        assert all(bus.read_register(i, "Torque Enable") == 0 for i in range(1, 11))  # safe stop
        assert all(bus.read_register(i, "Goal Velocity") == 0 for i in range(6, 11))
    summary = result.summary
    assert summary["completed"] is False
    assert summary["stop_reason"] == "interrupted"
    _, data = read_log(result.run_dir)
    assert len(data) == summary["ticks"] == 51
    assert read_events(result.run_dir)[-1]["event"] == "run_end"


def test_compare_prints_both_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for case in (1, 2):
        assert main(["run", str(SCENARIOS / f"paper_n6_case{case}.toml"), "--duration", "2", "--no-plots",
                     "--out", str(tmp_path / str(case))]) == 0
    (a,) = list((tmp_path / "1").iterdir())
    (b,) = list((tmp_path / "2").iterdir())
    capsys.readouterr()
    assert main(["compare", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert out.count("max ") == 12
    assert "worst" in out


def test_realtime_faults_act_in_the_plant_process(tmp_path: Path) -> None:
    scenario = tmp_path / "faults.toml"
    scenario.write_text((SCENARIOS / "paper_n6_case2.toml").read_text() + """
[[faults]]
kind = "bus_blackout"
at = 4.0
duration = 0.3

[[faults]]
kind = "mocap_dropout"
at = 6.0
duration = 0.3
""")
    code = main(["hil", str(scenario), "--duration", "8", "--out", str(tmp_path / "runs"), "--no-plots"])
    assert code == 0
    (folder,) = list((tmp_path / "runs").iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["completed"]
    detected = {e["fault"] for e in read_events(folder) if e["event"] == "fault_detected"}
    recovered = {e["fault"] for e in read_events(folder) if e["event"] == "fault_recovered"}
    assert detected == recovered == {"bus_read", "watchdog_expired", "mocap_stale"}
    _, data = read_log(folder)
    assert len(data) == summary["ticks"] == 400
