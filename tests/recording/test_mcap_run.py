"""run.mcap read back with the mcap reader: its channels and schemas, a message per tick, the
events, the URDF, and the Dynamixel packets byte for byte as they crossed the port."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from snake_hil.cli import main
from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.ports import in_process_url
from snake_hil.model.geometry import ChainGeometry
from snake_hil.recording.mcap_run import RECORDING_NAME, RunRecording, read_packets
from snake_hil.recording.packets import PacketStream
from snake_hil.recording.recorder import RecorderProcess
from snake_hil.robot.chain import JointCommand
from snake_hil.robot.dynamixel import DynamixelChain
from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import load_scenario
from snake_hil.wire.dynamixel.protocol import encode_instruction1, encode_instruction2, encode_status1
from snake_hil.wire.wiring import default_wiring
from tests.paths import SCENARIOS


def _read(path: Path) -> tuple[dict[str, tuple[str, str, str]], dict[str, list[tuple[int, bytes]]], list]:
    """(topic -> (schema name, schema encoding, message encoding), topic -> [(log time, data)], attachments)."""
    from mcap.reader import make_reader

    with path.open("rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                              c.message_encoding) for c in summary.channels.values()}
        messages: dict[str, list[tuple[int, bytes]]] = {topic: [] for topic in channels}
        for _, channel, message in reader.iter_messages():
            messages[channel.topic].append((message.log_time, message.data))
        attachments = list(reader.iter_attachments())
    return channels, messages, attachments


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory: pytest.TempPathFactory):
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(2.0)
    return run_lockstep(scenario, tmp_path_factory.mktemp("runs"), default_wiring(6))


def test_a_lockstep_run_records_the_robot_the_controller_and_its_events(lockstep_run) -> None:
    path = Path(lockstep_run.run_dir) / RECORDING_NAME
    channels, messages, attachments = _read(path)
    assert channels == {
        "/tf": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
        "/tf_static": ("foxglove.FrameTransforms", "protobuf", "protobuf"),
        "/scene/reference": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
        "/scene/head_path": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
        "/scene/tracked_points": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
        "/log": ("foxglove.Log", "protobuf", "protobuf"),
        "/tracking": ("snake_hil.Tracking", "jsonschema", "json"),
        "/dynamixel/packets": ("snake_hil.DynamixelPackets", "jsonschema", "json"),
        "/robot_description": ("snake_hil.RobotDescription", "jsonschema", "json"),
    }
    ticks = lockstep_run.summary["ticks"]
    assert len(messages["/tf"]) == len(messages["/tracking"]) == ticks
    assert len(messages["/scene/reference"]) == len(messages["/tf_static"]) == 1  # once each
    assert len(messages["/scene/tracked_points"]) == (ticks + 4) // 5  # every 5th tick
    assert len(messages["/scene/head_path"]) == 2  # every second of the 2 s run (from the second tick on)
    # the events as log messages, a mode decision with the details of its events.jsonl line
    switch = next(data for _, data in messages["/log"] if b"mode_switch" in data)
    assert b'"predicted_cost":' in switch
    assert b'"admissible":' in switch
    # one log message per line of events.jsonl, in order
    events = read_events(lockstep_run.run_dir)
    assert len(messages["/log"]) == len(events)
    for (_, data), event in zip(messages["/log"], events, strict=True):
        assert event["event"].encode() in data
    # the controller's view, tick by tick, as in log.csv; each tick 20 ms apart on the run's time
    columns, rows = read_log(lockstep_run.run_dir)
    tracking = [json.loads(data) for _, data in messages["/tracking"]]
    f_columns = [columns.index(f"f_{i}") for i in range(1, 7)]
    np.testing.assert_allclose([r["f"] for r in tracking], rows[:, f_columns], rtol=1e-6, atol=1e-9)
    assert [r["sigma"] for r in tracking] == [int(s) for s in rows[:, columns.index("sigma")]]
    stamps = np.diff([stamp for stamp, _ in messages["/tracking"]])
    assert np.all(stamps == 20_000_000)
    # the URDF the plant ran, as an attachment
    (urdf,) = attachments
    assert urdf.name == "snake6.urdf"
    assert urdf.data.startswith(b'<?xml version="1.0"?>')
    assert b'<joint name="yaw5"' in urdf.data
    ((_, description),) = messages["/robot_description"]
    assert json.loads(description)["data"].encode() == urdf.data


def _decoded(path: Path, topic: str) -> list:
    """The protobuf messages of ``topic``, decoded with the schema recorded in the file."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    with path.open("rb") as handle:
        reader = make_reader(handle)
        out, cls = [], None
        for schema, _, message in reader.iter_messages(topics=[topic]):
            if cls is None:
                pool = descriptor_pool.DescriptorPool()
                for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(file)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            out.append(cls.FromString(message.data))
    return out


def _urdf_joints(urdf: bytes) -> dict[tuple[str, str], tuple[str, tuple[float, ...]]]:
    """(parent, child) -> (joint name, origin xyz) of a URDF."""
    import xml.etree.ElementTree as ET

    joints = {}
    for joint in ET.fromstring(urdf).iter("joint"):
        xyz = tuple(float(v) for v in joint.find("origin").get("xyz").split())
        joints[(joint.find("parent").get("link"), joint.find("child").get("link"))] = (joint.get("name"), xyz)
    return joints


def _check_joints(transforms: list, joints: dict, phi: np.ndarray, psi: np.ndarray, tolerance: float) -> None:
    """Every yaw and pitch transform at its URDF origin, turned by phi_i about z or psi_k about y."""
    import math

    for transform in transforms:
        name, xyz = joints[(transform.parent_frame_id, transform.child_frame_id)]
        assert (transform.translation.x, transform.translation.y, transform.translation.z) == pytest.approx(xyz)
        q = transform.rotation
        if name.startswith("yaw"):  # yaw i turns link i+1 by phi_i
            assert 2 * math.atan2(q.z, q.w) == pytest.approx(phi[int(name[3:]) - 1], abs=tolerance)
        else:  # pitch k (links 2..n) by psi_{k-1}
            assert name.startswith("pitch")
            assert 2 * math.atan2(q.y, q.w) == pytest.approx(psi[int(name[5:]) - 2], abs=tolerance)


def test_the_transforms_are_the_plants_truth_on_the_urdf_tree(lockstep_run) -> None:
    import math

    path = Path(lockstep_run.run_dir) / RECORDING_NAME
    _, _, attachments = _read(path)
    joints = _urdf_joints(attachments[0].data)
    transforms = _decoded(path, "/tf")
    (static,) = _decoded(path, "/tf_static")
    wheels = {pair for pair, (name, _) in joints.items() if name.startswith("wheel")}
    assert {(t.parent_frame_id, t.child_frame_id) for t in static.transforms} == wheels  # the wheels, once
    last = transforms[-1]
    pairs = [(t.parent_frame_id, t.child_frame_id) for t in last.transforms]
    assert pairs[:2] == [("world", "link1"), ("world", "head_measured")]
    moving = {pair for pair, (name, _) in joints.items() if not name.startswith("wheel")}
    assert set(pairs[2:]) == moving  # then every tick the joints that move: yaw and pitch
    columns, rows = read_log(lockstep_run.run_dir)
    row = rows[-1]
    measured = last.transforms[1]  # what the controller saw: exactly the log's w
    assert (measured.translation.x, measured.translation.y) == pytest.approx(
        (row[columns.index("x_h")], row[columns.index("y_h")]), rel=1e-8)  # log.csv has 9 digits
    assert 2 * math.atan2(measured.rotation.z, measured.rotation.w) == pytest.approx(row[columns.index("theta_h")])
    # the plant's truth: the head's frame in 3D (standing on its wheels), near what the mocap measured
    head = last.transforms[0]
    assert head.translation.z == pytest.approx(0.025, abs=0.005)  # the wheels' radius
    assert math.hypot(head.translation.x - measured.translation.x,
                      head.translation.y - measured.translation.y) < 0.005
    q = head.rotation
    assert math.hypot(q.x, q.y, q.z, q.w) == pytest.approx(1.0)
    # the true joint angles: within the servos' resolution (and a tick's motion) of the measured ones
    phi = row[[columns.index(f"phi_{i}") for i in range(1, 6)]]
    psi = row[[columns.index(f"psi_{k}") for k in range(1, 6)]]
    _check_joints(last.transforms[2:], joints, phi, psi, tolerance=0.02)
    true_phi = [2 * math.atan2(t.rotation.z, t.rotation.w) for t in last.transforms[2:] if t.rotation.z]
    assert not np.array_equal(true_phi, phi)  # not the measured values: the plant's own


def test_tracking_has_the_ground_truths_wheel_loads_and_slip(lockstep_run) -> None:
    from snake_hil.ground_truth import read_ground_truth

    _, messages, _ = _read(Path(lockstep_run.run_dir) / RECORDING_NAME)
    records = [json.loads(data) for _, data in messages["/tracking"]]
    plant = [{"t": record["t"], **record["plant"]} for record in records]
    columns, rows = read_ground_truth(lockstep_run.run_dir)
    assert len(plant) == len(rows)  # one row of plant.csv per tick, the same state
    links = range(2, 7)
    for key, column in (("load", "load"), ("slip", "slip"), ("forward", "fwd")):
        np.testing.assert_allclose([r[key] for r in plant], rows[:, [columns.index(f"{column}_{i}") for i in links]],
                                   rtol=1e-5, atol=1e-9)
    assert [r["touching"] for r in plant] == rows[:, [columns.index(f"touch_{i}") for i in links]].astype(int).tolist()
    assert [r["t"] for r in plant] == pytest.approx(rows[:, 0].tolist())
    assert all(len(r["head"]) == 3 for r in plant)


def test_a_run_without_a_plant_records_the_measured_state(tmp_path: Path) -> None:
    import math

    from snake_hil.run_modes.kinematic import run_kinematic

    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(0.5)
    result = run_kinematic(scenario, tmp_path)
    path = Path(result.run_dir) / RECORDING_NAME
    channels, messages, attachments = _read(path)
    assert "/dynamixel/packets" not in channels  # no chain
    assert all("plant" not in json.loads(data) for _, data in messages["/tracking"])  # no ground truth to show
    last = _decoded(path, "/tf")[-1]
    assert (last.transforms[0].parent_frame_id, last.transforms[0].child_frame_id) == ("world", "link1")
    columns, rows = read_log(result.run_dir)
    row = rows[-1]
    head = last.transforms[0]
    assert (head.translation.x, head.translation.y, head.translation.z) == pytest.approx(
        (row[columns.index("x_h")], row[columns.index("y_h")], 0.025))  # on its wheels' axles
    assert 2 * math.atan2(head.rotation.z, head.rotation.w) == pytest.approx(row[columns.index("theta_h")])
    phi = row[[columns.index(f"phi_{i}") for i in range(1, 6)]]
    psi = row[[columns.index(f"psi_{k}") for k in range(1, 6)]]
    _check_joints(last.transforms[1:], _urdf_joints(attachments[0].data), phi, psi, tolerance=1e-7)


@pytest.mark.parametrize("transport", ["in-process", "pty"])
def test_every_packet_is_recorded_byte_for_byte_and_decoded(tmp_path: Path, transport: str) -> None:
    """What the servos' end of the wire received and sent, against the recording of the chain
    client's port -- on the in-process port, and on the emulator's pty through the SDK's own
    serial port handler. The chain keeps its port's bytes from its opening (the model check comes
    before a run's recording)."""
    bus = EmulatedBus(default_wiring(6))
    crossed = {"tx": bytearray(), "rx": bytearray()}
    receive = bus.chain.receive

    def device_side(data: bytes, now: float, expire: bool = True):  # what the servos' end of the wire sees
        crossed["tx"].extend(data)
        replies = receive(data, now, expire)
        for reply in replies:
            crossed["rx"].extend(reply.data)
        return replies

    bus.chain.receive = device_side  # type: ignore[method-assign]
    if transport == "pty":
        bus.start()
        url = bus.port
    else:
        url = in_process_url(bus.chain, VirtualClock(), 1_000_000)
    chain = DynamixelChain(bus.wiring, url, 6)
    path = tmp_path / "packets.mcap"
    recording = RunRecording(path, ChainGeometry(6))
    try:
        chain.open(keep_startup=True)
        chain.check()  # pings, kept
        chain.tap(recording.pieces.append)  # the kept bytes first, then the rest as they cross
        reading = chain.start()  # set-up writes, torque on, a sync read
        assert reading.ok
        chain.write(JointCommand(np.full(5, 0.1), np.zeros(5), chain.last_reading.phi, 0.02))  # sync write of goals
        chain.stop()
        chain.hardware_errors()  # sync read of one byte
    finally:
        chain.close()
        recording.close()
        bus.stop()
    packets = read_packets(path)
    for direction in ("tx", "rx"):
        recorded = b"".join(bytes.fromhex(p["bytes"]) for p in packets if p["direction"] == direction)
        assert recorded == bytes(crossed[direction])
    kinds = [p["kind"] for p in packets if p["direction"] == "tx"]
    assert kinds[:10] == ["PING"] * 10
    sync_read = next(p for p in packets if p["kind"] == "SYNC_READ")  # Present Position of every servo
    assert (sync_read["address"], sync_read["length"], sync_read["ids"]) == (132, 4, list(range(1, 11)))
    goals = [p for p in packets if p["kind"] == "BULK_WRITE"][-1]  # the last goals: the stop's zeros
    assert goals["servos"] == {str(i): {"address": 104, "value": 0} for i in range(1, 11)}  # Goal Velocity
    torque_on = [p for p in packets if p["kind"] == "WRITE" and p["address"] == 64 and p["value"] == 1]
    assert sorted(p["id"] for p in torque_on) == list(range(1, 11))  # Torque Enable, each servo
    statuses = [p for p in packets if p["direction"] == "rx"]
    assert statuses
    assert all(p["kind"] == "STATUS" and p["error"] == 0 for p in statuses)


def test_the_decoder_reads_each_instruction_and_flags_a_bad_packet() -> None:
    stream = PacketStream(2)
    write = encode_instruction2(3, 0x03, bytes([116, 0]) + (1000).to_bytes(4, "little"))
    sync_write = encode_instruction2(0xFE, 0x83, bytes([116, 0, 4, 0]) + bytes([1]) + (5).to_bytes(4, "little")
                                     + bytes([2]) + (7).to_bytes(4, "little"))
    damaged = bytearray(write)
    damaged[-1] ^= 0xFF
    records = stream.feed(1.5, "tx", write + sync_write[:5])  # a packet cut across two reads
    records += stream.feed(1.5, "tx", sync_write[5:] + bytes(damaged))
    assert [(r.kind, r.fields) for r in records] == [
        ("WRITE", {"address": 116, "value": 1000}),
        ("SYNC_WRITE", {"address": 116, "length": 4, "values": {"1": 5, "2": 7}}),
        ("BAD", {"reason": "CRC mismatch"}),
    ]
    assert records[0].line().startswith("  1.500000 tx id   3 WRITE")
    with pytest.raises(ValueError, match="direction must be 'tx' or 'rx'"):
        stream.feed(0.0, "up", b"")
    # Protocol 1.0 frames a status like an instruction: its direction says which it is
    old = PacketStream(1)
    (read,) = old.feed(0.0, "tx", encode_instruction1(4, 0x02, bytes([36, 2])))
    (status,) = old.feed(0.0, "rx", encode_status1(4, 0x02, bytes([0x10, 0x02])))
    assert (read.kind, read.fields) == ("READ", {"address": 36, "length": 2})
    assert (status.kind, status.fields) == ("STATUS", {"error": 2, "params": "10 02"})


def test_snake_hil_trace_prints_the_packets_of_a_run(lockstep_run, capsys: pytest.CaptureFixture[str],
                                                       tmp_path: Path) -> None:
    assert main(["trace", str(lockstep_run.run_dir), "--id", "3", "--instruction", "WRITE", "--limit", "3"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert len(lines) == 3
    assert all(" id   3 " in line for line in lines)
    assert " WRITE " in lines[0]
    assert " address=64 (Torque Enable) value=0 " in "\n".join(lines)  # by the register's name
    assert "3 of " in captured.err
    assert main(["trace", str(tmp_path)]) == 2
    assert "no run.mcap" in capsys.readouterr().err
    (tmp_path / "bad.mcap").write_bytes(b"not an mcap file")
    assert main(["trace", str(tmp_path / "bad.mcap")]) == 2
    assert "not a readable MCAP recording" in capsys.readouterr().err
    assert main(["trace", str(lockstep_run.run_dir), "--instruction", "JUMP"]) == 2
    assert "--instruction JUMP: not an instruction" in capsys.readouterr().err


def test_the_foxglove_layout_shows_what_a_recording_has(lockstep_run) -> None:
    import re

    from tests.paths import ROOT

    layout = json.loads((ROOT / "foxglove" / "snake_hil_run.json").read_text())
    panels = layout["configById"]

    def leaves(node: Any) -> list[str]:
        if not isinstance(node, str):
            return leaves(node["first"]) + leaves(node["second"])
        tabs = panels[node].get("tabs") if node.startswith("Tab!") else None  # a tab panel holds layouts
        return [node] + [leaf for tab in tabs or [] for leaf in leaves(tab["layout"])]

    assert sorted(leaves(layout["layout"])) == sorted(panels)  # every panel placed, none missing
    channels, messages, _ = _read(Path(lockstep_run.run_dir) / RECORDING_NAME)
    text = json.dumps(panels)
    topics = set(re.findall(r'"(/[a-z_/]+)', text))
    assert topics - set(channels) == {"/can/frames"}  # the other bus's tab (a CAN run has it)
    first = json.loads(messages["/tracking"][0][1])
    plotted = re.findall(r"/tracking\.([a-z_.]+)(?:\[(\d+)\])?", text)
    assert {path for path, _ in plotted} >= {"f", "sigma", "plant.load", "plant.slip"}
    for path, index in plotted:  # every plotted field is in the messages, each index too
        value: Any = first
        for key in path.split("."):
            value = value[key]
        if index:
            assert int(index) < len(value)
    assert len(first["f"]) == 6


@pytest.mark.parametrize("recorder", ["process", "in-process"])
@pytest.mark.parametrize("step", ["at", "tick"])
def test_a_recording_that_fails_costs_the_run_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                      caplog: pytest.LogCaptureFixture, step: str,
                                                      recorder: str) -> None:
    """A full disk under run.mcap, at a tick's start (its packets) or in its tick, with the recorder
    process or the run writing the file itself: the recording stops, the run and its log go on to
    the end, and the port is no longer tapped."""
    import snake_hil.loop

    kind = RunRecording if recorder == "in-process" else RecorderProcess
    monkeypatch.setattr(snake_hil.loop, "RECORD_IN_PROCESS", recorder == "in-process")
    real = getattr(kind, step)

    def full_disk(self: Any, t: float, *args: object) -> None:
        if t >= 0.5:
            raise OSError(28, "No space left on device")
        real(self, t, *args)

    monkeypatch.setattr(kind, step, full_disk)
    tapped: list[DynamixelChain] = []
    real_tap = DynamixelChain.tap

    def tap(self: DynamixelChain, sink: object) -> None:
        tapped.append(self)
        real_tap(self, sink)  # type: ignore[arg-type]

    monkeypatch.setattr(DynamixelChain, "tap", tap)
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(1.0)
    result = run_lockstep(scenario, tmp_path, default_wiring(6))
    assert result.summary["completed"]
    _, rows = read_log(result.run_dir)
    assert len(rows) == result.summary["ticks"] == 50
    assert "t = 0.500 s could not be recorded" in caplog.text
    _, messages, _ = _read(Path(result.run_dir) / RECORDING_NAME)  # closed, readable, up to the failure
    assert len(messages["/tracking"]) == 25
    # the start-up's packets (the model check), then each tick's, flushed at the next tick's start or
    # at the close: ticks 0..0.48 when the tick's start failed, 0..0.5 when its tick did
    assert len(messages["/dynamixel/packets"]) == {"at": 26, "tick": 27}[step]
    chain = tapped[0]
    assert len(tapped) == 2  # tapped for the recording, then taken off when it failed
    assert chain._startup is None  # nothing kept


def test_a_direct_run_records_its_plants_truth(tmp_path: Path) -> None:
    from snake_hil.ground_truth import read_ground_truth
    from snake_hil.run_modes.direct import run_direct

    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(0.5)
    result = run_direct(scenario, tmp_path)
    path = Path(result.run_dir) / RECORDING_NAME
    _, messages, _ = _read(path)
    records = [json.loads(data) for _, data in messages["/tracking"]]
    columns, rows = read_ground_truth(result.run_dir)
    np.testing.assert_allclose([r["plant"]["load"] for r in records],
                               rows[:, [columns.index(f"load_{i}") for i in range(2, 7)]], rtol=1e-5, atol=1e-9)
    first = _decoded(path, "/tf")[0]
    assert [t.child_frame_id for t in first.transforms[:2]] == ["link1", "head_measured"]
    assert first.transforms[0].translation.z == pytest.approx(0.025, abs=0.005)


def test_a_cut_or_damaged_recording_is_read_up_to_the_damage_with_a_note(lockstep_run, tmp_path: Path,
                                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 31 items 4 and 5: a file cut at half was refused ("opcode 0") though its first half is
    readable; one cut after its magic raised OSError from a seek; a flipped bit went unnoticed."""
    whole = (Path(lockstep_run.run_dir) / RECORDING_NAME).read_bytes()
    every = read_packets(Path(lockstep_run.run_dir) / RECORDING_NAME)
    half = tmp_path / "half.mcap"
    half.write_bytes(whole[: len(whole) // 2])
    notes: list[str] = []
    packets = read_packets(half, notes)
    assert 0 < len(packets) < len(every)
    assert packets == every[: len(packets)]  # what it has is what was recorded
    assert len(notes) == 1
    assert "the recording is incomplete or damaged" in notes[0]
    assert main(["trace", str(half), "--limit", "1"]) == 0
    err = capsys.readouterr().err
    assert "note: " in err
    assert f"1 of {len(packets)} packets" in err

    flipped = bytearray(whole)
    flipped[len(whole) // 2] ^= 0x10  # one bit, inside a chunk
    damaged = tmp_path / "flipped.mcap"
    damaged.write_bytes(bytes(flipped))
    notes = []
    assert len(read_packets(damaged, notes)) < len(every)
    assert len(notes) == 1

    magic_only = tmp_path / "m.mcap"
    magic_only.write_bytes(whole[:8])
    assert main(["trace", str(magic_only)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"snake-hil: error: {magic_only}: not a readable MCAP recording (")
    assert "\n" not in err
    assert main(["trace", str(lockstep_run.run_dir), "--limit", "-1"]) == 2
    assert "--limit -1: must be >= 0" in capsys.readouterr().err
