"""The recorder process: the file it writes is the one the run would have written itself, message
for message; a recorder that fails, at its start or in the run, says why; a hung one is let go; a
run killed outright, or stopped by a Ctrl-C at the terminal while its recorder lags, still leaves a
complete file; a run whose recorder cannot start records by itself."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from snake_hil.model.geometry import ChainGeometry
from snake_hil.recording import recorder as recorder_module
from snake_hil.recording.mcap_run import RECORDING_NAME, PlantTruth, RunRecording
from snake_hil.recording.recorder import SEND_EVERY, RecorderProcess, RecorderUnavailableError, RecordingError
from snake_hil.wire.dynamixel.control_table import MODELS
from snake_hil.wire.dynamixel.protocol import encode_instruction2, encode_status2

ROOT = Path(__file__).resolve().parents[2]
URDF = (ROOT / "urdf" / "snake6.urdf").read_text()


def _messages(path: Path) -> tuple[list[tuple[str, int, int, int, bytes]], list[tuple[str, bytes]], dict[str, str]]:
    """(every message as (topic, log time, publish time, sequence, data) in the file's order, the
    attachments, topic -> schema name)."""
    from mcap.reader import make_reader

    with path.open("rb") as handle:
        reader = make_reader(handle)
        messages = [(channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
                    for _, channel, m in reader.iter_messages(log_time_order=False)]
        attachments = [(a.name, a.data) for a in reader.iter_attachments()]
        summary = reader.get_summary()
        assert summary is not None
        schemas = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    return messages, attachments, schemas


def _drive(recording: Any, ticks: int, rng: np.random.Generator) -> None:
    """A run's calls, as the loop makes them: a tick's start, the port's pieces, events (a mode
    switch between a tick's start and its tick, as the loop logs it, a fault after it), the tick;
    a tick with a value that is not finite, one without w_d, one without truth, one without
    grounded links; events after the last tick's start."""
    n = recording.geom.n
    models = MODELS[311]
    assert models.model_number == 311
    for tick in range(ticks):
        t = 0.02 * tick
        recording.at(t)
        for servo in (1, 2, 3):
            recording.pieces.append(("tx", encode_instruction2(servo, 0x02, bytes([132, 0, 4, 0]))))
            reply = encode_status2(servo, 0, int(rng.integers(0, 4096)).to_bytes(4, "little"))
            recording.pieces += [("rx", reply[:4]), ("rx", reply[4:])]  # read in pieces, as the SDK does
        w = rng.normal(size=3)
        phi, psi = rng.normal(size=n - 1), rng.normal(size=n - 1)
        f = np.abs(rng.normal(size=n))
        if tick == 7:
            f[2] = np.nan
        if tick % 4 == 1:
            recording.event(t, "mode_switch", {"from": 1, "to": 2}, '"encoded":[1,2]')
        out = SimpleNamespace(f=f, sigma=int(tick % 4), grounded=None if tick == 17 else tuple(range(2, n + 1, 2)),
                              w_d=None if tick == 11 else rng.normal(size=3), d=float(rng.normal()), k=0.5)
        truth = None if tick == 13 else PlantTruth(
            rng.normal(size=3), rng.normal(size=4), rng.normal(size=n - 1), rng.normal(size=n - 1),
            np.abs(rng.normal(size=n - 1)), np.abs(rng.normal(size=n - 1)), rng.normal(size=n - 1),
            [bool(v) for v in rng.integers(0, 2, size=n - 1)])
        recording.tick(t, w, phi, psi, out, truth)
        if tick % 9 == 4:
            recording.event(t, "fault_detected", {"values": np.arange(3.0), "bad": np.inf}, '"extra":1')
    recording.at(0.02 * ticks)  # a tick's start without its tick (the run stopped in its measurement)
    recording.pieces.append(("tx", encode_instruction2(0xFE, 0x01)))
    recording.event(0.02 * ticks, "run_stopped", {"reason": "interrupted"})
    recording.event(0.02 * ticks, "run_end", {"rows": ticks})


def _fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_the_recorder_writes_the_file_the_run_would_have_written(tmp_path: Path) -> None:
    """Both ways of writing run.mcap fed the same calls: the same messages, byte for byte, in the
    same order, the same attachment; the recorder exits and no file descriptor stays open."""
    geom = ChainGeometry(6)
    options = {"urdf": URDF, "reference_xy": np.column_stack([np.linspace(0, 1, 50), np.zeros(50)]),
               "protocol": 2, "start_ns": 1_700_000_000_123_456_789, "models": {i: MODELS[311] for i in range(1, 11)}}
    ticks = 5 * SEND_EVERY + 3  # batches and a remainder
    fds = _fds()
    itself = RunRecording(tmp_path / "itself.mcap", geom, **options)
    _drive(itself, ticks, np.random.default_rng(7))
    itself.close()
    process = RecorderProcess(tmp_path / "process.mcap", geom, **options)
    _drive(process, ticks, np.random.default_rng(7))
    process.close()
    assert process._process.returncode == 0
    assert process.report is not None
    assert process.report["ok"]
    assert _fds() == fds
    expected, attachments, schemas = _messages(tmp_path / "itself.mcap")
    got, got_attachments, got_schemas = _messages(tmp_path / "process.mcap")
    assert [m[0] for m in got] == [m[0] for m in expected]
    assert got == expected
    assert got_attachments == attachments == [("snake6.urdf", URDF.encode())]
    assert got_schemas == schemas
    topics = [m[0] for m in got]
    assert topics.count("/tracking") == ticks
    assert topics.count("/dynamixel/packets") == ticks + 1  # each tick's, and the last start's at the close
    assert topics.count("/log") == len([t for t in range(ticks) if t % 9 == 4]) + len(range(1, ticks, 4)) + 2


def test_a_recorder_that_cannot_start_its_file_says_why_before_the_run() -> None:
    """A full disk under the recorder (/dev/full): the constructor waits for the recorder's file
    to start, and raises with its reason (the run then writes the file itself, or goes without)."""
    assert Path("/dev/full").is_char_device()
    with pytest.raises(RecorderUnavailableError, match="No space left on device"):
        RecorderProcess("/dev/full", ChainGeometry(6), urdf=URDF)  # the URDF's attachment fills a buffer
    assert Path("/dev/full").is_char_device()  # a failed start removes only a file it made


_FAILING_AT = 0.3
#: a recorder whose disk fills at t = 0.3 s of the run
_FAILING_RECORDER = (sys.executable, "-P", "-c", textwrap.dedent(f"""
    import sys
    from snake_hil.recording import mcap_run, recorder
    write_tick = mcap_run.RunRecording.tick
    def tick(self, t, *args):
        if t >= {_FAILING_AT}:
            raise OSError(28, "No space left on device")
        write_tick(self, t, *args)
    mcap_run.RunRecording.tick = tick
    sys.exit(recorder.main())
"""))


def test_a_recorder_that_fails_in_the_run_says_why_and_its_file_stays_readable(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    """The recorder's disk fills in the middle of a lockstep run: the run hears why at its next
    write, goes on to its end without the recording, and the file has every tick up to the failure."""
    from snake_hil.run_modes.lockstep import run_lockstep
    from snake_hil.runs import read_log
    from snake_hil.scenario import load_scenario
    from snake_hil.wire.wiring import default_wiring
    from tests.paths import SCENARIOS

    monkeypatch.setattr(recorder_module, "RECORDER_COMMAND", _FAILING_RECORDER)
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(1.0)
    result = run_lockstep(scenario, tmp_path, default_wiring(6))
    assert result.summary["completed"]
    _, rows = read_log(result.run_dir)
    assert len(rows) == 50
    assert "could not be recorded (RecordingError: " in caplog.text
    assert "No space left on device" in caplog.text
    assert "Traceback" not in caplog.text  # one line, not a chained traceback (issue 31 item 4)
    assert result.summary["recording"]["complete"] is False
    assert "No space left on device" in result.summary["recording"]["error"]
    messages, _, _ = _messages(Path(result.run_dir) / RECORDING_NAME)
    assert [m[0] for m in messages].count("/tracking") == round(_FAILING_AT / 0.02)


def test_a_recorder_that_takes_nothing_is_let_go(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """A recorder that stops reading (SIGSTOP): once its pipe is full, the run waits for it
    :data:`STALL_TIMEOUT`, then kills it and hears RecordingError; the close after it does not raise."""
    monkeypatch.setattr(recorder_module, "STALL_TIMEOUT", 0.5)
    recording = RecorderProcess(tmp_path / RECORDING_NAME, ChainGeometry(6))
    os.kill(recording._process.pid, signal.SIGSTOP)
    rng = np.random.default_rng(2)

    def drive_until_it_fails() -> None:
        for _ in range(1000):
            recording.pieces.append(("rx", bytes(4000)))  # ~40 kB a batch: the pipe is full after 25 or so
            _drive(recording, SEND_EVERY, rng)

    with pytest.raises(RecordingError, match=r"took nothing for 0\.5 s"):
        drive_until_it_fails()
    assert recording._process.returncode == -signal.SIGKILL
    recording.close()


def test_the_recorder_of_a_folder_that_cannot_hold_it_fails_in_the_run(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no-such-folder"):
        RecorderProcess(tmp_path / "no-such-folder" / RECORDING_NAME, ChainGeometry(6))


_CHILD = textwrap.dedent("""
    import os, signal, sys, time
    from types import SimpleNamespace
    import numpy as np
    from snake_hil.model.geometry import ChainGeometry
    from snake_hil.recording.recorder import RecorderProcess

    recording = RecorderProcess(sys.argv[1], ChainGeometry(6))
    out = SimpleNamespace(f=np.zeros(6), sigma=1, grounded=(2, 4, 6), w_d=np.zeros(3), d=0.1, k=0.2)
    ticks = 0
    try:
        while True:
            recording.at(0.02 * ticks)
            recording.pieces.append(("rx", bytes(int(sys.argv[4]))))
            recording.tick(0.02 * ticks, np.zeros(3), np.zeros(5), np.zeros(5), out)
            ticks += 1
            if ticks == int(sys.argv[3]):
                print(recording._process.pid, flush=True)
                if sys.argv[2] == "kill":
                    os.kill(os.getpid(), signal.SIGKILL)
            time.sleep(0.002)
    except KeyboardInterrupt:  # as in the loop: anywhere in a tick
        recording.close()
        print(ticks, flush=True)
""")


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().rsplit(")", 1)[1].split()[0] == "Z"  # a zombie nobody reaps: it has exited
    except FileNotFoundError:
        return True


def test_a_run_killed_outright_leaves_a_complete_file(tmp_path: Path) -> None:
    """The run's process is killed (SIGKILL) after 25 ticks: the recorder sees its pipe end and
    finishes the file, with the ticks it was sent (two batches; the five not yet sent are lost)."""
    path = tmp_path / RECORDING_NAME
    child = subprocess.run([sys.executable, "-c", _CHILD, str(path), "kill", "25", "10"], capture_output=True,
                           text=True, timeout=60, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert child.returncode == -signal.SIGKILL
    recorder_pid = int(child.stdout.split()[0])
    deadline = time.monotonic() + 30
    while not _gone(recorder_pid):
        assert time.monotonic() < deadline, "the recorder did not finish after its run was killed"
        time.sleep(0.05)
    messages, _, _ = _messages(path)  # a complete MCAP file: summary and index
    assert [m[0] for m in messages].count("/tracking") == 2 * SEND_EVERY


@pytest.mark.slow
def test_a_ctrl_c_at_the_terminal_reaches_the_run_and_not_its_recorder(tmp_path: Path) -> None:
    """SIGINT to the run's whole process group, as a terminal sends it, while the run waits for its
    lagging recorder (stopped, its pipe full): the batch in the pipe is finished first, then the
    run's KeyboardInterrupt closes the recording, and the recorder (in a session of its own) writes
    every tick to the end -- nothing of a batch lost or doubled."""
    path = tmp_path / RECORDING_NAME
    run = subprocess.Popen([sys.executable, "-c", _CHILD, str(path), "interrupt", "5", "20000"],
                           stdout=subprocess.PIPE, text=True, start_new_session=True,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert run.stdout is not None
        recorder_pid = int(run.stdout.readline())
        assert os.getsid(recorder_pid) != os.getsid(run.pid)
        os.kill(recorder_pid, signal.SIGSTOP)  # it lags: ~200 kB a batch, the pipe fills
        time.sleep(1.0)
        os.killpg(run.pid, signal.SIGINT)
        time.sleep(0.3)
        os.kill(recorder_pid, signal.SIGCONT)
        answer, _ = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 0
    ticks = int(answer.split()[-1])
    messages, _, _ = _messages(path)
    recorded = [m[0] for m in messages].count("/tracking")
    assert ticks >= 5
    assert recorded in (ticks, ticks + 1)  # the interrupt may come after a tick's message, before it counts


@pytest.mark.parametrize("why", ["no python", "the recorder fails"])
def test_a_run_whose_recorder_cannot_start_records_by_itself(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                              caplog: pytest.LogCaptureFixture, why: str) -> None:
    from snake_hil.run_modes.lockstep import run_lockstep
    from snake_hil.scenario import load_scenario
    from snake_hil.wire.wiring import default_wiring
    from tests.paths import SCENARIOS

    command = ((str(tmp_path / "no-such-python"),) if why == "no python"
               else (sys.executable, "-c", "import sys; print('no mcap here', file=sys.stderr); sys.exit(3)"))
    monkeypatch.setattr(recorder_module, "RECORDER_COMMAND", command)
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(0.4)
    result = run_lockstep(scenario, tmp_path, default_wiring(6))
    assert result.summary["completed"]
    assert {"no python": "the recorder process could not start",
            "the recorder fails": "the recorder exited before its file started"}[why] in caplog.text
    assert "the run writes it itself" in caplog.text
    messages, _, _ = _messages(Path(result.run_dir) / RECORDING_NAME)
    assert [m[0] for m in messages].count("/tracking") == 20


_KILLED_AT = 2.0
#: a recorder killed outright (kill -9, the OOM killer) at t = 2 s of the run
_KILLED_RECORDER = (sys.executable, "-P", "-c", textwrap.dedent(f"""
    import os, signal, sys
    from snake_hil.recording import mcap_run, recorder
    write_tick = mcap_run.RunRecording.tick
    def tick(self, t, *args):
        if t >= {_KILLED_AT}:
            os.kill(os.getpid(), signal.SIGKILL)
        write_tick(self, t, *args)
    mcap_run.RunRecording.tick = tick
    sys.exit(recorder.main())
"""))


@pytest.mark.slow  # >= 1.5 s: not in the fast tier
def test_a_killed_recorder_is_recorded_and_its_file_read_up_to_the_cut(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        caplog: pytest.LogCaptureFixture) -> None:
    """Issue 31 item 4: kill -9 of the recorder: the run went on (good) but summary.json said
    nothing of it, and `trace` refused the file although mcap's stream reader reads most of it."""
    from snake_hil.cli import main
    from snake_hil.recording.mcap_run import CHUNK_BYTES, read_packets
    from snake_hil.run_modes.lockstep import run_lockstep
    from snake_hil.runs import read_events
    from snake_hil.scenario import load_scenario
    from snake_hil.wire.wiring import default_wiring
    from tests.paths import SCENARIOS

    monkeypatch.setattr(recorder_module, "RECORDER_COMMAND", _KILLED_RECORDER)
    scenario = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(3.0)
    result = run_lockstep(scenario, tmp_path, default_wiring(6))
    assert result.summary["completed"]
    recording = result.summary["recording"]
    assert recording["complete"] is False
    assert "RecordingError" in recording["error"]
    failed = [e for e in read_events(result.run_dir) if e["event"] == "recording_failed"]
    assert len(failed) == 1
    assert failed[0]["t"] >= _KILLED_AT
    assert "Traceback" not in caplog.text  # one warning line, not a chained BrokenPipe traceback
    notes: list[str] = []
    packets = read_packets(result.run_dir / RECORDING_NAME, notes)
    assert packets  # every chunk written before the kill
    assert max(p["t"] for p in packets) < _KILLED_AT
    assert len(notes) == 1
    assert (result.run_dir / RECORDING_NAME).stat().st_size > CHUNK_BYTES // 10
    capsys.readouterr()
    assert main(["trace", str(result.run_dir), "--limit", "2"]) == 0
    assert "note: " in capsys.readouterr().err
