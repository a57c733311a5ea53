"""The run's ``run.mcap`` written by a process of its own, beside the run (as a bag recorder runs
beside a robot): the control loop hands each tick over in one pipe write, and the decoding, the
formatting and the MCAP writer's work (:class:`~snake_hil.recording.mcap_run.RunRecording`) run on
another core.

:class:`RecorderProcess` has :class:`RunRecording`'s interface (``at``, ``tick``, ``event``,
``pieces``, ``close``) and the file it writes is the same, message for message. The recorder:

- is ``python -P -m snake_hil.recording.recorder``, started per run in a session of its own (a
  Ctrl-C at the terminal reaches the run, which closes the recording, and not the recorder); it
  ignores SIGINT, SIGTERM and SIGHUP (a whole process group or cgroup stopped) and ends when the
  run closes the recording or its pipe ends; it holds no file descriptor of the run's but its
  pipes and stderr;
- reads pickled batches of messages from its stdin; the first is the recording's set-up, and it
  answers ``{"ready": true}`` on its stdout once the file is started (the run waits for that: a
  recorder that cannot start is known before the run, which then writes the file itself);
- a batch never goes over the pipe in part or twice: SIGINT and SIGTERM that arrive while it is
  written are raised again after it, with the run's own handlers;
- finishes the file when the run closes it, and also when its stdin ends without a close (the
  run's process was killed): the file is then a complete MCAP file up to the last batch sent;
- answers a last JSON line at the end: ``{"ok": true, "cpu_s": ..., "startup_cpu_s": ...,
  "ticks": ...}`` (its CPU time in all and up to the file's start, the ticks it wrote) or
  ``{"ok": false, "error": "..."}``. A recorder that failed (a full disk) exits, and the run's next
  write to it raises :class:`RecordingError` with its reason.

What it does not do: the pipe holds :data:`PIPE_BYTES`; a recorder slower than the run (one core
for both) makes the run wait for it rather than lose ticks, for at most :data:`STALL_TIMEOUT`
at a time (then the recorder is taken for hung, killed, and the run goes on without it).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import pickle
import select
import signal
import site
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from snake_hil.model.geometry import ChainGeometry, FloatArray
from snake_hil.recording.mcap_run import PlantTruth, RunRecording, take_pieces
from snake_hil.runs import json_safe, signals_deferred
from snake_hil.wire.canopen.describe import FrameLayout
from snake_hil.wire.dynamixel.control_table import MODELS, MODELS_ENV, ModelSpec, lab_model_folders

__all__ = ["PIPE_BYTES", "RecorderProcess", "RecorderUnavailableError", "RecordingError", "main"]

log = logging.getLogger(__name__)

#: the recorder's command (its module)
RECORDER_COMMAND = (sys.executable, "-P", "-m", "snake_hil.recording.recorder")  # -P: not the cwd first
#: the pipe's capacity asked for [bytes]: ~1000 ticks, the recorder's start-up (~0.4 s) with room
PIPE_BYTES = 1 << 20
#: how long a close waits for the recorder to write what it was sent and finish the file [s]
CLOSE_TIMEOUT = 20.0
#: how long the run waits for a recorder to start its file [s]
READY_TIMEOUT = 30.0
#: a recorder that takes no bytes for this long is taken for hung [s]
STALL_TIMEOUT = 10.0
#: the ticks' messages go over the pipe this many at a time (fewer writes, and fewer wake-ups of
#: the recorder); a run killed outright loses at most these
SEND_EVERY = 10
_F_SETPIPE_SZ = 1031  # Linux fcntl
_TICK, _AT, _EVENT, _CLOSE = range(4)


class RecordingError(RuntimeError):
    """The recorder failed (its reason), or did not finish the file in time."""


class RecorderUnavailableError(RuntimeError):
    """The recorder process could not be started (the run can write its recording itself)."""


class _Decided(NamedTuple):
    """What the recording reads of a tick's control output."""

    f: FloatArray
    sigma: int
    grounded: tuple[int, ...] | None
    w_d: FloatArray | None
    d: float
    k: float


class RecorderProcess:
    """A run's ``run.mcap`` by a recorder process (see the module's docstring): the same
    constructor and methods as :class:`RunRecording`. The file is created here (a folder that
    cannot hold it fails here, with OSError); the recorder opens it again and writes it."""

    def __init__(self, path: str | Path, geom: ChainGeometry, urdf: str | None = None,
                 reference_xy: FloatArray | None = None, protocol: int = 2, start_ns: int | None = None,
                 models: Mapping[int, ModelSpec] | None = None, can_layout: FrameLayout | None = None) -> None:
        self.path = Path(path)
        self.geom = geom
        created = not self.path.exists()
        open(self.path, "wb").close()  # only to fail in the run's process, naming the file
        #: the port's pieces of bytes since the last tick's start (a tap's sink is ``pieces.append``)
        self.pieces: list[tuple[str, bytes]] = []
        self._at: tuple[float, list[tuple[str, bytes]]] | None = None
        #: the messages not yet written to the pipe (a write every SEND_EVERY ticks)
        self._outbox: list[tuple[Any, ...]] = []
        self._closed = False
        self._answer = b""  # what the recorder has said on its stdout so far
        self._stopped = False
        self.report: dict[str, Any] | None = None
        try:
            self._process = subprocess.Popen(RECORDER_COMMAND, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                             env=_recorder_environment(), start_new_session=True)
        except OSError as err:
            raise RecorderUnavailableError(f"the recorder process could not start: {err}") from err
        try:
            assert self._process.stdin is not None
            self._fd = self._process.stdin.fileno()
            os.set_blocking(self._fd, False)  # writes wait in select, with a deadline
            with contextlib.suppress(OSError):  # the default 64 KiB still works, with less slack
                fcntl.fcntl(self._fd, _F_SETPIPE_SZ, PIPE_BYTES)
            self._outbox = [(str(self.path), geom, urdf, reference_xy, protocol,
                             time.time_ns() if start_ns is None else start_ns,
                             None if models is None else {i: spec.model_number for i, spec in models.items()},
                             can_layout)]
            self._flush()
            self._wait_ready()
        except BaseException as err:
            self._closed = True
            self._stop()
            if created and self.path.is_file():  # never a device or a file that was there before
                self.path.unlink(missing_ok=True)
            if isinstance(err, RecordingError):
                raise RecorderUnavailableError(str(err)) from None
            raise

    def _wait_ready(self) -> None:
        """The recorder's first line: ready, or why not (RecordingError)."""
        assert self._process.stdout is not None
        fd = self._process.stdout.fileno()
        deadline = time.monotonic() + READY_TIMEOUT
        while b"\n" not in self._answer:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                raise RecordingError(f"{self.path}: the recorder did not start within {READY_TIMEOUT:g} s")
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            self._answer += chunk
        line, _, self._answer = self._answer.partition(b"\n")
        try:
            first = json.loads(line)
        except ValueError:
            first = {}
        if not first.get("ready"):
            raise RecordingError(f"{self.path}: {first.get('error', 'the recorder exited before its file started')}")

    # --- the run's side ---------------------------------------------------------------------------
    def at(self, t: float) -> None:
        """A control tick starts at run time t: the last tick's packets go with this tick's message."""
        pieces = take_pieces(self.pieces)
        if self._closed:
            return  # a port still tapped after the close: nothing grows
        self._queue_tick_start()  # one without its tick (its measurement failed)
        self._at = (t, pieces)

    def tick(self, t: float, w: FloatArray, phi: FloatArray, psi: FloatArray, out: Any,
             truth: PlantTruth | None = None) -> None:
        """One control tick, with the packets since the last one: packed into the outbox, which goes
        to the recorder every :data:`SEND_EVERY` ticks."""
        if self._closed:
            return
        at, self._at = self._at, None
        w_d = getattr(out, "w_d", None)
        grounded = getattr(out, "grounded", None)
        arrays = [w, phi, psi, out.f, (out.d, out.k)]
        if w_d is not None:
            arrays.append(w_d)
        touching = None
        if truth is not None:
            arrays += [truth.head_position, truth.head_orientation, truth.phi, truth.psi, truth.load,
                       truth.slip, truth.forward]
            touching = np.asarray(truth.touching, dtype=np.bool_).tobytes()
        outbox = self._outbox
        outbox.append((_TICK, at, t, tuple(map(len, arrays)), np.concatenate(arrays, dtype=np.float64).tobytes(),
                       int(out.sigma), None if grounded is None else tuple(map(int, grounded)), w_d is not None,
                       touching))
        if len(outbox) >= SEND_EVERY:
            self._flush()

    def event(self, t: float, kind: str, data: dict[str, Any], encoded_fields: str | None = None) -> None:
        """An event of the run (see :meth:`RunRecording.event`)."""
        if self._closed:
            return
        self._queue_tick_start()  # it came first: so do its packets, as in the file the run writes
        self._outbox.append((_EVENT, t, kind, json_safe(data), encoded_fields))

    def _queue_tick_start(self) -> None:
        """A tick's start still waiting for its tick goes into the outbox on its own."""
        if self._at is not None:
            self._outbox.append((_AT, *self._at))
            self._at = None

    def close(self) -> None:
        """The last packets; then the recorder finishes the file and exits. RecordingError if it
        failed or did not finish within :data:`CLOSE_TIMEOUT`. Never raises twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._queue_tick_start()
            self._outbox.append((_CLOSE, take_pieces(self.pieces)))
            self._flush()
        except RecordingError:
            pass  # the recorder is gone: its reason below
        finally:
            self.pieces.clear()
            self._at = None
            self._outbox = []
            self._stop()
        report = self.report or {}
        if not report.get("ok"):
            raise RecordingError(f"{self.path}: {report.get('error', 'the recorder gave no answer')}")

    # --- the pipe ---------------------------------------------------------------------------------
    def _flush(self) -> None:
        """The outbox in one pickle over the pipe, whole and once: SIGINT and SIGTERM wait until it
        is written and the outbox emptied (a signal's exception right after a write would lose the
        count of bytes written). RecordingError if the recorder exited or is hung."""
        with signals_deferred(raise_after=True):
            data = memoryview(pickle.dumps(self._outbox, protocol=pickle.HIGHEST_PROTOCOL))
            deadline = time.monotonic() + STALL_TIMEOUT
            while data:
                try:
                    data = data[os.write(self._fd, data):]
                except BlockingIOError:
                    pass
                except BrokenPipeError:
                    self._fail(None)
                if data:
                    left = deadline - time.monotonic()
                    if left <= 0 or not select.select([], [self._fd], [], left)[1]:
                        self._fail(f"the recorder took nothing for {STALL_TIMEOUT:g} s: taken for hung, killed")
            self._outbox = []

    def _fail(self, reason: str | None) -> None:
        """The recorder is gone (or hung: ``reason``, and it is killed): RecordingError with why."""
        self._closed = True
        if reason is not None:
            self._process.kill()
        self._stop()
        why = reason or (self.report or {}).get("error", "the recorder exited")
        raise RecordingError(f"{self.path}: {why}")

    def _stop(self) -> None:
        """Close the pipe, and wait for the recorder's last answer (killed if it does not come).
        Once: a second call does nothing."""
        if self._stopped:
            return
        self._stopped = True
        process = self._process
        try:
            try:  # it closes the pipe (a broken one too)
                answer, _ = process.communicate(timeout=CLOSE_TIMEOUT)
            except subprocess.TimeoutExpired:
                process.kill()
                process.communicate()
                self.report = {"ok": False, "error": f"the recorder did not finish within {CLOSE_TIMEOUT:g} s"}
                return
        except BaseException:
            process.kill()
            process.wait()
            for pipe in (process.stdin, process.stdout):
                with contextlib.suppress(OSError, ValueError):
                    if pipe is not None:
                        pipe.close()
            raise
        lines = (self._answer + (answer or b"")).decode("utf-8", "replace").strip().splitlines()
        try:
            self.report = json.loads(lines[-1]) if lines else None
        except ValueError:
            self.report = None
        if self.report is None or "ready" in self.report:
            self.report = {"ok": False, "error": f"the recorder exited with code {process.returncode} "
                                                 "and no answer"}


def _recorder_environment() -> dict[str, str]:
    """The run's environment, with this package importable where it is not installed (a checkout
    on ``sys.path``); an installed package's folder is not put before the standard library."""
    env = dict(os.environ)
    package_root = str(Path(__file__).resolve().parents[2])
    installed = {str(Path(folder).resolve()) for folder in (*site.getsitepackages(), site.getusersitepackages())}
    if package_root not in installed:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    folders = [f for f in env.get(MODELS_ENV, "").split(os.pathsep) if f.strip()]
    folders += [f for f in lab_model_folders() if f not in folders]  # a wiring's `models`: names in the packets
    if folders:
        env[MODELS_ENV] = os.pathsep.join(folders)
    return env


# --- the recorder's side ------------------------------------------------------------------------------
def _tick(recording: RunRecording, message: tuple[Any, ...]) -> None:
    _, at, t, lengths, numbers, sigma, grounded, has_w_d, touching = message
    if at is not None:
        _at(recording, *at)
    values = np.frombuffer(numbers, dtype=np.float64)
    arrays = np.split(values, np.cumsum(lengths)[:-1])
    w, phi, psi, f, (d, k) = arrays[:5]
    rest = arrays[5:]
    w_d = rest.pop(0) if has_w_d else None
    truth = None
    if touching is not None:
        head_position, head_orientation, true_phi, true_psi, load, slip, forward = rest
        truth = PlantTruth(head_position, head_orientation, true_phi, true_psi, load, slip, forward,
                           np.frombuffer(touching, dtype=np.bool_).tolist())
    recording.tick(t, w, phi, psi, _Decided(f, sigma, grounded, w_d, float(d), float(k)), truth)


def _at(recording: RunRecording, t: float, pieces: list[tuple[str, bytes]]) -> None:
    recording.pieces.extend(pieces)
    recording.at(t)


def main() -> int:
    """The recorder: batches of messages from stdin into ``run.mcap``; JSON lines on stdout (ready,
    then the last answer). Anything else it would print goes to stderr."""
    for held in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # the run decides when it ends
        signal.signal(held, signal.SIG_IGN)
    stream = sys.stdin.buffer
    answers = os.dup(sys.stdout.fileno())
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())

    def answer(**fields: Any) -> None:
        with contextlib.suppress(OSError):  # a run killed outright hears nothing
            os.write(answers, (json.dumps(fields) + "\n").encode())

    try:
        ((path, geom, urdf, reference_xy, protocol, start_ns, model_numbers, can_layout),) = pickle.load(stream)
        models = None if model_numbers is None else {
            servo: MODELS[number] for servo, number in model_numbers.items() if number in MODELS}
        recording = RunRecording(path, geom, urdf=urdf, reference_xy=reference_xy, protocol=protocol,
                                 start_ns=start_ns, models=models, can_layout=can_layout)
        started = time.process_time()
    except Exception as err:
        answer(ok=False, error=f"the recording could not start: {type(err).__name__}: {err}")
        return 1
    answer(ready=True)
    ticks = 0
    try:
        closing = False
        while not closing:
            try:
                messages = pickle.load(stream)
            except EOFError:  # the run's process is gone without a close: the file is finished all the same
                break
            for message in messages:
                kind = message[0]
                if kind == _TICK:
                    _tick(recording, message)
                    ticks += 1
                elif kind == _AT:
                    _at(recording, *message[1:])
                elif kind == _EVENT:
                    recording.event(*message[1:])
                elif kind == _CLOSE:
                    recording.pieces.extend(message[1])
                    closing = True
                else:
                    raise ValueError(f"unknown message kind {kind!r}")
        recording.close()
    except Exception as err:
        with contextlib.suppress(Exception):
            recording.close()
        answer(ok=False, error=f"{type(err).__name__}: {err}")
        return 1
    answer(ok=True, cpu_s=round(time.process_time(), 6), startup_cpu_s=round(started, 6), ticks=ticks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
