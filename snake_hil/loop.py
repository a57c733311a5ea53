"""The control loop every run mode shares: measure, control, log, apply, one row per tick.

The controller sees only (t, w, phi) and returns u and sigma; the loop talks to the robot --
simulated or physical -- through a :class:`ControlIO` that a run mode supplies
(:mod:`snake_hil.run_modes`), and records every tick to the run folder. However a run ends -- completed, Ctrl-C, SIGTERM
(:class:`Terminated`), a fault (:class:`SafeStopError`), divergence (:class:`DivergedError`) or an
error -- the plant is closed (on the wire: the safe stop) and the folder is complete: the log up to
the last tick, an event saying why it stopped, ``run_end``, and a summary whose ``stop_reason`` is
one of :data:`STOP_REASONS`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import inspect
import logging
import math
import time
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.control.controller import ControlOutput, PathTrackingController
from snake_hil.control.mode_selection import SelectionResult
from snake_hil.control.safety import SafeStopError, SafetySupervisor
from snake_hil.model.geometry import FloatArray
from snake_hil.model.modes import ModeSet
from snake_hil.recording.mcap_run import RECORDING_NAME, PlantTruth, RunRecording
from snake_hil.recording.recorder import RecorderProcess, RecorderUnavailableError
from snake_hil.robot.interface import RobotInterface
from snake_hil.robot.live import LiveFeed, open_feed
from snake_hil.run_setup import RunSetup
from snake_hil.runs import RunFolder, RunStats, encode_fields, signals_deferred
from snake_hil.scenario import Scenario, scenario_to_toml
from snake_hil.scheduling import collector_frozen, short_gil_slices

log = logging.getLogger(__name__)


def log_row(t: float, w: FloatArray, phi: FloatArray, psi: FloatArray, out: ControlOutput) -> list[float]:
    """One log.csv row in the order of :func:`snake_hil.runs.log_columns`."""
    return [
        t, *w.tolist(), *out.w_d.tolist(), *phi.tolist(), *out.phi_d.tolist(), *psi.tolist(),
        out.sigma, *out.f.tolist(), out.d, out.k, *out.u.tolist(),
    ]


def selection_fields(sel: SelectionResult, modes: ModeSet) -> dict[str, Any]:
    """The bulk of a decision's event: the admissible modes, every predicted cost, the rejections."""
    return {
        "admissible": [int(m) for m in modes.numbers[sel.admissible]],
        "predicted_cost": {int(m): round(float(c), 9) for m, c in zip(modes.numbers, sel.predicted_cost, strict=True)},
        "rejected": sel.rejection_counts(),
        **({"rejected_by": {name: [int(m) for m in modes.numbers[~flags]] for name, flags in physical.items()}}
           if (physical := sel.physical_flags()) else {}),
    }


def selection_event(out: ControlOutput, modes: ModeSet) -> tuple[dict[str, Any], str | None]:
    """events.jsonl payload of one mode-selection decision: (fields, pre-encoded fields or None).

    A decision made ahead in a worker arrives with its bulk already encoded there (see
    :func:`encode_selection`), so the loop only encodes the few fields known at t_k."""
    sel = out.selection
    assert sel is not None
    head: dict[str, Any] = {
        "from": sel.previous,
        "to": sel.chosen,
        "kept_because_none_admissible": sel.kept_because_none_admissible,
    }
    ahead = out.decision
    if ahead is not None and isinstance(ahead.prepared, str):
        return {**head, **ahead.record()}, ahead.prepared
    return {**head, **selection_fields(sel, modes), **(ahead.record() if ahead is not None else {})}, None


def encode_selection(modes: ModeSet) -> Callable[[SelectionResult], str]:
    """What the decision worker runs on each result: its :func:`selection_fields` as JSON."""
    return lambda sel: encode_fields(selection_fields(sel, modes))


ProgressCallback = Callable[[float, ControlOutput], None]


@dataclass(frozen=True)
class RunResult:
    run_dir: Path
    summary: dict[str, Any]


@dataclass
class LoopProgress:
    """Where a running loop is, as a script stepping it sees it (:mod:`snake_hil.api.sessions`).

    :func:`loop_steps` yields this one object once the robot is active (``tick`` -1: no tick yet)
    and again after every tick, updated in place: the tick's t, measurement and controller output,
    and what a script may act on -- the robot (its fault port), the live path feed, the events."""

    robot: RobotInterface
    run_dir: Path
    #: the run's event sink, ``event(t, kind, **fields)``: events.jsonl and run.mcap's /log
    event: Callable[..., None]
    live: LiveFeed | None = None
    #: the last finished tick's index (-1 before the first) and its t, measurement and output
    tick: int = -1
    t: float = 0.0
    w: FloatArray | None = None
    phi: FloatArray | None = None
    psi: FloatArray | None = None
    out: ControlOutput | None = None
    #: called with (t, kind, fields) for every event of the run, as it is written
    listeners: list[Callable[[float, str, dict[str, Any]], None]] = field(default_factory=list)


class RunSteps:
    """A run one tick at a time: the loop's generator (:func:`loop_steps`) and what the run mode does
    once the loop has ended (its ground truth, a plant process to stop).

    ``next()`` runs a tick and gives the :class:`LoopProgress`; ``StopIteration.value`` is the result
    once the run has ended. The loop is the one generator frame of a run: a Ctrl-C or SIGTERM that
    lands outside it (between two ticks, in whoever drives it) leaves it alive, and the driver throws
    it in (:func:`run_to_end`, a script's session), so the run ends through the
    loop's own handling -- the safe stop, a complete folder -- whichever frame the signal hit."""

    def __init__(self, loop: Generator[LoopProgress, None, RunResult]) -> None:
        self._loop = loop
        self._after: list[Callable[[RunResult], object]] = []
        self._cleanups: list[Callable[[], None]] = []
        self.result: RunResult | None = None

    def then(self, step: Callable[[RunResult], object]) -> RunSteps:
        """After the loop: ``step(result)`` (in the order given), e.g. summarise the ground truth."""
        self._after.append(step)
        return self

    def on_close(self, cleanup: Callable[[], None]) -> RunSteps:
        """Once the run is over (after the ``then`` steps), or it failed before its loop ran."""
        self._cleanups.append(cleanup)
        return self

    @property
    def alive(self) -> bool:
        """The loop can still take a tick or an exception (it has not ended)."""
        return self.result is None and inspect.getgeneratorstate(self._loop) != inspect.GEN_CLOSED

    def __iter__(self) -> RunSteps:
        return self

    def __next__(self) -> LoopProgress:
        return self._resume(None)

    def throw(self, error: BaseException) -> LoopProgress:
        """End the run with ``error`` (:class:`StopRequested`, KeyboardInterrupt, :class:`Terminated`)
        as the loop's own endings do; StopIteration with the result."""
        return self._resume(error)

    def _resume(self, error: BaseException | None) -> LoopProgress:
        if self.result is not None:
            raise StopIteration(self.result)
        try:
            return next(self._loop) if error is None else self._loop.throw(error)
        except StopIteration as done:
            self._finish(done.value)
            raise StopIteration(self.result) from None
        except BaseException:
            if not self.alive:  # the loop itself failed (before its folder, or outside its handling)
                self.close()
            raise  # else it landed outside the loop's frame: the driver throws it in

    def _finish(self, result: RunResult) -> None:
        try:
            for step in self._after:
                step(result)
        finally:
            self.result = result
            self.close()

    def close(self) -> None:
        """Run the clean-ups once (never raises)."""
        cleanups, self._cleanups = self._cleanups, []
        with signals_deferred():
            for cleanup in cleanups:
                try:
                    cleanup()
                except Exception:
                    log.exception("run: error while cleaning up")


class StopRequested(Exception):  # noqa: N818 (a request to stop, not an error)
    """Thrown into a stepped loop (:func:`loop_steps`) by the script driving it: the run ends through
    the safe stop like any other, its summary's ``stop_reason`` being ``reason``."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


class DivergedError(Exception):
    """The closed loop produced a non-finite state or command; the run stops as ``diverged``."""


class Terminated(KeyboardInterrupt):
    """SIGTERM: the run stops exactly as on Ctrl-C (safe stop, complete folder), as ``terminated``."""


def raise_terminated(_number: int, _frame: Any) -> None:
    """The SIGTERM handler of a run's process (the CLI's, a script's session): :class:`Terminated`."""
    raise Terminated


class RunFolderError(OSError):
    """The run folder cannot be created or written; raised before anything moves."""


#: a tracked point further than this many body lengths from its reference: the loop diverged
DIVERGED_BODY_LENGTHS = 1000.0

#: rejected live-path targets logged one by one in events.jsonl (the summary counts them all)
MAX_LIVE_REJECTION_EVENTS = 100

#: write run.mcap in the run's own process instead of a recorder process beside it
#: (:mod:`snake_hil.recording.recorder`): see :func:`recording_in_process`
RECORD_IN_PROCESS = False
#: what writes a run's run.mcap
Recording = RunRecording | RecorderProcess

#: how a run ended -> what the summary's ``stop_reason`` says
STOP_REASONS = ("completed", "interrupted", "terminated", "safe_stop", "diverged", "error")


#: the robot as the loop sees it (kept under its old name for the modes' type hints)
ControlIO = RobotInterface


def run_loop(scenario: Scenario, setup: RunSetup, plant: ControlIO, out_root: str | Path,
             progress: ProgressCallback | None = None, record: bool = True) -> RunResult:
    """The control loop: measure, control, log, apply; one row per tick, to the end of the run.

    The run folder is created first, and only then is the plant started (on the wire: torque
    on). However the loop ends -- completed, Ctrl-C, SIGTERM, a fault, divergence or an error --
    the plant is closed (the safe stop, shielded from further signals), and the folder ends with
    ``run_end`` and ``summary.json``. Errors do not propagate: the summary says what happened.
    ``record``: also write ``run.mcap`` (:mod:`snake_hil.recording.mcap_run`, by a recorder process:
    :mod:`snake_hil.recording.recorder`).
    """
    return run_to_end(loop_steps(scenario, setup, plant, out_root, progress, record))


def loop_steps(scenario: Scenario, setup: RunSetup, plant: ControlIO, out_root: str | Path,
               progress: ProgressCallback | None = None, record: bool = True) -> RunSteps:
    """:func:`run_loop` one tick at a time (:class:`RunSteps`): it yields its :class:`LoopProgress`
    once the robot is active and after every tick, and ends with the run's :class:`RunResult`.

    Whoever drives it runs between ticks (on the wall clock, in the tick's slack). Throwing
    :class:`StopRequested`, KeyboardInterrupt or :class:`Terminated` into it ends the run as the
    loop's own endings do: the safe stop, a complete folder, the result."""
    controller = setup.controller()
    return RunSteps(_run(scenario, setup, plant, out_root, progress, controller, plant.wall_clock,
                         time.perf_counter(), record))


def run_to_end(steps: RunSteps, thrown: BaseException | None = None) -> RunResult:
    """Drive a stepped run (:func:`loop_steps`, a mode's ``steps``) to its end (``thrown``: thrown in
    first); its result. A Ctrl-C or SIGTERM that lands between two ticks, outside the loop's frame,
    is thrown into the loop, which ends through its safe stop."""
    pending = thrown
    while True:
        try:
            if pending is None:
                next(steps)
            else:
                thrown, pending = pending, None
                steps.throw(thrown)
        except StopIteration as done:
            result: RunResult = done.value
            return result
        except KeyboardInterrupt as stop:
            if not steps.alive:
                raise
            pending = stop


def _run(scenario: Scenario, setup: RunSetup, plant: ControlIO, out_root: str | Path,
         progress: ProgressCallback | None, controller: PathTrackingController, wall_clock: bool,
         wall_start: float, record: bool = True) -> Generator[LoopProgress, None, RunResult]:
    with short_gil_slices(wall_clock), collector_frozen(wall_clock):  # the run's whole life
        timing = scenario.controller.decision
        if timing == "ahead" or (timing == "auto" and wall_clock):
            controller.decide_ahead(scenario.run.control_period, in_worker=wall_clock,
                                    prepare=encode_selection(controller.modes) if wall_clock else None)
        geom = setup.geom
        dt = scenario.run.control_period
        ticks = scenario.run.ticks
        stats = RunStats(geom.n)
        #: a tracked point this far from its reference (a thousand body lengths) means the loop diverged
        diverged_beyond = DIVERGED_BODY_LENGTHS * geom.n * geom.link_length
        reason = "completed"
        detail: str | None = None
        t = 0.0
        live = None
        supervisor = None
        holds_itself = False
        try:
            folder = RunFolder(out_root, scenario.name, geom.n, scenario_to_toml(scenario))
        except OSError as err:
            with signals_deferred():
                _close(plant)
                controller.close()
            raise RunFolderError(f"cannot create the run folder under {out_root}: {err.strerror or err}") from None
        recording = _open_recording(folder.path, setup, plant) if record else None
        event = _Events(folder, recording)
        with folder:
            try:
                event(0.0, "run_start", mode=plant.run_mode, scenario=scenario.name, ticks=ticks,
                      control_rate_hz=scenario.run.control_rate, modes=len(controller.modes))
                plant.configure(event, controller)
                plant.open_records(folder.path)  # a simulated robot's ground truth, a CAN trace, beside the log
                plant.record_packets(None if recording is None else recording.pieces.append)  # or none kept
                live = open_feed(setup, plant)  # before anything moves: a port in use fails the run here
                if live is not None:
                    event(0.0, "live_path", **live.describe())
                # the faults of a live path go to the robot's safety supervisor (on the wire), else to one of the loop's
                supervisor = plant.supervisor
                holds_itself = supervisor is not None
                if supervisor is None and live is not None:
                    supervisor = SafetySupervisor(scenario.safety, event)
                plant.activate()
                where = LoopProgress(plant, folder.path, event, live, listeners=event.listeners)
                yield where  # a script may act before the first tick
                for tick in range(ticks):
                    t = tick * dt
                    if recording is not None and not _recorded(event, recording, t, recording.at, t):
                        recording = None
                        _without_recording(event, plant)
                    w, phi, psi = plant.measure()
                    if live is not None:
                        _feed_live(live, t, event, supervisor, controller)
                    out = controller.step(t, w, phi)
                    if live is not None and not holds_itself and supervisor is not None and supervisor.holding:
                        out = dataclasses.replace(out, u=np.zeros_like(out.u))  # hold, as the wire's policy does
                    # f and u follow from w and phi: a non-finite or runaway state shows in them (NaN fails <=)
                    worst = float(out.f.max())
                    if not worst <= diverged_beyond or not math.isfinite(float(out.u.sum())):
                        raise DivergedError(f"non-finite or runaway state at t = {t:.2f} s (max f = {worst:.3g} m)")
                    if out.selection is not None:
                        ahead = out.decision
                        stats.add_decision(out.selection.kept_because_none_admissible,
                                           ahead.late_ticks if ahead else 0, ahead.compute_s if ahead else 0.0)
                        payload, encoded = selection_event(out, controller.modes)
                        event(t, "mode_switch" if payload["from"] != payload["to"] else "mode_kept",
                              encoded_fields=encoded, **payload)
                    folder.write_row(t, log_row(t, w, phi, psi, out))
                    stats.add_tick(t, out.f, w - out.w_d, out.d, out.k, out.sigma)
                    if progress is not None:
                        progress(t, out)
                    plant.apply(t, dt, out)
                    # after the tick is done (a signal inside the recording must not leave a row whose
                    # tick never counted); on the wall clock this is the next period's, not this one's
                    if recording is not None and not _recorded(event, recording, t, _record_tick, recording, t, w, phi,
                                                               psi, out, plant):
                        recording = None
                        _without_recording(event, plant)
                    where.tick, where.t, where.w, where.phi, where.psi, where.out = tick, t, w, phi, psi, out
                    yield where
            except StopRequested as stop:
                reason, detail = stop.reason, stop.detail
            except Terminated:
                reason, detail = "terminated", "terminated by a signal (SIGTERM)"
            except KeyboardInterrupt:
                reason, detail = "interrupted", "interrupted by the user (Ctrl-C)"
            except SafeStopError as stop:
                reason, detail = "safe_stop", f"safe stop at t = {t:.2f} s: {stop}"
            except DivergedError as err:
                reason, detail = "diverged", f"diverged: {err}"
            except OSError as err:  # the run folder cannot be written (a full disk): one line, the safe stop
                reason, detail = "error", f"error: {type(err).__name__}: {err}"
                if err.errno in _FOLDER_FULL:
                    log.error("%s run stopped at t=%.3f s: the run folder cannot be written (%s)", plant.run_mode, t,
                              err.strerror or err)
                    folder.failed_to_write(err, said=True)
                else:
                    log.exception("%s run failed at t=%.3f s", plant.run_mode, t)
            except Exception as err:  # a run that fails still leaves its folder and stops the robot
                reason, detail = "error", f"error: {type(err).__name__}: {err}"
                log.exception("%s run failed at t=%.3f s", plant.run_mode, t)
            with signals_deferred():
                if reason != "completed":
                    _quietly(folder, event, t, "run_stopped", reason=detail)
                _close(plant)  # the safe stop first: a decision still computing must not delay it
                if live is not None:
                    _close_live(live)
                controller.close()
                summary = _summary(scenario, stats, plant, reason, wall_start, controller, detail)
                if live is not None:
                    summary.update(live.summary())
                    if not holds_itself and supervisor is not None:  # the loop's own: its faults are the live path's
                        summary["faults_detected"] = [{"t": round(when, 6), "fault": name}
                                                      for when, name in supervisor.detected]
                _quietly(folder, event, t, "run_end", reason=reason, rows=folder.rows,
                         servos_not_stopped=summary.get("servos_not_stopped", []))
                if recording is not None:
                    try:
                        recording.close()
                    except Exception as err:  # never at the cost of the summary
                        event.recording_failed(t, err, "the end")
                if record:
                    summary["recording"] = {"file": RECORDING_NAME, "complete": event.recording_error is None,
                                            **({"error": event.recording_error} if event.recording_error else {})}
                unwritten = _quietly(folder, folder.write_summary, summary)
        unwritten = unwritten or folder.write_error
        if unwritten:  # the report says it; the folder keeps what fit (the summary in memory is whole)
            summary["run_folder_error"] = unwritten
        return RunResult(folder.path, summary)


class _Events:
    """Where a run's events go: its ``events.jsonl`` and, when there is one, its recording."""

    def __init__(self, folder: RunFolder, recording: Recording | None) -> None:
        self._folder = folder
        self.recording = recording
        #: why the recording stopped before the run did (None: it did not)
        self.recording_error: str | None = None
        #: told every event as it is written (a script's session watching the run)
        self.listeners: list[Callable[[float, str, dict[str, Any]], None]] = []

    def __call__(self, t: float, kind: str, encoded_fields: str | None = None, **data: Any) -> None:
        self._folder.event(t, kind, encoded_fields, **data)
        for listener in self.listeners:
            listener(t, kind, data)
        if self.recording is not None:
            try:
                self.recording.event(t, kind, data, encoded_fields)
            except Exception as err:  # the recording never costs the run its log
                self.recording = None
                self.recording_failed(t, err, f"the event {kind}")

    def recording_failed(self, t: float, err: BaseException, what: str) -> None:
        """The recording stopped (a full disk, a killed recorder): one warning, a
        ``recording_failed`` event, and the summary's ``recording`` says so. The first reason is kept."""
        reason = f"{type(err).__name__}: {str(err).strip().splitlines()[0] if str(err).strip() else ''}".rstrip(": ")
        log.warning("run.mcap: %s at t = %.3f s could not be recorded (%s); the run goes on without its recording, "
                    "readable up to there", what, t, reason)
        log.debug("run.mcap: the recording's failure", exc_info=err)
        if self.recording_error is None:
            self.recording_error = reason
            with contextlib.suppress(Exception):
                self._folder.event(t, "recording_failed", None, file=RECORDING_NAME, error=reason)


def _recorded(event: _Events, recording: Recording, t: float, step: Callable[..., None], *args: Any) -> bool:
    """One step of the recording (a tick's start or its tick); False (the failure recorded, the
    recording closed) if it failed: the run goes on."""
    try:
        step(*args)
        return True
    except Exception as err:
        event.recording_failed(t, err, "a tick")
        with contextlib.suppress(Exception):
            recording.close()
        return False


def _record_tick(recording: Recording, t: float, w: FloatArray, phi: FloatArray, psi: FloatArray,
                 out: ControlOutput, plant: RobotInterface) -> None:
    """The tick into the recording, with the plant's truth where it has one (a plant in this process)."""
    truth: PlantTruth | None = plant.truth()
    recording.tick(t, w, phi, psi, out, truth)


def _without_recording(event: _Events, plant: RobotInterface) -> None:
    """The run goes on without its recording (its log complete); nothing keeps the port's bytes."""
    event.recording = None
    with contextlib.suppress(Exception):
        plant.record_packets(None)


@contextlib.contextmanager
def recording_in_process(in_process: bool = True) -> Iterator[None]:
    """The runs started inside write their run.mcap in their own process (``in_process``) or by a
    recorder process beside them. A sweep's runs record in their own process: its workers keep
    every core busy, where a recorder's work would only add to theirs (it costs a run less in all,
    and more in the run's own process: ``benchmarks/lockstep.py``)."""
    global RECORD_IN_PROCESS
    kept, RECORD_IN_PROCESS = RECORD_IN_PROCESS, in_process
    try:
        yield
    finally:
        RECORD_IN_PROCESS = kept


def _open_recording(run_dir: Path, setup: RunSetup, plant: ControlIO) -> Recording | None:
    """The run's ``run.mcap``, written by a recorder process beside the run (in the run's own
    process if :data:`RECORD_IN_PROCESS`, or if the recorder cannot start); None, logged, if it
    cannot be written: the run goes on without it."""
    path = run_dir / RECORDING_NAME
    options: dict[str, Any] = {"urdf": plant.urdf, "reference_xy": setup.reference_curve(),
                               "protocol": plant.protocol, "models": plant.servo_models,
                               "can_layout": plant.can_layout}
    try:
        if not RECORD_IN_PROCESS:
            try:
                return RecorderProcess(path, setup.geom, **options)
            except RecorderUnavailableError as err:
                log.warning("run.mcap: %s; the run writes it itself", err)
        return RunRecording(path, setup.geom, **options)
    except Exception:
        log.exception("run.mcap cannot be written: the run goes on without its recording")
        return None


def _feed_live(live: LiveFeed, t: float, events: Callable[..., None], supervisor: Any, controller: Any) -> None:
    """One tick of a live head path: its targets in, its rejections logged, its faults observed."""
    report = live.poll(t)
    for sender in report.refused_senders:  # not allowed to steer: logged once each, counted, no fault
        events(t, "live_sender_refused", sender=sender)
    for rejection in report.rejections:
        live.events_logged += 1
        if live.events_logged <= MAX_LIVE_REJECTION_EVENTS:
            events(t, "live_input_rejected", reason=rejection.reason, detail=rejection.detail,
                   **({"target": [round(v, 6) for v in rejection.target]} if rejection.reason != "garbage" else {}))
    try:
        for fault, present, data in report.observations:
            supervisor.observe(t, fault, present, **data)
    finally:
        controller.hold_mode = supervisor.holding


def _close_live(live: LiveFeed) -> None:
    try:
        live.close()
    except Exception:  # closing must never keep the summary from being written
        log.exception("live path source: error while closing")


def _close(plant: ControlIO) -> None:
    try:
        plant.deactivate()
    except Exception:  # closing must never keep the summary from being written
        log.exception("%s plant: error while closing", plant.run_mode)


#: the errors of a folder that cannot take more (no space, over quota, a file size limit)
_FOLDER_FULL = (errno.ENOSPC, errno.EDQUOT, errno.EFBIG)


def _quietly(folder: RunFolder, call: Callable[..., Any], *args: Any, **kwargs: Any) -> str | None:
    """Log-file writes at the end of a run: a failure (disk full) must not skip the safe stop, and
    is said once for the folder (once it is full, every write after says the same). Why it failed,
    or None."""
    try:
        call(*args, **kwargs)
        return None
    except OSError as err:
        if err.errno not in _FOLDER_FULL:
            log.exception("cannot write to the run folder")
        folder.failed_to_write(err, said=err.errno not in _FOLDER_FULL)
        return f"{err.strerror or err}"


def _summary(scenario: Scenario, stats: RunStats, plant: ControlIO, reason: str, wall_start: float,
             controller: PathTrackingController, detail: str | None = None) -> dict[str, Any]:
    wall = time.perf_counter() - wall_start
    simulated = stats.ticks * scenario.run.control_period
    return {
        "scenario": scenario.name,
        "mode": plant.run_mode,
        "case": scenario.controller.case,
        "n": scenario.robot.n,
        "mode_count": len(controller.modes),
        "decision_timing": "ahead" if controller.decides_ahead else "at_switch",
        "decision_lead_s": controller.decision_lead_s,
        # decision_lead = "auto" on the wall clock: the slowest probe decision the lead came from [s]
        "decision_probe_s": controller.lead_probe_s,
        "completed": reason == "completed",
        "stop_reason": reason,
        "stop_detail": detail,
        "duration_s": simulated,
        "requested_duration_s": scenario.run.duration,
        "control_rate_hz": scenario.run.control_rate,
        "loop_hz": scenario.run.control_rate,
        "deadline_misses": 0,
        "wall_time_s": wall,
        "realtime_factor": simulated / wall if wall > 0 else None,
        **stats.as_dict(),
        **plant.summary(),
    }
