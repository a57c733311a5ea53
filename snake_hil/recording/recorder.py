"""The run's ``run.mcap`` written by a process of its own, beside the run (as a bag recorder runs
beside a robot): the control loop hands each tick over in one pipe write, and the decoding, the
formatting and the MCAP writer's work (:class:`~snake_hil.recording.mcap_run.RunRecording`) run on
another core.

:class:`RecorderProcess` has :class:`RunRecording`'s interface (``at``, ``tick``, ``event``,
``pieces``, ``close``) and the file it writes is the same, message for message. The recorder:

- is ``python -m snake_hil.recording.recorder``, started per run in a session of its own (a Ctrl-C
  at the terminal reaches the run, which closes the recording, and not the recorder), with no
  file descriptor of the run's but its pipes;
- reads pickled messages from its stdin; the first is the recording's set-up; a message never
  goes over the pipe in part (:meth:`RecorderProcess._send` finishes one that a signal interrupts);
- finishes the file when the run closes it and also when its stdin ends without a close (the
  run's process was killed): the file is then a complete MCAP file up to the last tick sent;
- answers one JSON line on its stdout at the end: ``{"ok": true, "cpu_s": ..., "startup_cpu_s":
  ..., "ticks": ...}`` (its CPU time in all and up to the file's start, the ticks it wrote) or
  ``{"ok": false, "error": "..."}``. A recorder that failed (a full disk) exits, and the run's next
  write to it raises :class:`RecordingError` with its reason.

What it does not do: the pipe holds :data:`PIPE_BYTES`; a recorder slower than the run (one core
for both) makes the run wait for it rather than lose ticks.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import pickle
import site
import subprocess
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from snake_hil.model.geometry import ChainGeometry, FloatArray
from snake_hil.recording.mcap_run import PlantTruth, RunRecording
from snake_hil.runs import json_safe
from snake_hil.wire.dynamixel.control_table import MODELS, ModelSpec

__all__ = ["PIPE_BYTES", "RecorderProcess", "RecorderUnavailableError", "RecordingError", "main"]

log = logging.getLogger(__name__)

#: the recorder's command (its module)
RECORDER_COMMAND = (sys.executable, "-m", "snake_hil.recording.recorder")
#: the pipe's capacity asked for [bytes]: ~1000 ticks, the recorder's start-up (~0.4 s) with room
PIPE_BYTES = 1 << 20
#: how long a close waits for the recorder to write what it was sent and finish the file [s]
CLOSE_TIMEOUT = 60.0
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
                 models: Mapping[int, ModelSpec] | None = None) -> None:
        self.path = Path(path)
        self.geom = geom
        open(self.path, "wb").close()  # only to fail in the run's process, naming the file
        try:
            self._process = subprocess.Popen(RECORDER_COMMAND, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                             env=_recorder_environment(), start_new_session=True)
        except OSError as err:
            raise RecorderUnavailableError(f"the recorder process could not start: {err}") from err
        assert self._process.stdin is not None
        self._fd = self._process.stdin.fileno()
        with contextlib.suppress(OSError):  # the default 64 KiB still works, with less slack
            fcntl.fcntl(self._fd, _F_SETPIPE_SZ, PIPE_BYTES)
        #: the port's pieces of bytes since the last tick's start (a tap's sink is ``pieces.append``)
        self.pieces: list[tuple[str, bytes]] = []
        self._at: tuple[float, list[tuple[str, bytes]]] | None = None
        #: the messages not yet written to the pipe (a write every SEND_EVERY ticks)
        self._outbox: list[tuple[Any, ...]] = []
        self._closed = False
        self.report: dict[str, Any] | None = None
        try:
            self._send([(str(self.path), geom, urdf, reference_xy, protocol,
                         time.time_ns() if start_ns is None else start_ns,
                         None if models is None else {i: spec.model_number for i, spec in models.items()})])
        except BaseException:
            self._stop()
            self.path.unlink(missing_ok=True)
            raise

    # --- the run's side ---------------------------------------------------------------------------
    def at(self, t: float) -> None:
        """A control tick starts at run time t: the last tick's packets go with this tick's message."""
        pieces = self.pieces
        if self._closed:
            pieces.clear()  # a port still tapped after the close: nothing grows
            return
        if self._at is not None:  # a tick's start without its tick (its measurement failed)
            self._outbox.append((_AT, *self._at))
        self._at = (t, pieces.copy())
        pieces.clear()  # the same list: a tap holds its append

    def tick(self, t: float, w: FloatArray, phi: FloatArray, psi: FloatArray, out: Any,
             truth: PlantTruth | None = None) -> None:
        """One control tick, with the packets since the last one, in one write to the recorder."""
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
        outbox.append((_TICK, at, t, tuple(map(len, arrays)), np.concatenate(arrays).tobytes(), int(out.sigma),
                       None if grounded is None else tuple(map(int, grounded)), w_d is not None, touching))
        if len(outbox) >= SEND_EVERY:
            self._outbox = []
            self._send(outbox)

    def event(self, t: float, kind: str, data: dict[str, Any], encoded_fields: str | None = None) -> None:
        """An event of the run (see :meth:`RunRecording.event`)."""
        if not self._closed:
            self._outbox.append((_EVENT, t, kind, json_safe(data), encoded_fields))

    def close(self) -> None:
        """The last packets; then the recorder finishes the file and exits. RecordingError if it
        failed or did not finish within :data:`CLOSE_TIMEOUT`. Never raises twice."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._at is not None:
                self._outbox.append((_AT, *self._at))
            self._send([*self._outbox, (_CLOSE, self.pieces.copy())])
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
    def _send(self, messages: list[tuple[Any, ...]]) -> None:
        """Messages in one pickle, whole: a signal's exception in the middle waits for its last byte."""
        data = memoryview(pickle.dumps(messages, protocol=pickle.HIGHEST_PROTOCOL))
        try:
            while data:
                data = data[os.write(self._fd, data):]
        except BrokenPipeError:
            self._closed = True
            self._stop()
            raise RecordingError(f"{self.path}: {(self.report or {}).get('error', 'the recorder exited')}") from None
        except BaseException:
            with contextlib.suppress(OSError):
                while data:
                    data = data[os.write(self._fd, data):]
            raise

    def _stop(self) -> None:
        """Close the pipe, and wait for the recorder's answer (killed if it does not come)."""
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
            raise
        lines = answer.decode("utf-8", "replace").strip().splitlines()
        try:
            self.report = json.loads(lines[-1]) if lines else None
        except ValueError:
            self.report = None
        if self.report is None:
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
    """The recorder: messages from stdin into ``run.mcap``, one JSON line on stdout at the end."""
    stream = sys.stdin.buffer

    def answer(**fields: Any) -> None:
        sys.stdout.write(json.dumps(fields) + "\n")
        sys.stdout.flush()

    try:
        (path, geom, urdf, reference_xy, protocol, start_ns, model_numbers), = pickle.load(stream)
        models = None if model_numbers is None else {
            servo: MODELS[number] for servo, number in model_numbers.items() if number in MODELS}
        recording = RunRecording(path, geom, urdf=urdf, reference_xy=reference_xy, protocol=protocol,
                                 start_ns=start_ns, models=models)
        started = time.process_time()
    except Exception as err:
        answer(ok=False, error=f"the recording could not start: {type(err).__name__}: {err}")
        return 1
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
    cpu = time.process_time()
    answer(ok=True, cpu_s=round(cpu, 6), startup_cpu_s=round(started, 6), ticks=ticks)
    return 0


if __name__ == "__main__":
    sys.exit(main())
