"""The robot on emulated CiA 402 drives in lockstep: the identical controller behind the canopen
client, repeatable, close to the same run on the Dynamixel chain; faults on the CAN wire detected
and handled by policy; the trace in either format and the bus load it adds up to."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import ScenarioError, load_scenario
from snake_hil.scenario.faults import FaultSpec
from snake_hil.wire.canopen.timing import message_duration
from snake_hil.wire.wiring import default_wiring, load_any_wiring
from tests.paths import ROOT

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)

CAN6 = load_any_wiring(ROOT / "bus" / "sim6_canopen.toml")
BASE = load_scenario(ROOT / "scenarios" / "paper_n6_case2.toml").with_duration(4.0)

# fault, extra fields, what the controller must detect (each, in order of detection), whether the run ends
CAN_CASES = [
    ("can_frame_drop", {}, ["bus_read", "node_lost"], False),
    # every try destroyed: each drive's error counter passes 255 on its first frame (32 error frames),
    # and it is bus-off until the fault ends; its heartbeat consumer has stopped it meanwhile
    ("can_corrupt", {}, ["bus_read", "node_lost", "watchdog_expired"], False),
    # one try in five destroyed: sent again at once, so nothing is missed -- only the error frames show
    ("can_corrupt", {"probability": 0.2}, [], False),
    # its time stood still while silent: back, it finds the controller's heartbeat overdue and stops
    ("can_node_silent", {"servo": 3}, ["bus_read", "node_lost", "watchdog_expired"], False),
    ("can_bus_off", {}, ["bus_read", "node_lost", "watchdog_expired"], False),
    ("can_bus_off", {"servo": 2}, ["bus_read", "node_lost", "watchdog_expired"], False),
    ("can_emcy_overload", {"servo": 2, "duration": None}, ["hardware_error"], True),
]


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
    with pytest.raises(ScenarioError, match=r"faults \['servo_silent'\] act on a Dynamixel chain, but .*sim6_canopen"):
        run_lockstep(scenario, tmp_path, CAN6)


@pytest.mark.parametrize(("kind", "extra", "detected", "stops"), CAN_CASES)
def test_a_fault_on_the_can_wire_is_detected_handled_and_logged(tmp_path: Path, kind: str, extra: dict,
                                                                detected: list[str], stops: bool) -> None:
    fault = FaultSpec(**{"kind": kind, "at": 1.5, "duration": 0.3, **extra})
    result = run_lockstep(dataclasses.replace(BASE.with_duration(2.4), faults=(fault,)), tmp_path, CAN6)
    events = read_events(result.run_dir)
    found = [e for e in events if e["event"] == "fault_detected"]
    assert [e["fault"] for e in found] == detected, [e["event"] for e in events]
    assert not found or 1.5 <= found[0]["t"] <= 1.5 + 0.06  # the first sign within a few ticks
    node = extra.get("servo")
    lost = next((e for e in found if e["fault"] == "node_lost"), None)
    if lost is not None:  # the drives' heartbeats (every 100 ms) missed for 3 periods
        assert lost["nodes"] == ([node] if node else [d.id for d in CAN6.servos])
        assert lost["t"] - 1.5 <= 0.3 + 0.04
    summary = result.summary
    if stops:  # the drive's EMCY: a safe stop at once, with the drive's error code
        assert summary["stop_reason"] == "safe_stop"
        assert found[0]["servos"] == {str(node): "0x2310"}
        assert found[0]["source"] == "EMCY"
        assert found[0]["t"] == 1.5
    else:  # back after the fault: everything recovers (drives stopped by their heartbeat consumer re-armed)
        assert summary["completed"], summary["stop_detail"]
        recovered = {e["fault"] for e in events if e["event"] == "fault_recovered"}
        assert recovered == set(detected)
    drives = [node] if node else [d.id for d in CAN6.servos]
    if kind == "can_bus_off":  # the error flags of each node going off, on the wire and in the client's count
        assert summary["can_error_frames"] == 32
    elif kind == "can_corrupt" and fault.probability == 1:
        assert summary["can_error_frames"] == 32 * len(drives)
    elif kind == "can_corrupt":  # 0.3 s: ~180 frames of the drives (TPDOs, heartbeats), 0.2 / 0.8 errors each
        assert 0.5 * 45 <= summary["can_error_frames"] <= 2 * 45
    else:
        assert summary["can_error_frames"] == 0
    # back from bus-off, each drive says so (EMCY 0x8140): a communication error, not a drive fault
    went_off = kind == "can_bus_off" or (kind == "can_corrupt" and fault.probability == 1)
    assert summary["can_communication_emcys"] == (len(drives) if went_off else 0)
    if kind == "can_corrupt" and fault.probability < 1:
        assert summary["bus_read_failures"] == 0
    _, data = read_log(result.run_dir)
    assert len(data) == summary["ticks"]
    assert events[-1]["event"] == "run_end"


def test_can_faults_are_refused_on_a_dynamixel_chain_and_must_name_a_node_of_the_wiring(tmp_path: Path) -> None:
    silent = dataclasses.replace(BASE, faults=(FaultSpec("can_node_silent", at=1.0, duration=0.5, servo=3),))
    with pytest.raises(ScenarioError, match=r"faults \['can_node_silent'\] act on a CANopen chain"):
        run_lockstep(silent, tmp_path, default_wiring(6))
    stranger = dataclasses.replace(BASE, faults=(FaultSpec("can_bus_off", at=1.0, duration=0.5, servo=42),))
    with pytest.raises(ScenarioError, match=r"servo\] = 42: no servo with this ID in .*sim6_canopen.toml"):
        run_lockstep(stranger, tmp_path, CAN6)


def test_a_blf_trace_and_the_bus_load_it_adds_up_to(tmp_path: Path) -> None:
    import can

    result = run_lockstep(BASE.with_duration(2.0), tmp_path, CAN6, can_trace="blf")
    assert not (result.run_dir / "bus.asc").exists()
    frames = list(can.LogReader(str(result.run_dir / "bus.blf")))
    summary = result.summary
    assert summary["completed"]
    assert len([f for f in frames if f.arbitration_id == 0x080]) >= summary["ticks"]
    assert all(f.is_rx for f in frames if 0x181 <= f.arbitration_id <= 0x1FF)
    # the summary's load: each control period's frames on a 1 Mbit/s wire; the trace's frames after
    # the set-up (from the first SYNC on) give the same figure, counted independently
    assert summary["can_bitrate"] == CAN6.bitrate == 1_000_000
    first_sync = next(k for k, f in enumerate(frames) if f.arbitration_id == 0x080)
    wire = sum(message_duration(f, CAN6.bitrate) for f in frames[first_sync:])
    periods = summary["ticks"]
    assert 0.02 < summary["can_bus_load_mean"] < 0.5
    assert summary["can_bus_load_mean"] == pytest.approx(wire / (periods * BASE.run.control_period), rel=0.15)
    assert summary["can_bus_load_mean"] <= summary["can_bus_load_peak"] < 1.0


@pytest.fixture(scope="module")
def one_second_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """A 1 s lockstep run on the CANopen drives, recorded (shared by the tests that only read it)."""
    return run_lockstep(BASE.with_duration(1.0), tmp_path_factory.mktemp("can1s"), CAN6)


def test_a_canopen_run_records_every_frame_decoded_in_run_mcap(one_second_run: Any,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    """run.mcap's /can/frames holds the frames of bus.asc, in its order and from the bus's opening,
    each decoded (SDO by the EDS, PDOs by the mapping the client set up); the Foxglove layout shows
    them, and every other topic it names is recorded."""
    import json
    import re

    import can

    from snake_hil.recording.mcap_run import RECORDING_NAME, read_can_frames

    result = one_second_run
    frames = read_can_frames(result.run_dir / RECORDING_NAME)
    traced = list(can.LogReader(str(result.run_dir / "bus.asc")))
    assert len(frames) == len(traced) == result.summary["can_frames"]
    assert [(f["cob_id"], f["bytes"], f["direction"]) for f in frames] == [
        (m.arbitration_id, bytes(m.data).hex(" "), "rx" if m.is_rx else "tx") for m in traced]
    assert frames[0]["t"] == 0.0
    first_sent = next(f for f in frames if f["direction"] == "tx")  # (a drive's boot-up may come first)
    assert first_sent["kind"] == "SDO request"
    kinds = {f["kind"] for f in frames}
    assert {"NMT", "SYNC", "SDO request", "SDO response", "TPDO1", "RPDO1", "heartbeat"} <= kinds
    tpdos = [f for f in frames if f["kind"] == "TPDO1"]
    running = [f for f in tpdos if 0.5 < f["t"] < 0.9]
    assert running
    assert all(f["state"] == "operation enabled" and "Position actual value" in f for f in running)
    last = {f["node"]: f["state"] for f in tpdos}  # the safe stop at the end: quick stop, then disable voltage
    assert last == {drive.id: "switch on disabled" for drive in CAN6.servos}
    writes = [f for f in frames if f["kind"] == "SDO request" and f["service"] == "initiate download"]
    assert any(f["object"] == "0x1017.0 Producer heartbeat time" and f["value"] == 100 for f in writes)
    # the layout: the CAN tab shows this topic; the Dynamixel packets are the other bus's
    from mcap.reader import make_reader

    with (result.run_dir / RECORDING_NAME).open("rb") as handle:
        summary = make_reader(handle).get_summary()
    assert summary is not None
    topics = {channel.topic for channel in summary.channels.values()}
    layout = json.loads((ROOT / "foxglove" / "snake_hil_run.json").read_text())
    named = set(re.findall(r'"(/[a-z_/]+)', json.dumps(layout["configById"])))
    assert "/can/frames" in named & topics
    assert named - topics == {"/dynamixel/packets"}
    # snake-hil trace prints them as a sniffer would: node 3's TPDO1s, the last the safe stop's
    from snake_hil.cli import main

    capsys.readouterr()
    assert main(["trace", str(result.run_dir), "--id", "3", "--instruction", "tpdo1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines
    assert all(" 0x183 node   3 TPDO1 " in line for line in lines)
    assert "state=switch on disabled" in lines[-1]


def test_a_lockstep_trace_is_stamped_on_the_runs_clock(one_second_run: Any) -> None:
    """Issue 30 item 11: a lockstep trace had wall-clock times (a 34.6 s gap after the set-up in
    the probe; a run faster than real time squeezed). Now each control tick's SYNC is at its run
    time k dt, the set-up within the first period, and the times never go back."""
    import can

    result = one_second_run
    frames = list(can.LogReader(str(result.run_dir / "bus.asc")))
    times = [f.timestamp - frames[0].timestamp for f in frames]
    assert all(a <= b for a, b in itertools.pairwise(times))
    dt = BASE.run.control_period
    syncs = [t for f, t in zip(frames, times, strict=True) if f.arbitration_id == 0x080]
    ticks = result.summary["ticks"]
    per_period = np.bincount(np.floor(np.array(syncs) / dt + 1e-9).astype(int), minlength=ticks)
    # one SYNC in each tick's period (the drives' heartbeats of the tick may come first); the
    # set-up's and tick 0's in the first period; the safe stop's at the run's end, ticks x dt
    assert list(per_period[1:ticks]) == [1] * (ticks - 1)
    assert per_period[0] > 1
    assert len(per_period) == ticks + 1
    assert ticks * dt <= times[-1] < (ticks + 1) * dt
