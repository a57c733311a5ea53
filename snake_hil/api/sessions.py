"""Scenario scripts: a run that a Python script steps, watches, disturbs and checks.

::

    with snake_hil.session("scenarios/paper_n6_case2.toml", mode="lockstep") as s:
        s.run_until(event="mode_switch", timeout=5.0)
        s.inject("bus_blackout", duration=0.3)
        s.expect("fault_detected", fault="watchdog_expired", within=0.5)
        s.measure("max_f", s.run_for(5.0).max_f, upper=0.05)

A session is the run loop of its mode (:func:`snake_hil.loop.loop_steps`) driven tick by tick
from the script's thread: between two ticks the script runs (on the wall clock, in the tick's
slack: call ``run_for`` / ``run_until``, do not sleep). Lockstep sessions are deterministic on
the virtual clock: the same script and seed give the same ``log.csv`` and ``record.json``.

Every way out of the ``with`` block -- the end of the script, an exception in it, Ctrl-C,
SIGTERM -- ends the run through the normal safe stop; the run folder is complete and holds the
session's test record, ``record.json`` (its steps, measurements with limits, expectations and
outcome), whose entries are also events (events.jsonl, run.mcap's ``/log``).

Not covered yet: steering the pitch joints or a mode by hand, changing controller gains while
running, several sessions in one run, and the plant's ground truth in hil (the plant process
hands it over only after the run: :attr:`Result.ground_truth`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import signal
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from snake_hil import run_modes
from snake_hil.api.results import Event, Result
from snake_hil.loop import LoopProgress, RunResult, RunSteps, StopRequested, Terminated, raise_terminated, run_to_end
from snake_hil.model.geometry import FloatArray
from snake_hil.recording.mcap_run import PlantTruth
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.runs import RECORD_NAME, json_safe, write_text_atomically
from snake_hil.scenario import Scenario, ScenarioError
from snake_hil.scenario.faults import FAULT_KINDS, FaultSpec
from snake_hil.wire.wiring import AnyWiring, default_wiring, load_any_wiring

__all__ = [
    "ConditionTimeoutError", "Expectation", "InjectedFault", "Measurement", "RunEndedError", "Segment", "Session",
    "SessionError", "State", "checked_setup", "resolve_scenario", "session",
]


def session_modes() -> tuple[str, ...]:
    """The run modes a script may name: every steppable mode of the registry (a mode added there is
    a script's too); "realtime" without a port is hil's."""
    return tuple(name for name, mode in run_modes.modes().items() if mode.steppable)

#: events a session keeps in memory at most (the folder keeps every one)
MAX_EVENTS_KEPT = 100_000


class SessionError(RuntimeError):
    """A session cannot do what the script asked (a mode without a fault port, no live path, ...)."""


class RunEndedError(SessionError):
    """The run stopped while the script stepped it (a safe stop, an error, its end): nothing more
    can run. ``result`` is the finished run."""

    def __init__(self, message: str, result: Result) -> None:
        super().__init__(message)
        self.result = result


class ConditionTimeoutError(SessionError):
    """``run_until``: the condition did not come true within its timeout."""


@dataclass(frozen=True)
class State:
    """The run after one tick, as the controller saw it (and the plant's truth where it is in this process)."""

    #: the tick's time [s] and index
    t: float
    tick: int
    #: measured head pose (x_h, y_h, theta_h) and its reference
    w: FloatArray
    w_d: FloatArray
    #: measured yaw angles [rad] and their reference; pitch angles [rad]
    phi: FloatArray
    phi_d: FloatArray
    psi: FloatArray
    #: the mode in force (1-based), the tracked points' errors f_1..f_n [m], the CoG's margin d [m]
    #: and det(A^T A) k, the yaw rates commanded [rad/s]
    sigma: int
    f: FloatArray
    d: float
    k: float
    u: FloatArray
    #: the events of this tick
    events: tuple[Event, ...] = ()
    #: the plant's ground truth at this tick (lockstep, direct); None where it is not in this process
    truth: PlantTruth | None = None

    @property
    def max_f(self) -> float:
        """The worst tracked point's error this tick [m]."""
        return float(self.f.max())

    def saw(self, kind: str, **fields: Any) -> bool:
        """This tick had a ``kind`` event with these fields."""
        return any(e.matches(kind, **fields) for e in self.events)


@dataclass(frozen=True)
class Segment:
    """What a stretch of ticks did (``run_for``, ``run_until``, ``expect``)."""

    start: float
    end: float
    ticks: int
    #: the worst f_i over the stretch [m], and each tracked point's worst
    max_f: float
    max_f_per_point: FloatArray
    #: the smallest support margin d [m] and det(A^T A) k over the stretch
    min_d: float
    min_k: float
    events: tuple[Event, ...]
    #: run_until: the condition came true (at ``end``)
    met: bool = False
    #: the run reached its end (its duration) inside the stretch
    ended: bool = False


@dataclass(frozen=True)
class Measurement:
    """A value the script measured, with its limits: recorded whether it passes or not."""

    name: str
    value: float
    lower: float | None
    upper: float | None
    unit: str
    t: float
    passed: bool

    def __bool__(self) -> bool:
        return self.passed

    def describe(self) -> str:
        """``max_f = 0.0712 m, limits [-, 0.05]: FAILED``"""
        low = "-" if self.lower is None else f"{self.lower:g}"
        high = "-" if self.upper is None else f"{self.upper:g}"
        limits = f"[{low}, {high}]"
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} = {self.value:.6g}{unit}, limits {limits}: {'passed' if self.passed else 'FAILED'}"


@dataclass(frozen=True)
class Expectation:
    """An event the script expected within a time: recorded whether it came or not."""

    event: str
    fields: Mapping[str, Any]
    within: float
    #: when the expectation was set [s], and when the event came (None: it did not)
    since: float
    seen_at: float | None
    passed: bool

    def __bool__(self) -> bool:
        return self.passed

    def describe(self) -> str:
        """``expect fault_detected fault=bus_read within 0.1 s of 2.000 s: seen at 2.040 s: passed``"""
        what = self.event + "".join(f" {k}={v}" for k, v in self.fields.items())
        seen = f"seen at {self.seen_at:.3f} s" if self.seen_at is not None else "not seen"
        verdict = "passed" if self.passed else "FAILED"
        return f"expect {what} within {self.within:g} s of {self.since:.3f} s: {seen}: {verdict}"


@dataclass
class InjectedFault:
    """A fault a script injected (:meth:`Session.inject`), as its port numbered it."""

    number: int
    spec: FaultSpec
    #: the session's time when it was injected [s]
    requested_at: float
    _session: Session = field(repr=False)

    @property
    def kind(self) -> str:
        """The fault's kind (a key of the scenario schema's fault kinds)."""
        return self.spec.kind

    @property
    def at(self) -> float | None:
        """The run time it took effect (its ``at`` as a scenario file would say it); None before, or
        where the fault port cannot tell (hil: the plant process logs it)."""
        port = self._session._robot_faults()
        return None if port is None else port.began(self.number)


def resolve_scenario(scenario: Scenario | str | Path, duration: float | None = None) -> Scenario:
    """A scenario object or file, loaded and validated, with its duration overridden if given."""
    loaded = scenario if isinstance(scenario, Scenario) else Scenario.load(scenario)
    return loaded.with_duration(duration, "duration=") if duration is not None else loaded


#: a run's wiring as a script gives it: a wiring file, a wiring built in code, or None (the n-link
#: Dynamixel chain by convention, as ``bus/sim{n}.toml``)
Bus = str | Path | AnyWiring | None


def wiring_of(scenario: Scenario, bus: Bus) -> AnyWiring:
    """The wiring given (a Dynamixel or CANopen file, or one built in code), else the n-link chain by
    convention."""
    if bus is None:
        return default_wiring(scenario.robot.n)
    return load_any_wiring(bus) if isinstance(bus, (str, Path)) else bus


def run_mode_for(mode: str, port: str | None, mocap: str | None = None) -> run_modes.RunMode:
    """The run mode a script names: ``realtime`` without a port starts the plant process (``hil``)."""
    known = session_modes()
    if mode not in known:
        raise SessionError(f"mode {mode!r}: a session runs in one of {', '.join(known)}")
    if mode == "realtime" and port is None:
        mode = "hil"
    chosen = run_modes.get(mode)
    if chosen.on_the_wire and port is None:
        raise SessionError(f"mode {mode!r} needs port= (and mocap=): the robot's serial port or CAN bus")
    if mode == "robot" and mocap is None:
        raise SessionError("mode 'robot' needs mocap=: the Motive host that streams the head, HOST[:PORT]")
    return chosen


def checked_setup(scenario: Scenario, mode: run_modes.RunMode, wiring: AnyWiring, session: bool = False) -> RunSetup:
    """What must hold before anything starts -- the live source there for the mode, the wiring
    driving every joint and taking the faults -- then the run's setup (the reference built)."""
    from snake_hil.robot.io import check_wiring
    from snake_hil.robot.live import check_live_source

    check_live_source(scenario, mode.name, session=session)
    if mode.physics or mode.plant_process:
        check_wiring(scenario, wiring)
    return prepare(scenario)


class Session:
    """A run a script steps (module docstring). Made by :func:`session`; started by ``with`` (or
    :meth:`start`), ended by leaving it (or :meth:`close`)."""

    def __init__(self, scenario: Scenario | str | Path, mode: str = "lockstep", *, duration: float | None = None,
                 out: str | Path = "runs", bus: Bus = None, port: str | None = None,
                 mocap: str | None = None, mocap_interface: str | None = None, record: bool = True) -> None:
        self.scenario = resolve_scenario(scenario, duration)
        self.mode = run_mode_for(mode, port, mocap)
        self.wiring = wiring_of(self.scenario, bus)
        self._options = run_modes.RunOptions(Path(out), self.wiring, port, mocap, mocap_interface, record=record)
        self._steps: RunSteps | None = None
        self._progress: LoopProgress | None = None
        self._result: Result | None = None
        self._state: State | None = None
        self._tick_events: list[Event] = []
        #: every event of the run since the session started (up to MAX_EVENTS_KEPT)
        self.events: list[Event] = []
        self.measurements: list[Measurement] = []
        self.expectations: list[Expectation] = []
        self.steps: list[dict[str, Any]] = []
        self.injected: list[InjectedFault] = []
        self._coalesced: dict[str, Any] | None = None  # consecutive step() / steer() calls, recorded as one
        self._sigterm: Any = None
        self.outcome: str | None = None
        self.error: str | None = None

    # --- lifecycle ------------------------------------------------------------------------------
    def start(self) -> Session:
        """Build the run (its folder, its robot: on the wire, torque on) and stop before its first tick."""
        if self._steps is not None:
            raise SessionError("the session has started already")
        setup = checked_setup(self.scenario, self.mode, self.wiring, session=True)
        self._steps = self.mode.steps(self.scenario, setup, self._options)
        self._install_sigterm()
        try:
            self._progress = next(self._steps)
        except StopIteration as done:  # it stopped before its first tick (a port lost, a check failed)
            self._finished(done.value)
            self._restore_sigterm()
            assert self._result is not None
            raise RunEndedError(f"the run did not start: {self._result.summary.get('stop_detail')} "
                                f"({self._result.run_dir})", self._result) from None
        except BaseException:
            self._restore_sigterm()
            raise
        self._progress.listeners.append(self._heard)
        return self

    def __enter__(self) -> Session:
        return self.start()

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 _traceback: TracebackType | None) -> None:
        self.close(error)

    def close(self, error: BaseException | None = None) -> Result:
        """End the run through its safe stop (``error``: the exception that ends the script) and write
        the test record; the finished run. Closing twice returns the same result."""
        if self._result is not None and self.outcome is not None:
            return self._result
        if self._steps is None:
            raise SessionError("the session has not started: nothing to close")
        try:
            if self._result is None:
                self._end_run(error)
        finally:
            self._restore_sigterm()
        assert self._result is not None
        self._write_record(error)
        return self._result

    def _end_run(self, error: BaseException | None) -> None:
        assert self._steps is not None
        self._flush()
        outcome = self._outcome(error)
        self._event("script_end", outcome=outcome, failed=self.failures,
                    **({"error": _said(error)} if error is not None else {}))
        thrown: BaseException
        if isinstance(error, KeyboardInterrupt):  # Ctrl-C, SIGTERM (Terminated): the loop's own endings
            thrown = error
        elif error is not None:
            thrown = StopRequested("error", f"error: the script raised {_said(error)} at t = {self.t:.3f} s")
        else:
            thrown = StopRequested("completed", f"the script ended the run at t = {self.t:.3f} s")
        self._finished(run_to_end(self._steps, thrown))

    # --- what the run is ------------------------------------------------------------------------
    @property
    def run_dir(self) -> Path:
        """The run folder (it exists once the session started)."""
        if self._progress is not None:
            return self._progress.run_dir
        if self._result is not None:
            return self._result.run_dir
        raise SessionError("the session has not started")

    @property
    def dt(self) -> float:
        """The control period [s]."""
        return self.scenario.run.control_period

    @property
    def t(self) -> float:
        """The time of the last tick run [s] (0 before the first)."""
        return self._progress.t if self._progress is not None else 0.0

    @property
    def ticks(self) -> int:
        """The ticks run so far."""
        return self._progress.tick + 1 if self._progress is not None else 0

    @property
    def state(self) -> State:
        """The run after its last tick (SessionError before the first: ``step()`` first)."""
        if self._state is None:
            progress = self._live_progress()
            out = progress.out
            if out is None or progress.w is None or progress.phi is None or progress.psi is None:
                raise SessionError("no tick has run yet: step() first")
            truth = progress.robot.truth()
            self._state = State(progress.t, progress.tick, progress.w.copy(), out.w_d.copy(), progress.phi.copy(),
                                out.phi_d.copy(), progress.psi.copy(), int(out.sigma), out.f.copy(), float(out.d),
                                float(out.k), out.u.copy(), tuple(self._tick_events), truth)
        return self._state

    @property
    def result(self) -> Result:
        """The finished run (after the session closed)."""
        if self._result is None:
            raise SessionError("the run has not finished: close the session first")
        return self._result

    @property
    def started(self) -> bool:
        """The session was started (its run folder exists)."""
        return self._steps is not None

    @property
    def passed(self) -> bool:
        """Every measurement and expectation so far passed."""
        return not self.failures

    # --- stepping -------------------------------------------------------------------------------
    def step(self, ticks: int = 1) -> State:
        """Run ``ticks`` control ticks; the state after the last."""
        if isinstance(ticks, bool) or not isinstance(ticks, int) or ticks < 1:
            raise SessionError(f"step({ticks!r}): ticks must be an integer >= 1")
        start = self.t
        for _ in range(ticks):
            if not self._tick():
                raise self._ended()
        if self._coalesced is None or self._coalesced["action"] != "step":
            self._flush()
            self._coalesced = {"action": "step", "t": start, "ticks": 0}
        self._coalesced["ticks"] += ticks
        self._coalesced["until"] = self.t
        return self.state

    def run_for(self, seconds: float) -> Segment:
        """Run for ``seconds`` of run time (that many control periods, rounded); what it did."""
        ticks = self._ticks_in(seconds, "run_for")
        segment = self._run(ticks, None)
        self._step("run_for", segment, seconds=seconds)
        return segment

    def run_until(self, condition: Callable[[State], bool] | None = None, *, timeout: float,
                  event: str | None = None, description: str | None = None, **fields: Any) -> Segment:
        """Run until ``condition(state)`` is true after a tick, or an ``event`` with these ``fields``
        comes (either, if both are given); ConditionTimeoutError if neither within ``timeout`` [s]."""
        if condition is None and event is None:
            raise SessionError("run_until needs a condition or an event")
        if fields and event is None:
            raise SessionError(f"run_until: fields {sorted(fields)} are an event's: give event=...")
        ticks = self._ticks_in(timeout, "run_until timeout")

        def met(state: State) -> bool:
            return (event is not None and state.saw(event, **fields)) or (condition is not None and condition(state))

        segment = self._run(ticks, met)
        what = description or (f"event {event}" + "".join(f" {k}={v}" for k, v in fields.items()) if event
                               else getattr(condition, "__name__", "a condition"))
        self._step("run_until", segment, condition=what, timeout=timeout, met=segment.met)
        if not segment.met:
            raise ConditionTimeoutError(f"run_until {what}: not met within {timeout:g} s (t = {self.t:.3f} s)")
        return segment

    def _ticks_in(self, seconds: float, what: str) -> int:
        if isinstance(seconds, bool) or not isinstance(seconds, (int, float)) or not math.isfinite(seconds) \
                or seconds < 0:
            raise SessionError(f"{what} = {seconds!r}: must be a finite number of seconds >= 0")
        return round(seconds / self.dt)

    def _run(self, ticks: int, until: Callable[[State], bool] | None) -> Segment:
        self._flush()
        start = self.t
        n = self.scenario.robot.n
        worst = np.zeros(n)
        min_d, min_k = math.inf, math.inf
        events: list[Event] = []
        met, ended, done = False, False, 0
        for _ in range(ticks):
            if not self._tick():
                ended = True
                break
            done += 1
            state = self.state
            np.maximum(worst, state.f, out=worst)
            min_d, min_k = min(min_d, state.d), min(min_k, state.k)
            events.extend(state.events)
            if until is not None and until(state):
                met = True
                break
        return Segment(start, self.t, done, float(worst.max()) if done else 0.0, worst, min_d, min_k,
                       tuple(events), met, ended)

    def _tick(self) -> bool:
        """One tick of the run; False if the run ended (a RunEndedError is raised unless it completed)."""
        if self._result is not None:
            raise self._ended()
        assert self._steps is not None
        self._tick_events = []
        self._state = None
        try:
            next(self._steps)
        except StopIteration as done:
            self._finished(done.value)
            if self._result is not None and self._result.summary.get("stop_reason") != "completed":
                raise self._ended() from None
            return False
        return True

    def _ended(self) -> RunEndedError:
        result = self._result
        assert result is not None
        why = result.summary.get("stop_detail") or result.summary.get("stop_reason")
        return RunEndedError(f"the run ended at t = {result.summary.get('duration_s', 0):.3f} s: {why}", result)

    # --- acting on the run ----------------------------------------------------------------------
    def inject(self, kind: str, *, duration: float | None = None, servo: int | None = None,
               probability: float = 1.0, value: float | None = None, seed: int = 0) -> InjectedFault:
        """Inject a fault of ``kind`` (any of the scenario schema's ``[[faults]]`` kinds) now: it acts
        from the emulator's next check of time exactly as a declared fault with that ``at`` would.
        ``duration`` [s]; None: until :meth:`clear` (or the end). The fields are checked as a
        scenario file's are. SessionError where nothing emulates the wire (kinematic, direct, robot)."""
        from snake_hil.robot.io import check_wiring
        from snake_hil.scenario.loading import build_section

        progress = self._live_progress()
        if kind not in FAULT_KINDS:
            raise ScenarioError(f"inject({kind!r}): no such fault kind (known: {', '.join(FAULT_KINDS)})")
        port = progress.robot.faults
        if port is None:
            raise SessionError(f"inject({kind!r}): the {self.mode.name} run has no emulated wire to inject faults "
                               "on (lockstep and realtime/hil sessions have)")
        until_cleared = duration is None and not FAULT_KINDS[kind].open_ended
        table: dict[str, Any] = {"kind": kind, "at": 0.0, "probability": probability, "seed": seed,
                                 "duration": 1.0 if until_cleared else duration, "servo": servo, "value": value}
        table = {key: v for key, v in table.items() if v is not None}
        spec: FaultSpec = build_section(FaultSpec, table, "inject()", f"inject({kind!r})")
        if until_cleared:  # checked as a file's fault, then made to last until clear()
            spec = dataclasses.replace(spec, duration=math.inf)
            table["duration"] = None
        check_wiring(dataclasses.replace(self.scenario, faults=(spec,), source="inject()"), self.wiring)
        self._flush()
        handle = InjectedFault(port.inject(spec), spec, self.t, self)
        self.injected.append(handle)
        self._record_step({"action": "inject", "t": self.t, "fault": kind, "number": handle.number,
                           **{k: v for k, v in table.items() if k not in ("kind", "at")}})
        return handle

    def clear(self, fault: InjectedFault | str) -> None:
        """End an injected fault now (or the last injected one of a kind), from the next check of time."""
        port = self._live_progress().robot.faults
        if isinstance(fault, str):
            matching = [f for f in self.injected if f.kind == fault]
            if not matching:
                raise SessionError(f"clear({fault!r}): no {fault} fault was injected")
            fault = matching[-1]
        if port is None or fault not in self.injected:
            raise SessionError(f"clear({fault!r}): not a fault this session injected")
        self._flush()
        port.clear(fault.number)
        self._record_step({"action": "clear", "t": self.t, "fault": fault.kind, "number": fault.number})

    def steer(self, x: float, y: float, t: float | None = None) -> None:
        """A target for the head of a live path (``[reference] path = "live"``): at (x, y) [m], at run
        time ``t`` (None: ``live_delay`` after it arrives). Checked as every live target is (speed,
        order, jumps); refused ones are counted and logged by the run."""
        from snake_hil.robot.live import Target

        live = self._live_progress().live
        if live is None:
            raise SessionError('steer(): the scenario has no live path ([reference] path = "live")')
        live.push(Target(None if t is None else float(t), float(x), float(y)))
        if self._coalesced is None or self._coalesced["action"] != "steer":
            self._flush()
            self._coalesced = {"action": "steer", "t": self.t, "targets": 0, "first": [x, y]}
        self._coalesced["targets"] += 1
        self._coalesced["last"] = [x, y]

    # --- verdicts -------------------------------------------------------------------------------
    def expect(self, event: str, *, within: float, **fields: Any) -> Expectation:
        """Expect an ``event`` with these ``fields`` in the last tick run or within the next ``within``
        [s] (the ticks run until it comes); the expectation, recorded passed or not (nothing is raised)."""
        ticks = self._ticks_in(within, "expect within")
        start = self.t
        seen = next((e.t for e in self._tick_events if e.matches(event, **fields)), None)
        if seen is None:
            segment = self._run(ticks, lambda state: state.saw(event, **fields))
            seen = next((e.t for e in segment.events if e.matches(event, **fields)), None)
        expectation = Expectation(event, dict(fields), within, start, seen, seen is not None)
        self.expectations.append(expectation)
        self._event("script_expectation", **_fields_of(expectation))
        return expectation

    def measure(self, name: str, value: float, *, lower: float | None = None, upper: float | None = None,
                unit: str = "") -> Measurement:
        """Record a measured ``value`` against its limits (either may be None); the measurement (its
        ``passed``). A value that is not a finite number fails."""
        number = float(value)
        passed = math.isfinite(number) and (lower is None or number >= lower) and (upper is None or number <= upper)
        measurement = Measurement(name, number, lower, upper, unit, self.t, passed)
        self._flush()
        self.measurements.append(measurement)
        self._event("script_measurement", **_fields_of(measurement))
        return measurement

    # --- the record -----------------------------------------------------------------------------
    def _step(self, action: str, segment: Segment, **fields: Any) -> None:
        self._record_step({"action": action, "t": segment.start, "until": segment.end, "ticks": segment.ticks,
                           **fields, "max_f": segment.max_f, **({"ended": True} if segment.ended else {})})

    def _record_step(self, entry: dict[str, Any]) -> None:
        self.steps.append(entry)
        self._event("script_step", **{k: v for k, v in entry.items() if k != "t"})

    def _flush(self) -> None:
        if self._coalesced is not None:
            entry, self._coalesced = self._coalesced, None
            self._record_step(entry)

    def _event(self, kind: str, **fields: Any) -> None:
        if self._progress is not None and self._result is None:  # the event's own time is the session's
            self._progress.event(self.t, kind, **{key: v for key, v in fields.items() if key != "t"})

    def _heard(self, t: float, kind: str, fields: dict[str, Any]) -> None:
        event = Event(t, kind, dict(fields))
        self._tick_events.append(event)
        if len(self.events) < MAX_EVENTS_KEPT:
            self.events.append(event)

    @property
    def failures(self) -> list[str]:
        """Each failed measurement and expectation so far, described with its value and limits."""
        return [m.describe() for m in self.measurements if not m.passed] + \
               [e.describe() for e in self.expectations if not e.passed]

    def _outcome(self, error: BaseException | None) -> str:
        if isinstance(error, Terminated):
            return "terminated"
        if isinstance(error, KeyboardInterrupt):
            return "interrupted"
        if error is not None:
            return "error"
        return "failed" if self.failures else "passed"

    def _write_record(self, error: BaseException | None) -> None:
        assert self._result is not None
        summary = self._result.summary
        outcome = self._outcome(error)
        if outcome in ("passed", "failed") and summary.get("stop_reason") != "completed":
            outcome = "error"  # the run stopped under the script (a safe stop): not a verdict
        self.outcome = outcome
        self.error = _said(error) if error is not None else None
        record = {
            "scenario": self.scenario.name, "mode": summary.get("mode"), "seed": self.scenario.run.seed,
            "outcome": outcome, "error": self.error,
            "stop_reason": summary.get("stop_reason"), "stop_detail": summary.get("stop_detail"),
            "duration_s": summary.get("duration_s"),
            "steps": self.steps,
            "measurements": [_fields_of(m) for m in self.measurements],
            "expectations": [_fields_of(e) for e in self.expectations],
            "failed": self.failures,
        }
        with contextlib.suppress(OSError):  # a full disk: the summary says the folder's state
            write_text_atomically(self._result.run_dir / RECORD_NAME,
                                  json.dumps(json_safe(record), indent=1, allow_nan=False) + "\n")

    # --- helpers --------------------------------------------------------------------------------
    def _live_progress(self) -> LoopProgress:
        if self._progress is None:
            raise SessionError("the session has not started (use it in a with block)")
        if self._result is not None:
            raise self._ended()
        return self._progress

    def _robot_faults(self) -> Any:
        return None if self._progress is None else self._progress.robot.faults

    def _finished(self, result: RunResult) -> None:
        self._result = Result(result.run_dir, result.summary)

    def _install_sigterm(self) -> None:
        if threading.current_thread() is threading.main_thread():
            self._sigterm = signal.signal(signal.SIGTERM, raise_terminated)

    def _restore_sigterm(self) -> None:
        if self._sigterm is not None:
            signal.signal(signal.SIGTERM, self._sigterm)
            self._sigterm = None


def _said(error: BaseException | None) -> str:
    if error is None:
        return ""
    text = str(error).strip().splitlines()[0] if str(error).strip() else ""
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def _fields_of(item: Measurement | Expectation) -> dict[str, Any]:
    """A measurement or expectation as the record and its event say it (the expected event's kind
    as ``expected``: ``event`` names the event line itself)."""
    return {("expected" if key == "event" else key): (dict(value) if isinstance(value, Mapping) else value)
            for key, value in dataclasses.asdict(item).items()}


def session(scenario: Scenario | str | Path, mode: str = "lockstep", *, duration: float | None = None,
            out: str | Path = "runs", bus: Bus = None, port: str | None = None,
            mocap: str | None = None, mocap_interface: str | None = None, record: bool = True) -> Session:
    """A run that a script steps: ``with snake_hil.session(scenario, mode=...) as s: ...``.

    ``mode``: ``lockstep`` (emulated robot, virtual clock, deterministic), ``realtime`` (the plant
    in a process of its own on a pty or CAN group, wall clock; with ``port`` and ``mocap``: against
    those), ``robot`` (the physical robot at ``port`` / ``mocap``), or ``kinematic`` / ``direct``.
    ``duration`` overrides the scenario's (the most the session can run); ``bus`` a wiring file;
    ``out`` where the run folder goes; ``record``: write run.mcap."""
    return Session(scenario, mode, duration=duration, out=out, bus=bus, port=port, mocap=mocap,
                   mocap_interface=mocap_interface, record=record)

