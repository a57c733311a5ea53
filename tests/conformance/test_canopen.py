"""``snake-hil replay-can``: a lockstep CANopen run's recorded trace, replayed to fresh emulated
drives over python-can, is conformant; an altered recorded answer is found where it was altered
(heartbeats by their states and their number, EMCYs as each node's sequence); only TPDOs and SDO
responses are excused where the recording stopped or has an error frame; a wiring that does not
match the trace and a run folder without its summary are noted; the .blf format replays too; bad
input is refused naming the file."""

from __future__ import annotations

import itertools
import re
import shutil
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from snake_hil.cli import main
from snake_hil.conformance.canopen import (
    LockstepTiming,
    TraceError,
    TraceFrame,
    heartbeat_tolerance,
    read_trace,
    replay,
    statuswords_agree,
)

pytestmark = pytest.mark.slow  # physics runs and processes: not in the fast tier (make check)

from tests.paths import ROOT  # noqa: E402

#: lockstep drives' time does not depend on the pace: replay fast
SPEED = "4"


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short lockstep run on the n = 6 robot's CiA 402 drives: its folder with bus.asc (1 s: ten
    periodic heartbeats per drive, enough to tell half of them from all)."""
    out = tmp_path_factory.mktemp("runs")
    code = main(["hil", str(ROOT / "scenarios" / "paper_n6_case2.toml"), "--bus",
                 str(ROOT / "bus" / "sim6_canopen.toml"), "--mode", "lockstep", "--duration", "1", "--out", str(out),
                 "--no-plots"])
    assert code == 0
    (folder,) = out.iterdir()
    assert (folder / "bus.asc").is_file()
    return folder


def _timing(folder: Path) -> LockstepTiming:
    import json

    summary = json.loads((folder / "summary.json").read_text())
    return LockstepTiming(1.0 / summary["control_rate_hz"], summary["ticks"])


def _copy_run(folder: Path, target: Path, change: Callable[[list], list] | None = None, fmt: str = "asc",
              summary: bool = True) -> Path:
    """The run folder without its trace (and without its summary.json unless ``summary``), and the
    trace re-written (``change``d) as bus.<fmt>."""

    target.mkdir()
    shutil.copy(folder / "scenario.toml", target / "scenario.toml")
    if summary:
        shutil.copy(folder / "summary.json", target / "summary.json")
    _rewrite(folder / "bus.asc", target / f"bus.{fmt}", change)
    return target


def _rewrite(source: Path, target: Path, change: Callable[[list], list] | None = None) -> Path:
    """The trace ``source`` re-written (``change``d) as ``target`` (its suffix the format), on the
    writer's own channel: a run's ASC numbers its drives' channel by the digits that end the virtual
    bus's random name, which need not fit a BLF channel (16 bits), and the replay ignores it."""
    import can

    messages = list(can.LogReader(str(source)))
    if change is not None:
        messages = change(messages)
    for message in messages:
        message.channel = None
    writer = can.Logger(str(target))
    for message in messages:
        writer.on_message_received(message)
    writer.stop()
    return target


def _first(messages: list, match: Callable) -> int:
    return next(i for i, m in enumerate(messages) if match(m))


def test_an_unmodified_trace_replays_conformant(run_folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = read_trace(run_folder / "bus.asc")
    sent = [f for f in frames if f.from_controller]
    assert frames[0].timestamp == 0.0
    assert all(a.timestamp <= b.timestamp for a, b in itertools.pairwise(frames))
    report = replay(frames, speed=float(SPEED), lockstep=_timing(run_folder))
    assert report.conformant, "\n".join(report.lines(30))
    assert report.frames_replayed == len(sent)
    assert report.answers_compared > 100
    assert report.nodes == list(range(1, 11))  # inferred from the trace
    assert report.max_position_difference is not None
    alive = [t.name for t in threading.enumerate() if t.name == "canopen-drives"]
    assert not alive, f"drive threads still running: {alive}"

    assert main(["replay-can", str(run_folder), "--bus", str(ROOT / "bus" / "sim6_canopen.toml"),
                 "--speed", SPEED]) == 0
    out = capsys.readouterr().out
    assert "bus.asc" in out
    assert "conformant" in out
    assert "NOT conformant" not in out
    assert "lockstep, 0.02 s per control tick" in out
    assert "wiring does not match" not in out
    assert "summary.json" not in out


def _sdo_reply_of_1800_sub1(messages: list) -> list:
    """Node 1's answer to the upload of its TPDO1 COB-ID (0x1800 sub 1): one data byte changed."""
    i = _first(messages, lambda m: m.is_rx and m.arbitration_id == 0x581 and bytes(m.data[:4]) == b"\x43\x00\x18\x01")
    messages[i].data[5] ^= 0x04
    return messages


def _tpdo_statusword(messages: list) -> list:
    """Node 3's first TPDO1 once operation is enabled: statusword fault (0x0218) instead."""
    i = _first(messages, lambda m: m.is_rx and m.arbitration_id == 0x183 and m.data[0] == 0x37)
    messages[i].data[0:2] = struct.pack("<H", 0x0218)
    return messages


def _tpdo_target_reached(messages: list) -> list:
    """Node 3's first TPDO1 once operation is enabled: target reached (bit 10) where the replayed
    drive has not reached it -- the recorded plant may be short of a target, not past it."""
    i = _first(messages, lambda m: m.is_rx and m.arbitration_id == 0x183 and m.data[0] == 0x37)
    messages[i].data[1] |= 0x04
    return messages


def _node_2_beats(messages: list) -> list[int]:
    """The indices of node 2's periodic heartbeats (operational): the controller sets 0x1017."""
    beats = [i for i, m in enumerate(messages) if m.is_rx and m.arbitration_id == 0x702 and m.data[0] == 0x05]
    assert len(beats) >= 8, "the drives send no periodic heartbeat in this run (0x1017 not set by the controller?)"
    return beats


def _heartbeat_state(messages: list) -> list:
    """One of node 2's periodic heartbeats: stopped (0x04) instead of operational."""
    beats = _node_2_beats(messages)
    messages[beats[len(beats) // 2]].data[0] = 0x04
    return messages


def _half_the_heartbeats(messages: list) -> list:
    """Every other one of node 2's periodic heartbeats dropped: recorded at twice the period the
    replayed drive has (the states are the same)."""
    dropped = set(_node_2_beats(messages)[1::2])
    return [m for i, m in enumerate(messages) if i not in dropped]


@pytest.mark.parametrize(("change", "request_cob", "expected_cob", "words"), [
    (_sdo_reply_of_1800_sub1, 0x601, 0x581, "after SDO upload 0x1800 sub 1 from node 1"),
    (_tpdo_statusword, 0x080, 0x183, "after SYNC"),
    (_tpdo_target_reached, 0x080, 0x183, "after SYNC"),
    (_heartbeat_state, None, 0x702, "heartbeat states of node 2"),
    (_half_the_heartbeats, None, 0x702, "periodic heartbeats of node 2"),
])
def test_an_altered_answer_is_a_mismatch_at_its_place(run_folder: Path, tmp_path: Path, change: Callable,
                                                      request_cob: int | None, expected_cob: int, words: str,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    altered = _copy_run(run_folder, tmp_path / "altered", change)
    recorded = read_trace(altered / "bus.asc")
    report = replay(recorded, speed=float(SPEED), lockstep=_timing(altered))
    assert not report.conformant
    assert len(report.mismatches) == 1, "\n".join(report.lines(30))
    (mismatch,) = report.mismatches
    assert words in mismatch.description
    assert mismatch.expected is not None
    assert mismatch.expected.cob_id == expected_cob
    assert mismatch.got is not None
    assert mismatch.got.cob_id == expected_cob
    if request_cob is not None:
        assert mismatch.request is not None
        assert mismatch.request.cob_id == request_cob
        assert f"t={mismatch.t:.4f} s" in mismatch.description
        # the altered answer is the recorded one right after its request
        after = recorded[recorded.index(mismatch.request) + 1:]
        assert mismatch.expected in after[:12]

    assert main(["replay-can", str(altered), "--speed", SPEED]) == 1
    out = capsys.readouterr().out
    assert "NOT conformant, 1 mismatch" in out
    assert words in out


def test_a_blf_trace_replays_and_its_error_frames_are_counted(run_folder: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    import can

    def with_error_frame(messages: list) -> list:
        """One of node 4's TPDOs destroyed on the wire: an error frame in its place."""
        tpdos = [i for i, m in enumerate(messages) if m.is_rx and m.arbitration_id == 0x184]
        i = tpdos[len(tpdos) // 2]
        messages[i] = can.Message(timestamp=messages[i].timestamp, is_error_frame=True, arbitration_id=0, data=b"",
                                  is_rx=True)
        return messages

    copy = _copy_run(run_folder, tmp_path / "blf", with_error_frame, fmt="blf")
    frames = read_trace(copy / "bus.blf")
    assert sum(f.is_error_frame for f in frames) == 1
    assert main(["replay-can", str(copy), "--speed", SPEED]) == 0  # the folder's bus.blf
    out = capsys.readouterr().out
    assert "bus.blf" in out
    assert "1 error frame(s) in the trace (counted, not replayed)" in out
    assert "1 replayed answer(s) (TPDO or SDO response) missing from the trace where it has an error frame" in out


@pytest.fixture(scope="module")
def session_trace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A controller's session with two drives on the wall clock, recorded as a run would (Tx before
    sending): set-up by SDO (heartbeat 50 ms, consumer of node 127's heartbeat at 100 ms), NMT
    start, a few heartbeats of the controller, then silence -- each drive faults (EMCY 0x8130)."""
    import time
    import uuid

    import can

    from snake_hil.emulator.backend import IdealServo
    from snake_hil.emulator.canopen.chain import CanDriveChain
    from snake_hil.emulator.canopen.drive import DriveConfig

    channel = f"snake-rec-{uuid.uuid4().hex[:8]}"
    host = can.Bus(interface="virtual", channel=channel)
    device = can.Bus(interface="virtual", channel=channel)
    chain = CanDriveChain(device, [DriveConfig(1), DriveConfig(2)], {1: IdealServo(), 2: IdealServo()})
    trace: list = []

    def listen(seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            message = host.recv(timeout=left)
            if message is not None:
                message.is_rx = True
                trace.append(message)

    def send(cob_id: int, data: bytes, then: float = 0.01) -> None:
        message = can.Message(timestamp=time.time(), arbitration_id=cob_id, data=data, is_extended_id=False,
                              is_rx=False)
        trace.append(message)
        host.send(message)
        listen(then)

    try:
        chain.start()
        listen(0.02)  # the boot-ups
        for node in (1, 2):
            send(0x600 + node, bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]))  # upload the device type
            send(0x600 + node, bytes([0x2B, 0x17, 0x10, 0x00]) + struct.pack("<I", 50))
            send(0x600 + node, bytes([0x23, 0x16, 0x10, 0x01]) + struct.pack("<I", (127 << 16) | 100))
        listen(0.15)  # pre-operational heartbeats, three periods: a replay on a loaded machine has them too
        send(0x000, bytes([0x01, 0x00]), then=0.1)  # NMT start, all nodes
        for _ in range(4):
            send(0x77F, b"\x05", then=0.03)
        listen(0.3)  # the controller falls silent
        send(0x601, bytes([0x40, 0x3F, 0x60, 0x00, 0, 0, 0, 0]), then=0.02)  # upload the error code
    finally:
        chain.stop()
        device.shutdown()
        host.shutdown()
    path = tmp_path_factory.mktemp("session") / "session.asc"
    writer = can.Logger(str(path))
    for message in trace:
        writer.on_message_received(message)
    writer.stop()
    return path


def test_a_wall_clock_session_replays_on_the_traces_own_time(session_trace: Path) -> None:
    frames = read_trace(session_trace)
    assert any(f.is_rx and f.cob_id == 0x081 and f.data[:2] == b"\x30\x81" for f in frames)  # the fault's EMCY
    assert any(f.is_rx and f.cob_id == 0x701 and f.data == b"\x00" for f in frames)  # a boot-up: compared too
    report = replay(frames)
    assert report.conformant, "\n".join(report.lines(30))
    assert report.nodes == [1, 2]
    assert report.lockstep is None
    # the boot-ups were recorded and compared; the one note a loaded machine may add is the report
    # saying the drives' thread went unscheduled longer than a heartbeat period (then not compared)
    assert not [note for note in report.notes if "unscheduled (a loaded machine)" not in note]


def test_an_emcy_is_compared_in_its_nodes_order_not_in_a_window(session_trace: Path, tmp_path: Path) -> None:
    """An asynchronous EMCY (the heartbeat consumer's) recorded after the controller's next frame,
    as a timing shift would: still the node's first EMCY, as replayed -- not one missing from a
    window and one extra in the next."""

    def later(messages: list) -> list:
        i = _first(messages, lambda m: m.is_rx and m.arbitration_id == 0x081)
        emcy = messages.pop(i)
        j = next(k for k in range(i, len(messages)) if not messages[k].is_rx)  # the controller's next frame
        emcy.timestamp = messages[j].timestamp + 0.0005
        messages.insert(j + 1, emcy)
        return messages

    frames = read_trace(_rewrite(session_trace, tmp_path / "later.asc", later))
    emcy = next(f for f in frames if f.cob_id == 0x081)
    assert any(f.from_controller and f.timestamp < emcy.timestamp for f in frames[frames.index(emcy) - 3:])
    report = replay(frames)
    assert report.conformant, "\n".join(report.lines(30))


@pytest.mark.parametrize(("cob_id", "state", "words"), [
    (0x702, 0x00, "before the first controller frame: expected nothing, got 0x702 [00]"),
    (0x081, None, "replayed EMCY #1 of node 1 (its EMCYs in order, whenever they came): expected nothing, got 0x081"),
])
def test_an_error_frame_excuses_only_a_missing_tpdo_or_sdo_response(session_trace: Path, tmp_path: Path, cob_id: int,
                                                                   state: int | None, words: str) -> None:
    """A boot-up or an EMCY missing from the recording where it has an error frame is a mismatch:
    only TPDOs and SDO responses (the blf test's) are taken as destroyed on the wire."""
    import can

    def destroyed(messages: list) -> list:
        i = _first(messages, lambda m: m.is_rx and m.arbitration_id == cob_id and (state is None or m.data[0] == state))
        messages[i] = can.Message(timestamp=messages[i].timestamp, is_error_frame=True, arbitration_id=0, data=b"",
                                  is_rx=True)
        return messages

    frames = read_trace(_rewrite(session_trace, tmp_path / "destroyed.asc", destroyed))
    report = replay(frames)
    assert len(report.mismatches) == 1, "\n".join(report.lines(30))
    (mismatch,) = report.mismatches
    assert mismatch.expected is None
    assert mismatch.got is not None
    assert mismatch.got.cob_id == cob_id
    assert words in mismatch.description
    assert report.error_frames == 1
    assert not any("destroyed on the wire" in note for note in report.notes)


def test_a_wiring_that_does_not_match_the_trace_is_noted(run_folder: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    wiring = tmp_path / "wiring.toml"
    text = (ROOT / "bus" / "sim6_canopen.toml").read_text(encoding="utf-8")
    assert text.count("node = 10\n") == 1
    wiring.write_text(text.replace("node = 10\n", "node = 12\n"), encoding="utf-8")
    assert main(["replay-can", str(run_folder), "--bus", str(wiring), "--speed", SPEED]) == 1
    out = capsys.readouterr().out
    assert ("note: the wiring does not match the trace's nodes: node 10 in the trace but not in the drives given "
            "(the wiring)") in out
    assert "node 12 in the drives given (the wiring) but not seen in the trace" in out


def test_a_run_folder_without_a_readable_summary_is_noted(run_folder: Path, tmp_path: Path,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    """Without its summary.json a lockstep run's trace replays on its own time: said, with the way out."""
    bare = _copy_run(run_folder, tmp_path / "bare", summary=False)
    main(["replay-can", str(bare), "--speed", SPEED])
    out = capsys.readouterr().out
    assert "drives' time: the trace's" in out
    assert ("note: the drives' time is the trace's own because the run folder's summary.json could not be read "
            f"({bare / 'summary.json'}: there is none)") in out
    assert "give its control period with --lockstep DT" in out

    (bare / "summary.json").write_text('{"mode": "lockstep", "ticks"', encoding="utf-8")
    main(["replay-can", str(bare / "bus.asc"), "--speed", SPEED])  # the trace file of a run folder: the same
    out = capsys.readouterr().out
    assert "summary.json could not be read" in out
    assert "JSONDecodeError" in out

    main(["replay-can", str(bare), "--speed", SPEED, "--lockstep", "0.02"])
    out = capsys.readouterr().out
    assert "lockstep, 0.02 s per control tick" in out
    assert "summary.json" not in out


def test_without_its_summary_a_lockstep_trace_takes_its_timing_from_the_run_start_event(
        run_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 30 item 8: a lockstep run folder whose summary.json is gone still replays in lockstep."""
    bare = _copy_run(run_folder, tmp_path / "bare", summary=False)
    shutil.copy(run_folder / "events.jsonl", bare / "events.jsonl")
    assert main(["replay-can", str(bare), "--speed", SPEED]) == 0
    out = capsys.readouterr().out
    assert "lockstep, 0.02 s per control tick" in out
    assert "the lockstep timing is the run_start event's of events.jsonl" in out
    assert "conformant" in out


def test_the_lockstep_timing_is_what_a_lockstep_trace_needs() -> None:
    """A lockstep run's set-up SYNCs are at time 0; the drives tick k periods before tick k's SYNC."""
    from snake_hil.conformance.canopen import _lockstep_ticks

    sync = TraceFrame(0.0, 0x080, b"", is_rx=False)
    other = TraceFrame(0.0, 0x601, bytes(8), is_rx=False)
    frames = [other, sync, other, sync, other, sync, sync]
    assert _lockstep_ticks(frames, LockstepTiming(0.02, ticks=3)) == {5: 0.02, 6: 0.04}
    assert _lockstep_ticks(frames, LockstepTiming(0.02)) == {3: 0.02, 5: 0.04, 6: 0.06}
    with pytest.raises(ValueError, match="period"):
        LockstepTiming(0.0)


def test_statusword_rule_forgives_motion_only() -> None:
    """(recorded, replayed): the recorded plant may still move where the replay's ideal servo has stopped."""
    assert statuswords_agree(0x0237, 0x0237)
    assert statuswords_agree(0x0217, 0x0240)  # quick stop still ramping / already at rest
    assert statuswords_agree(0x021F, 0x0218)  # fault reaction / fault
    assert statuswords_agree(0x0237, 0x0637)  # target not yet reached / reached
    assert not statuswords_agree(0x0240, 0x0217)  # ... not the other way round: ideal servos stop at once
    assert not statuswords_agree(0x0218, 0x021F)
    assert not statuswords_agree(0x0637, 0x0237)
    assert not statuswords_agree(0x0237, 0x0240)  # operation enabled is not switch on disabled
    assert not statuswords_agree(0x0237, 0x0218)
    assert not statuswords_agree(0x0217, 0x02C0)  # ... nor the warning bit


def test_the_heartbeat_count_tolerance() -> None:
    """Lockstep: the cut at the trace's ends only; the wall clock adds a drift growing with the trace."""
    assert heartbeat_tolerance(10, on_wall_clock=False) == heartbeat_tolerance(1000, on_wall_clock=False) == 2
    assert heartbeat_tolerance(10) == 3
    assert heartbeat_tolerance(1000) == 102


def test_bad_input_is_refused_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    missing = tmp_path / "no-such-run"
    assert main(["replay-can", str(missing)]) == 2
    assert f"{missing}: no such run folder or trace file" in capsys.readouterr().err

    empty_folder = tmp_path / "run"
    empty_folder.mkdir()
    assert main(["replay-can", str(empty_folder)]) == 2
    assert f"{empty_folder}: no CAN trace in the folder" in capsys.readouterr().err

    empty = empty_folder / "bus.asc"
    empty.write_text("")
    assert main(["replay-can", str(empty_folder)]) == 2
    assert f"{empty}: the trace holds no CAN frames" in capsys.readouterr().err

    garbage = tmp_path / "trace.blf"
    garbage.write_bytes(b"not a BLF file at all")
    assert main(["replay-can", str(garbage)]) == 2
    assert f"{garbage}: cannot read it as a CAN trace" in capsys.readouterr().err

    assert main(["replay-can", str(empty), "--speed", "0"]) == 2
    assert "--speed 0" in capsys.readouterr().err
    assert main(["replay-can", str(empty), "--bus", str(ROOT / "bus" / "sim6.toml")]) == 2
    assert "needs a CANopen one" in capsys.readouterr().err

    with pytest.raises(TraceError, match="no such trace file"):
        read_trace(missing / "bus.asc")


def test_a_trace_without_controller_frames_is_refused(tmp_path: Path) -> None:
    import can

    path = tmp_path / "drives-only.asc"
    writer = can.Logger(str(path))
    writer.on_message_received(can.Message(timestamp=1.0, arbitration_id=0x701, data=b"\x7f", is_rx=True,
                                           is_extended_id=False))
    writer.stop()
    with pytest.raises(TraceError, match=r"drives-only\.asc: no frame sent by the controller"):
        read_trace(path)


def test_a_heartbeat_state_lost_in_a_stall_of_the_drives_thread_is_noted_not_a_mismatch() -> None:
    """A drive pre-operational for less than a heartbeat period while its thread was unscheduled
    (a loaded machine) sends no pre-operational beat: noted when the replay measured such a stall,
    a mismatch when it did not."""
    from snake_hil.conformance.canopen import compare

    def beats(states: list[int], start: float) -> list[TraceFrame]:
        return [TraceFrame(start + 0.05 * k, 0x701, bytes([state]), is_rx=True) for k, state in enumerate(states)]

    recorded = beats([0x7F] + [0x05] * 9, 0.0)  # pre-operational once, then operational
    replayed = beats([0x05] * 10, 0.0)
    assert not compare(recorded, replayed, [1], drive_stall=0.001).conformant
    stalled = compare(recorded, replayed, [1], drive_stall=0.12)
    assert stalled.conformant
    assert any("unscheduled" in note for note in stalled.notes)
    wrong = beats([0x04] * 10, 0.0)  # stopped: no stall explains a state the recording never had
    assert not compare(recorded, wrong, [1], drive_stall=0.12).conformant


@pytest.mark.parametrize(("stamps", "problem"), [
    ([1.0, 1.01, 99999999.0, 1.03], r"frame 3 \(in file order\) comes 1e\+08 s after the frame before it"),
    ([1.0, 5.0, 2.0], r"frame 3 \(in file order\) is stamped 3\.000 s before the frame logged before it"),
])
def test_a_trace_whose_times_a_replay_cannot_keep_is_refused(tmp_path: Path, stamps: list[float],
                                                              problem: str) -> None:
    """Issue 30 item 8: one frame stamped 99999999 s sorted last and the replay waited ~23 days."""
    import can

    path = tmp_path / "odd.asc"
    writer = can.Logger(str(path))
    for k, stamp in enumerate(stamps):
        writer.on_message_received(can.Message(timestamp=stamp, arbitration_id=0x080 if k % 2 == 0 else 0x181,
                                               data=b"" if k % 2 == 0 else bytes(6), is_rx=k % 2 == 1,
                                               is_extended_id=False))
    writer.stop()
    with pytest.raises(TraceError, match=problem):
        read_trace(path)


def _small_trace(path: Path) -> list[str]:
    """A short trace written by python-can's ASC writer: a SYNC and a TPDO, five times; its lines."""
    import can

    writer = can.Logger(str(path))
    for k in range(5):
        writer.on_message_received(can.Message(timestamp=1.0 + 0.02 * k, arbitration_id=0x080, data=b"",
                                               is_rx=False, is_extended_id=False))
        writer.on_message_received(can.Message(timestamp=1.001 + 0.02 * k, arbitration_id=0x181, data=bytes(6),
                                               is_rx=True, is_extended_id=False))
    writer.stop()
    return path.read_text().splitlines()


@pytest.mark.parametrize(("change", "noted"), [
    (lambda lines: [*lines[:8], "garbage between two frames", *lines[8:]],
     r"1 line\(s\) of the trace skipped, not frames: line 9 \('garbage between two frames'\)"),
    (lambda lines: [*lines[:8], "   1.0050 1  181  Rx   d 6 00 00", *lines[8:]],
     r"1 frame line\(s\) not as their DLC says: line 9 \(DLC 6 with 2 data byte\(s\)\)"),
    (lambda lines: [line for line in lines if not line.startswith("End TriggerBlock")],
     r"no 'End TriggerBlock': its recording ended early"),
])
def test_what_a_trace_reader_skips_is_noted_with_its_line(tmp_path: Path, change: Any, noted: str) -> None:
    """Issue 30 item 8: python-can's reader skips lines it cannot take and reads a short frame as
    it is; a header-only or cut trace said nothing. Each is noted, naming the line."""
    path = tmp_path / "trace.asc"
    lines = _small_trace(path)
    clean: list[str] = []
    assert len(read_trace(path, clean)) == 10
    assert clean == []
    path.write_text("\n".join(change(lines)) + "\n")
    notes: list[str] = []
    read_trace(path, notes)
    assert len(notes) == 1
    assert re.search(noted, notes[0]), notes


def test_a_frame_line_the_reader_cannot_take_is_named_by_its_line(tmp_path: Path) -> None:
    path = tmp_path / "trace.asc"
    lines = _small_trace(path)
    path.write_text("\n".join([*lines[:8], "   1.0050 1  181  Rx   d 6 zz 00 00 00 00 00", *lines[8:]]) + "\n")
    with pytest.raises(TraceError, match=r"cannot read it as a CAN trace at line 9 \(data 'zz 00 00 00 00 00'\)"):
        read_trace(path)
    header_only = tmp_path / "header.asc"
    header_only.write_text("\n".join(line for line in lines if not line.lstrip()[:1].isdigit()) + "\n")
    with pytest.raises(TraceError, match="holds no CAN frames"):
        read_trace(header_only)


def test_a_tpdo_the_recording_has_one_sync_late_is_compared_with_the_sync_it_answers() -> None:
    """A drive's thread starved between two SYNCs answers both after the second (seen in the full
    suite on 2 cores): the recording's windows hold 0 and 2 TPDOs where the replay's hold 1 and 1.
    That is one late answer, noted; a TPDO missing outright is still a mismatch."""
    from snake_hil.conformance.canopen import compare

    def sync(t: float) -> TraceFrame:
        return TraceFrame(t, 0x080, b"", is_rx=False)

    def tpdo(t: float, position: int) -> TraceFrame:
        return TraceFrame(t, 0x181, struct.pack("<Hi", 0x0237, position), is_rx=True)

    replayed = [sync(0.0), tpdo(0.001, 5), sync(0.02), tpdo(0.021, 6), sync(0.04), tpdo(0.041, 7)]
    late = [sync(0.0), sync(0.02), tpdo(0.021, 5), tpdo(0.022, 6), sync(0.04), tpdo(0.041, 7)]
    report = compare(late, replayed, [1], on_wall_clock=False)
    assert report.conformant, report.lines()
    assert any("1 recorded TPDO(s) came after the next SYNC" in note for note in report.notes)
    missing = [sync(0.0), sync(0.02), tpdo(0.021, 6), sync(0.04), tpdo(0.041, 7)]
    assert not compare(missing, replayed, [1], on_wall_clock=False).conformant


def test_drives_that_booted_before_the_recording_are_not_compared_there() -> None:
    """The recorder opens its bus while the drives come up: on a loaded machine it heard the
    boot-ups of some (9 of 10 in one suite run), and the replay's of the others were mismatches."""
    from snake_hil.conformance.canopen import compare

    def boot(t: float, node: int) -> TraceFrame:
        return TraceFrame(t, 0x700 + node, b"\x00", is_rx=True)

    sync = TraceFrame(0.01, 0x080, b"", is_rx=False)
    recorded = [boot(0.0, 2), boot(0.0, 3), sync]
    replayed = [boot(0.0, 1), boot(0.0, 2), boot(0.0, 3), sync]
    report = compare(recorded, replayed, [1, 2, 3], on_wall_clock=False)
    assert report.conformant, report.lines()
    assert any("after the boot-up of 1 drive(s)" in note for note in report.notes)
    wrong = [boot(0.0, 2), TraceFrame(0.0, 0x703, b"\x7f", is_rx=True), sync]  # a state, not a boot-up
    assert not compare(wrong, replayed, [1, 2, 3], on_wall_clock=False).conformant


def test_a_replay_that_fell_behind_the_trace_excuses_the_beats_it_could_not_send() -> None:
    """A wall-clock replay on a loaded machine (the full suite on three workers) fell 0.3 s behind
    the trace at its start: 9 heartbeats where 15 were recorded, and no pre-operational beat. With
    the lateness measured that is noted; without it, it is a mismatch."""
    from snake_hil.conformance.canopen import compare

    def beats(states: list[int], start: float) -> list[TraceFrame]:
        return [TraceFrame(start + 0.05 * k, 0x701, bytes([state]), is_rx=True) for k, state in enumerate(states)]

    recorded = beats([0x7F] * 2 + [0x05] * 13, 0.0)
    replayed = beats([0x05] * 9, 0.3)
    assert not compare(recorded, replayed, [1], drive_stall=0.0).conformant
    assert compare(recorded, replayed, [1], drive_stall=0.3).conformant
