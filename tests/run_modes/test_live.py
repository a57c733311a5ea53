"""Live steering end to end: the online reference's run against the table's, a head path streamed
over UDP into a running loop (and its faults), and the keyboard path of ``snake-hil drive``."""

from __future__ import annotations

import dataclasses
import json
import math
import socket

import numpy as np
import pytest

from snake_hil.cli import main
from snake_hil.cli.drive import drive, keyboard_scenario
from snake_hil.robot.io import InstantPacer
from snake_hil.robot.live import ScriptedKeys
from snake_hil.run_modes.kinematic import run_kinematic
from snake_hil.run_setup import prepare
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import load_scenario, scenario_from_dict
from snake_hil.wire.wiring import default_wiring
from tests.paths import SCENARIOS

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)


def test_online_reference_gives_the_tables_run(tmp_path) -> None:
    """Case 2 (mode decisions predict over the horizon) with the same serpenoid, table or online."""
    base = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(20.0)
    online = dataclasses.replace(base, reference=dataclasses.replace(base.reference, online=True))
    table_run = run_kinematic(base, tmp_path / "table")
    online_run = run_kinematic(online, tmp_path / "online")
    assert online_run.summary["modes_used"] == table_run.summary["modes_used"]
    assert online_run.summary["mode_switches"] == table_run.summary["mode_switches"] > 0
    columns, a = read_log(table_run.run_dir)
    _, b = read_log(online_run.run_dir)
    phi_d = [columns.index(f"phi_d_{i}") for i in range(1, 6)]
    assert np.abs(a[:, phi_d] - b[:, phi_d]).max() < 1e-6
    f = [columns.index(f"f_{i}") for i in range(1, 7)]
    assert np.abs(a[:, f] - b[:, f]).max() < 1e-6


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def live_scenario(port: int, duration: float, case: int = 1) -> object:
    return scenario_from_dict({
        "spec": 1, "name": "live_udp", "robot": {"n": 6},
        "reference": {"path": "live", "live_source": "udp", "live_listen": f"127.0.0.1:{port}"},
        "controller": {"case": case}, "run": {"duration": duration},
    }, "live_udp.toml")


def s_curve(setup, duration: float, speed: float = 0.01) -> list[dict]:
    """Targets every 0.25 s along a gentle S from where the body starts, at ``speed``."""
    assert setup.live is not None
    x, y = (float(v) for v in setup.live.path.points[-1])
    heading = setup.live.start_heading
    targets = []
    for k in range(1, int(duration / 0.25) + 1):
        t = 0.25 * k
        angle = heading - 0.8 * math.sin(speed * t / 0.25)  # turns right, then back left
        x += speed * 0.25 * math.cos(angle)
        y += speed * 0.25 * math.sin(angle)
        targets.append({"t": t, "x": x, "y": y})
    return targets


class Sender:
    """A UDP client sending the given datagrams at the first tick at or after each one's time."""

    def __init__(self, port: int, plan: list[tuple[float, bytes]]) -> None:
        self.port = port
        self.plan = sorted(plan, key=lambda item: item[0])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def __call__(self, t: float, out: object) -> None:
        while self.plan and self.plan[0][0] <= t + 1e-9:
            self.sock.sendto(self.plan.pop(0)[1], ("127.0.0.1", self.port))

    def close(self) -> None:
        self.sock.close()


def batches(targets: list[dict], size: int = 40) -> list[bytes]:
    return ["\n".join(json.dumps(t) for t in targets[i : i + size]).encode() for i in range(0, len(targets), size)]


def test_a_head_path_streamed_over_udp_is_followed_to_the_tail(tmp_path) -> None:
    port = free_port()
    scenario = live_scenario(port, 30.0)
    setup = prepare(scenario)
    targets = s_curve(setup, 32.0)
    # announced 1 s ahead, two batches a second, with a garbage datagram and a jump in between
    plan = [(max(0.0, b[0]["t"] - 1.5), data) for b, data in
            zip([targets[i : i + 2] for i in range(0, len(targets), 2)], batches(targets, 2), strict=True)]
    plan += [(5.0, b"not json"), (6.0, json.dumps({"t": 7.8, "x": 9.0, "y": 9.0}).encode())]  # after the last announced
    sender = Sender(port, plan)
    try:
        result = run_kinematic(scenario, tmp_path, progress=sender, setup=setup)
    finally:
        sender.close()
    summary = result.summary
    assert summary["completed"], summary["stop_detail"]
    assert summary["live_targets_rejected"] == {"garbage": 1, "jump": 1}
    assert summary["live_targets_accepted"] >= 115
    # the tail follows the streamed path (0.079 m measured; Case 1 on the serpenoid: 0.07 m in 20 s)
    assert max(summary["max_f"]) < 0.1
    columns, log = read_log(result.run_dir)
    head = log[-1, [columns.index("x_hd"), columns.index("y_hd")]]
    target = next(t for t in targets if t["t"] >= 30.0 - 1e-9)
    assert np.hypot(head[0] - target["x"], head[1] - target["y"]) < 0.003  # where the stream said, when
    events = read_events(result.run_dir)
    rejected = [e for e in events if e["event"] == "live_input_rejected"]
    assert [e["reason"] for e in rejected] == ["garbage", "jump"]
    faults = [(e["event"], e.get("fault")) for e in events if e["event"].startswith("fault_")]
    assert ("fault_detected", "live_path_rejected") in faults
    assert ("fault_recovered", "live_path_rejected") in faults


def test_a_silent_stream_holds_then_stops_the_robot_safely(tmp_path) -> None:
    port = free_port()
    scenario = live_scenario(port, 20.0)
    setup = prepare(scenario)
    targets = [t for t in s_curve(setup, 3.0) if t["t"] <= 3.0]
    sender = Sender(port, [(0.0, data) for data in batches(targets)])
    try:
        result = run_kinematic(scenario, tmp_path, progress=sender, setup=setup)
    finally:
        sender.close()
    summary = result.summary
    assert summary["stop_reason"] == "safe_stop"
    assert "live_path_silent" in summary["stop_detail"]
    # the head waited at the last path node (targets closer than live_spacing to it only kept the
    # stream alive) from about 2.5 s; silent after live_timeout (1 s), stopped safe_stop_after (0.5 s) later
    assert setup.live is not None
    waiting_from = setup.live.schedule.times[-1]
    assert 2.0 < waiting_from <= 3.0
    assert summary["duration_s"] == pytest.approx(waiting_from + 1.0 + 0.5, abs=0.05)
    events = read_events(result.run_dir)
    detected = next(e for e in events if e["event"] == "fault_detected")
    assert detected["fault"] == "live_path_silent"
    assert detected["t"] == pytest.approx(waiting_from + 1.0, abs=0.03)
    columns, log = read_log(result.run_dir)
    u = log[:, [columns.index(f"u_{i}") for i in range(1, 6)]]
    holding = log[:, columns.index("t")] > detected["t"] + 1e-9
    assert np.all(u[holding] == 0.0)  # held: the joints commanded to stop


def test_keyboard_drive_headless_with_scripted_keys(tmp_path, capsys) -> None:
    """What ``snake-hil drive`` runs -- the lockstep robot, the scenario's obstacles kept, the head's
    path from the keyboard -- with scripted keys and no GUI: turning left turns the body's path."""
    corridor = keyboard_scenario(load_scenario(SCENARIOS / "corridor_n6_case2.toml"))
    assert corridor.reference.path == "live"
    assert corridor.reference.live_source == "keyboard"
    assert corridor.obstacles[0].points is not None
    assert not corridor.obstacles[0].follow_reference
    assert corridor.plant.gui
    # the walls stay where they were: the same solids as the corridor that followed the serpenoid
    before = prepare(load_scenario(SCENARIOS / "corridor_n6_case2.toml")).obstacle_solids()
    after = prepare(corridor).obstacle_solids()
    assert abs(len(after) - len(before)) <= 4
    assert np.abs(np.array([[s.x, s.y] for s in after[:50]]) - np.array([[s.x, s.y] for s in before[:50]])).max() < 2e-3
    # the drive itself, out in the open (steering off the serpenoid would put the head into the walls)
    driven = keyboard_scenario(load_scenario(SCENARIOS / "physical_n6_case2.toml").with_duration(16.0), speed=0.01)
    headless = dataclasses.replace(driven, plant=dataclasses.replace(driven.plant, gui=False))
    keys = ScriptedKeys([(2.0, "left", "down"), (8.0, "left", "up")])
    status = drive(headless, default_wiring(6), tmp_path, no_plots=True, keys=keys, pacer=InstantPacer())
    assert status == 0
    printed = capsys.readouterr().out
    assert "arrow keys steer the head" in printed
    assert "completed" in printed
    run_dir = next(tmp_path.iterdir())
    columns, log = read_log(run_dir)
    theta_d = log[:, columns.index("theta_hd")]
    t = log[:, columns.index("t")]
    # the target turned left for 6 s at 4 1/m x 0.01 m/s = 0.04 rad/s; the head follows it
    # live_delay (1 s) later
    assert theta_d[t >= 15.9][0] - theta_d[t <= 2.5][-1] > 0.15
    f = log[:, [columns.index(f"f_{i}") for i in range(1, 7)]]
    assert f[:, -1].max() < 0.08  # the tail follows
    events = read_events(run_dir)
    assert next(e for e in events if e["event"] == "live_path")["source"] == "KeyboardSteering"
    assert not [e for e in events if e["event"] == "live_input_rejected"]  # its own targets are never refused


def test_drive_without_a_display_says_it_needs_one(monkeypatch, capsys) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    status = main(["drive", str(SCENARIOS / "corridor_n6_case2.toml")])
    assert status == 2
    err = capsys.readouterr().err
    assert "needs a display" in err
    assert "DISPLAY is not set" in err
    assert 'live_source = "udp"' in err


def test_a_pointer_in_the_mocap_stream_leads_the_head_in_lockstep(tmp_path) -> None:
    """The emulated NatNet stream carries a second rigid body moved along a gentle curve; the
    controller's NatNet client decodes it and the head follows it live_delay behind."""
    from snake_hil.run_modes.lockstep import run_lockstep

    heading = 1.0  # the serpenoid start's heading (nu(0) = alpha)
    s = np.linspace(0.0, 0.3, 31)
    angle = heading - 1.5 * s  # a left-to-right bend of radius 0.67 m
    points = np.stack([np.cumsum(np.cos(angle)) * 0.01, np.cumsum(np.sin(angle)) * 0.01], axis=1)
    points = np.vstack([[0.0, 0.0], points])
    scenario = scenario_from_dict({
        "spec": 1, "name": "live_pointer", "robot": {"n": 6},
        "reference": {"path": "live", "live_source": "natnet", "live_pointer_speed": 0.01,
                      "live_pointer_points": points.round(6).tolist()},
        "controller": {"case": 1}, "run": {"duration": 20.0, "yaw_command": "position"},
    }, "live_pointer.toml")
    result = run_lockstep(scenario, tmp_path, default_wiring(6))
    summary = result.summary
    assert summary["completed"], summary["stop_detail"]
    assert summary["live_targets_accepted"] >= 900  # one per mocap frame it saw move
    assert summary["live_path_nodes"] > 3000 + 15  # the start's serpenoid nodes, then one per 1 cm
    columns, log = read_log(result.run_dir)
    head_d = log[-1, [columns.index("x_hd"), columns.index("y_hd")]]
    from snake_hil.emulator.natnet.sources import ScriptedPointer

    pointer = ScriptedPointer.for_scenario(scenario)
    assert pointer is not None
    behind = pointer.planar(20.0 - 1.0 - 0.02)[:2]  # where the pointer was live_delay (and a tick) ago
    assert np.hypot(*(head_d - behind)) < 0.012  # within a node spacing (and the mocap noise)
    assert max(summary["max_f"]) < 0.1


def test_a_live_source_the_mode_cannot_have_is_refused_before_the_run(tmp_path, capsys) -> None:
    status = main(["run", str(SCENARIOS / "live_pointer_n6_case2.toml"), "--out", str(tmp_path)])
    assert status == 2
    assert 'live_source = "natnet" reads a pointer from the mocap stream' in capsys.readouterr().err
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        path = tmp_path / "udp.toml"
        path.write_text((SCENARIOS / "live_udp_n6_case2.toml").read_text().replace("127.0.0.1:1520",
                                                                                   f"127.0.0.1:{port}"))
        status = main(["run", str(path), "--out", str(tmp_path)])
    assert status == 2
    assert f"live_listen = '127.0.0.1:{port}': cannot listen there" in capsys.readouterr().err
    no_pointer = tmp_path / "no_pointer.toml"
    text = (SCENARIOS / "live_pointer_n6_case2.toml").read_text()
    start = text.index("live_pointer_points = [")
    no_pointer.write_text(text[:start] + text[text.index("\n]\n", start) + 3 :])
    assert main(["run", str(no_pointer), "--mode", "lockstep", "--out", str(tmp_path)]) == 2
    assert "the mocap emulator has no pointer to stream" in capsys.readouterr().err
    assert main(["sweep", str(SCENARIOS / "live_udp_n6_case2.toml"), "--seeds", "2", "--out", str(tmp_path)]) == 2
    assert "a sweep compares runs on a path known before they start" in capsys.readouterr().err
    assert not any(p.is_dir() for p in tmp_path.iterdir())  # no run folder: nothing started
