"""WiredRobot: the run loop's view of a robot on the wire -- emulated or physical, the same code.

It measures w from a mocap source and (phi, psi) from the chain client of the wiring's bus
(:class:`~snake_hil.robot.chain.JointChain`), detects faults from what the bus and the NatNet
client show, lets the safety supervisor decide (hold, degrade,
safe stop), and applies the controller's output -- yaw rates (Goal Velocity or integrated Goal
Position) and the pitch PI law (16) towards the set-points of the mode in force -- as one group
write per tick. The far side (emulator in process, plant process on a pty, the robot) and the
clock (virtual or wall) are the run mode's choice; see :mod:`snake_hil.run_modes`.

Torque is enabled by :meth:`WiredRobot.activate`, which the run loop calls once the run folder
exists, and every way out of the loop ends in :meth:`WiredRobot.deactivate`, the safe stop.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from snake_hil.clock import Clock, WallClock
from snake_hil.config import ConfigError
from snake_hil.control.controller import ControlOutput, PathTrackingController
from snake_hil.control.safety import SafetySupervisor
from snake_hil.model.geometry import FloatArray
from snake_hil.robot.actuation import ActuationStage, chain_limits
from snake_hil.robot.chain import ChainError, JointChain, StopReport, chain_class, check_wiring_covers
from snake_hil.robot.commands import CommandRecord
from snake_hil.robot.interface import RobotInterface
from snake_hil.robot.mocap import MocapClientConfig, MocapSource
from snake_hil.run_setup import RunSetup
from snake_hil.scenario import Scenario, ScenarioError
from snake_hil.scenario.faults import FAULT_KINDS, check_fault_servos
from snake_hil.scheduling import CONTROLLER_PRIORITY, Scheduling, release, request_realtime
from snake_hil.wire.wiring import AnyWiring

log = logging.getLogger(__name__)

#: the robot starts further than this from the scenario's initial posture: warn [rad]
START_POSTURE_TOLERANCE = 0.05


class PoseInput(Protocol):
    def latest(self) -> Any: ...
    def close(self) -> None: ...


class Pacer(Protocol):
    """Waits until the next tick; returns True if the tick's deadline was already missed."""

    #: how far past its deadline the last tick ended [s] (negative: early)
    lateness: float

    def restart(self) -> None: ...

    def wait_until(self, t: float) -> bool: ...


class WallPacer:
    """Real-time pacing: sleep to the start + t; a tick that starts late is a deadline miss."""

    def __init__(self, clock: Clock | None = None, tolerance: float = 0.002) -> None:
        self.clock = clock or WallClock()
        self.start = self.clock.now()
        self.tolerance = tolerance

    def restart(self) -> None:
        self.start = self.clock.now()

    #: how far past its deadline the last tick ended [s] (negative: early)
    lateness = 0.0

    def wait_until(self, t: float) -> bool:
        remaining = self.start + t - self.clock.now()
        self.lateness = -remaining
        if remaining > 0:
            time.sleep(remaining)
            return False
        return -remaining > self.tolerance


class InstantPacer:
    """No waiting: the far side runs on the same virtual clock (lockstep)."""

    lateness = 0.0

    def restart(self) -> None:
        pass

    def wait_until(self, t: float) -> bool:
        return False


@dataclass
class LoopCounters:
    ticks: int = 0
    deadline_misses: int = 0
    #: deadline misses on ticks a mode decision overlapped (computing in the worker at any time)
    deadline_misses_while_deciding: int = 0
    stale_mocap_ticks: int = 0
    #: the latest a tick ended past its deadline [s]
    worst_lateness: float = 0.0


#: deadline misses written to the events file, each with where its tick's time went (the
#: summary counts them all)
MAX_DEADLINE_MISS_EVENTS = 100


@dataclass
class TickPhases:
    """Wall-clock time of one real-time tick's phases [s], to say where a deadline miss came from."""

    started: float = 0.0  # perf_counter at the start of measure()
    read: float = 0.0  # the chain's sync read (and the mocap sample)
    poll: float = 0.0  # the hardware poll (0 on the ticks without one)
    measured: float = 0.0  # perf_counter at the end of measure()
    control: float = 0.0  # from measure() to apply(): the controller and the run loop's log
    write: float = 0.0  # pitch law and the chain's write

    def record(self) -> dict[str, float]:
        return {f"{name}_ms": round(1e3 * value, 3) for name, value in
                (("read", self.read), ("poll", self.poll), ("control", self.control), ("write", self.write))}


def check_wiring(scenario: Scenario, wiring: AnyWiring) -> None:
    """The wiring drives every joint, every fault that names a servo names one of its IDs, and the
    faults act on the wiring's bus (Dynamixel bus faults on a Dynamixel chain, CAN faults on a
    CANopen chain)."""
    check_wiring_covers(scenario.robot.n, wiring)
    bus = chain_class(wiring.bus).fault_target
    chains = {"bus": "a Dynamixel chain", "can": "a CANopen chain"}
    misplaced = sorted({f.kind for f in scenario.faults if FAULT_KINDS[f.kind].target in chains.keys() - {bus}})
    if misplaced:
        other = FAULT_KINDS[misplaced[0]].target
        fitting = ", ".join(kind for kind, info in FAULT_KINDS.items() if info.target == bus)
        raise ScenarioError(f"{scenario.source}: faults {misplaced} act on {chains[other]}, but {wiring.source} "
                            f"wires {chains[bus]} (its faults: {fitting})")
    try:
        check_fault_servos(scenario.faults, [s.id for s in wiring.servos], wiring.source)
    except ConfigError as err:
        raise ScenarioError(f"{scenario.source}: [{err.field}] = {err.value!r}: {err.problem}") from None


def chain_for(scenario: Scenario, wiring: AnyWiring, url: str, transport: Any = None,
              run_clock: Clock | None = None) -> JointChain:
    """The scenario's chain client for the wiring's bus (:data:`snake_hil.robot.chain.CHAIN_CLIENTS`)
    on ``url``, opened (locked) and checked -- torque still off.

    A CANopen wiring's client opens ``url`` (``interface:channel``, see
    :func:`snake_hil.ports.can_url`; empty: the wiring's own), or runs on ``transport``, an open
    python-can bus (lockstep). ``run_clock``: the run's clock where it is not the wall's (its
    trace is stamped on it). The wiring must have passed :func:`check_wiring`."""
    chain = chain_class(wiring.bus).for_wiring(wiring, scenario.robot.n, url, yaw_command=scenario.run.yaw_command,
                                               limits=chain_limits(scenario), dt=scenario.run.control_period,
                                               transport=transport)
    chain.run_clock = run_clock
    if run_clock is not None:  # lockstep: late ticks are measured on the run's time, as the run is repeatable
        chain.clock = run_clock
    chain.open(keep_startup=True)  # the model check's exchanges for the run's recording, which opens later
    try:
        chain.check()
    except BaseException:
        chain.close()
        raise
    return chain


class WiredRobot(RobotInterface):
    """The controller's I/O on the wire for the shared run loop (see :func:`snake_hil.loop.run_loop`)."""

    supervisor: SafetySupervisor

    def __init__(self, mode: str, scenario: Scenario, setup: RunSetup, chain: JointChain, mocap: PoseInput,
                 pacer: Pacer, advance: Callable[[float], None] | None = None, wall: Clock | None = None,
                 on_close: Callable[[], None] | None = None, extra_summary: dict[str, Any] | None = None) -> None:
        self.run_mode = mode
        self.scenario = scenario
        self.setup = setup
        self.chain = chain
        self.mocap = mocap
        self.pacer = pacer
        self._advance = advance  # lockstep: steps the in-process plant to t
        self._on_close = on_close  # lockstep: closes the in-process plant after the chain
        #: called once the run's clock starts (torque on, t = 0)
        self.on_start: Callable[[], None] | None = None
        self._extra_summary = extra_summary or {}  # lockstep: what the run drew
        self.actuation = ActuationStage(scenario, setup.geom)
        self.counters = LoopCounters()
        self._last_w: FloatArray | None = None
        self._wall = wall or WallClock()
        self._wall_start = self._wall.now()
        self._reading: Any = None
        self.safety = scenario.safety
        self.supervisor = SafetySupervisor(scenario.safety)
        self._t = 0.0
        #: next times to read every servo's Hardware Error Status and Bus Watchdog (on different
        #: ticks, half a poll apart: one extra sync read on a tick, not two)
        self._next_hw_poll = 0.0
        self._next_watchdog_poll = 0.5 * scenario.safety.hardware_poll
        self._next_nmt_restart = 0.0
        self._events: Any = None
        self._controller: PathTrackingController | None = None
        self._previous_w: FloatArray | None = None
        self.stop_report: StopReport | None = None
        self._closed = False
        self._phases = TickPhases()
        self._commands: CommandRecord | None = None
        self._tick_clock = 0.0
        self._read_clock = 0.0
        self._deciding_at_start = False
        self._submitted_at_start = 0
        #: the format of the bus's trace, where the chain keeps one (its ``trace_formats``)
        self.can_trace = "asc"
        #: the loop thread's scheduling on the wall clock (:mod:`snake_hil.scheduling`); None in lockstep
        self.scheduling: Scheduling | None = None

    @property
    def wall_clock(self) -> bool:
        """Paced by the wall clock (real time): mode decisions are then computed ahead."""
        return isinstance(self.pacer, WallPacer)

    @property
    def detected(self) -> list[tuple[float, str]]:
        return self.supervisor.detected

    @property
    def mocap_source(self) -> PoseInput:
        return self.mocap

    @property
    def protocol(self) -> int:
        protocol = self.chain.protocol
        return protocol if protocol in (1, 2) else 2

    @property
    def servo_models(self) -> dict[int, Any]:
        return self.chain.servo_models

    @property
    def can_layout(self) -> Any:
        return self.chain.frame_layout

    def configure(self, events: Any, controller: PathTrackingController) -> None:
        """Called by the run loop: where to log events, and the controller to degrade."""
        self._events = events
        self.supervisor.events = events
        self._controller = controller

    def open_records(self, run_dir: Path) -> None:
        """Called by the run loop with the run folder: a CAN chain records its frames there
        (``bus.asc`` or ``bus.blf``: :attr:`can_trace`)."""
        self._commands = CommandRecord(run_dir, self.setup.geom.n)
        formats = self.chain.trace_formats
        if formats:
            if self.can_trace not in formats:
                raise ValueError(f"CAN trace format {self.can_trace!r}: choose one of {', '.join(formats)}")
            self.chain.record_trace(run_dir / f"bus.{self.can_trace}")

    def record_packets(self, sink: Callable[[tuple[str, bytes]], None] | None) -> None:
        """Called by the run loop with its recording's sink, or None without one: the chain hands it
        its wire's traffic from its opening on (a Dynamixel port's bytes, the model check's PINGs
        included; a CAN bus's frames, the set-up's SDOs included), or stops keeping it."""
        self.chain.tap(sink)

    def event(self, kind: str, **data: Any) -> None:
        """Log an event at the current tick (also for the emulators' fault injection in lockstep)."""
        if self._events is not None:
            self._events(self._t, kind, **data)

    def activate(self) -> None:
        """The first mode decision (robot at rest), then torque on (the run folder exists by now),
        Bus Watchdog armed, start posture checked, and the clock starts."""
        w = self.mocap.latest().w
        if self._controller is not None and w is not None:  # the decision for t = 0, before torque and the clock
            self._controller.begin(w, self.chain.first_reading().phi)
        if self.wall_clock:  # the loop thread, from torque on to the end of the safe stop
            self.scheduling = request_realtime(CONTROLLER_PRIORITY, "control loop")
        self._reading = self.chain.start()
        self.actuation.restart_goals(self._reading.phi)
        self.chain.arm_watchdog(self.safety.bus_watchdog)
        self._check_start_posture(self._reading.phi)
        self.pacer.restart()
        self._wall_start = self._wall.now()
        if self.on_start is not None:  # the run's t = 0 (hil: the plant process counts its faults from it)
            self.on_start()

    def _check_start_posture(self, phi: FloatArray) -> None:
        phi_d = self.setup.reference.sample(0.0).phi_d
        deviation = np.abs(phi - phi_d)
        worst = int(np.argmax(deviation))
        if deviation[worst] > START_POSTURE_TOLERANCE:
            log.warning("the robot starts %.3f rad from the scenario's initial posture at yaw%d (%d of %d yaw "
                        "joints beyond %.2f rad): a previous run may have left it there; the controller pulls it "
                        "onto the path from where it is", deviation[worst], worst + 1,
                        int((deviation > START_POSTURE_TOLERANCE).sum()), len(deviation), START_POSTURE_TOLERANCE)
            self.event("start_posture_mismatch", worst_joint=f"yaw{worst + 1}",
                       deviation_rad=round(float(deviation[worst]), 6),
                       phi=[round(float(v), 6) for v in phi], phi_d=[round(float(v), 6) for v in phi_d])

    def _observe(self, fault: str, present: bool, **data: Any) -> None:
        try:
            self.supervisor.observe(self._t, fault, present, **data)
        finally:
            if self._controller is not None:
                self._controller.hold_mode = self.supervisor.holding

    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        phases = self._phases
        phases.started = time.perf_counter()
        self._tick_clock = self.chain.clock.now()
        phases.poll = 0.0
        controller = self._controller
        self._deciding_at_start = controller is not None and controller.deciding
        self._submitted_at_start = controller.decisions_submitted if controller is not None else 0
        sample = self.mocap.latest()
        stale = sample.stale or sample.w is None
        if stale:
            self.counters.stale_mocap_ticks += 1
        w = sample.w if sample.w is not None else self._last_w
        if w is None:
            raise RuntimeError("no valid head pose from the motion capture yet")
        self._last_w = w
        self._reading = self.chain.read()
        self._read_clock = self.chain.clock.now() - self._tick_clock
        phases.read = time.perf_counter() - phases.started
        if self.chain.port_lost is not None:  # nothing can reach the servos any more
            self.supervisor.stop_now(self._t, "port_lost", f"the port failed: {self.chain.port_lost}",
                                     detail=self.chain.port_lost)
        if self._reading.ok:  # not while reads time out; one poll a tick, the longest due first
            due = [(when, poll) for when, poll in ((self._next_hw_poll, self._poll_hardware_errors),
                                                   (self._next_watchdog_poll, self._poll_watchdogs))
                   if self._t >= when - 1e-9]
            if due:
                min(due, key=lambda item: item[0])[1]()
                phases.poll = time.perf_counter() - phases.started - phases.read
        self._observe("mocap_stale", stale, age=round(sample.age, 6) if sample.w is not None else None)
        step = float(np.hypot(*(w[:2] - self._previous_w[:2]))) if self._previous_w is not None else 0.0
        self._previous_w = w
        self._observe("mocap_jump", step > self.safety.mocap_jump)
        implausible = self._reading.implausible
        self._observe("bus_read", not self._reading.ok and not implausible, failed=self._reading.failures)
        # a reading the joints cannot have made: held (the last good one), reported, never driven from
        self._observe("feedback_implausible", bool(implausible), reason=implausible)
        lost = self.chain.lost_nodes()
        self._observe("node_lost", bool(lost), nodes=lost)
        doubled = self.chain.second_producers()  # two senders of one node's frames: hold, then stop
        self._observe("second_producer", bool(doubled), nodes=doubled)
        stopped = self.chain.not_operational()
        self._observe("node_not_operational", bool(stopped), nodes={str(k): v for k, v in stopped.items()})
        if stopped and self.safety.restart_stopped_nodes and self._t >= self._next_nmt_restart - 1e-9:
            self._next_nmt_restart = self._t + self.safety.hardware_poll
            log.warning("restarting node(s) %s (NMT Start): %s", sorted(stopped), stopped)
            self.chain.restart_nodes(sorted(stopped))
        if self._reading.ok:  # a drive that stopped driving (a foreign controlword, a local stop), named
            idle = self.chain.not_enabled()
            self._observe("drive_not_enabled", bool(idle), servos={str(k): v for k, v in idle.items()})
        emergencies = self.chain.emergencies()
        if emergencies:  # a drive's own error report (EMCY): stop at once, with its error code
            codes = {node: f"0x{code:04X}" for node, code in emergencies.items()}
            self.supervisor.stop_now(self._t, "hardware_error", f"EMCY from drive(s) {codes}", servos=codes,
                                     source="EMCY")
        phases.measured = time.perf_counter()
        return w, self._reading.phi, self._reading.psi

    def _poll_hardware_errors(self) -> None:
        """Hardware Error Status of every servo, every ``hardware_poll`` seconds."""
        self._next_hw_poll = self._t + self.safety.hardware_poll
        try:
            errors = self.chain.hardware_errors()
        except ChainError:  # the port failed during the poll: the next read finds it
            errors = {}
        self._observe_communication()
        if errors:
            self.supervisor.stop_now(self._t, "hardware_error", f"hardware error on servo(s) {sorted(errors)}",
                                     servos=errors)

    def _observe_communication(self) -> None:
        """A confirmation that got no answer: a communication fault (hold, asked again next poll)."""
        failed = self.chain.communication_faults()
        self._observe("confirmation_unanswered", bool(failed), servos={str(k): v for k, v in failed.items()})

    def _poll_watchdogs(self) -> None:
        """Bus Watchdog of every servo, every ``hardware_poll`` seconds (between the error polls)."""
        self._next_watchdog_poll = self._t + self.safety.hardware_poll
        try:
            expired = self.chain.expired_watchdogs()
        except ChainError:
            expired = []
        self._observe_communication()
        if expired:  # the bus was silent too long: the servos stopped; re-arm them and go on
            self._observe("watchdog_expired", True, servos=expired)
            try:
                self.chain.rearm_watchdog(expired)
                self.actuation.restart_goals(self.chain.last_reading.phi)  # goals from where they stopped
                self._observe("watchdog_expired", False)
            except ChainError as err:  # still expired: the bound ends the run
                log.warning("re-arming the Bus Watchdog failed: %s", err)

    def apply(self, t: float, dt: float, out: ControlOutput) -> None:
        phases = self._phases
        applying = time.perf_counter()
        phases.control = applying - phases.measured
        w = self._last_w if self._last_w is not None else np.zeros(3)
        command = self.actuation.command(t, dt, w, self._reading.phi, self._reading.psi, out,
                                         holding=self.supervisor.holding)
        if self.chain.run_clock is not None:  # a virtual clock: the tick's own delay after its time
            sent = t + self.chain.clock.now() - self._tick_clock
        else:  # the wall clock: when it left, on the run's time (a late tick's delay included)
            sent = self._wall.now() - self._wall_start
        self.chain.write(command)
        self.actuation.sent(self.chain.yaw_goal_sent)
        if self._commands is not None:
            goal = self.chain.yaw_goal_sent if self.chain.yaw_goal_sent is not None else command.yaw_goal
            self._commands.write(t, sent, self._read_clock, goal, command.yaw_rate, command.pitch_rate)
        phases.write = time.perf_counter() - applying
        self.counters.ticks += 1
        self._t = t + dt
        if self._advance is not None:
            self._advance(t + dt)
        # a decision that ran during any part of the tick: computing when it began or ends, or
        # handed out (and maybe finished) in between
        controller = self._controller
        deciding = self._deciding_at_start or (controller is not None and (
            controller.deciding or controller.decisions_submitted != self._submitted_at_start))
        if self.pacer.wait_until(t + dt):
            self._deadline_missed(t, self.pacer.lateness, deciding)

    def _deadline_missed(self, t: float, lateness: float, deciding: bool) -> None:
        """Count a tick that ended past its deadline; the first ones are events with its phases."""
        counters = self.counters
        counters.deadline_misses += 1
        if deciding:
            counters.deadline_misses_while_deciding += 1
        counters.worst_lateness = max(counters.worst_lateness, lateness)
        if counters.deadline_misses <= MAX_DEADLINE_MISS_EVENTS:
            self.event("deadline_miss", tick_t=round(t, 6), late_ms=round(1e3 * lateness, 3), deciding=deciding,
                       **self._phases.record(), last=counters.deadline_misses == MAX_DEADLINE_MISS_EVENTS)

    def summary(self) -> dict[str, Any]:
        wall = self._wall.now() - self._wall_start
        report = self.stop_report
        return {
            "loop_hz": self.counters.ticks / wall if wall > 0 else None,
            "monotonic_start": self._wall_start,  # the wall clock at t = 0 (another process's records align to it)
            "deadline_misses": self.counters.deadline_misses,
            "deadline_misses_while_deciding": self.counters.deadline_misses_while_deciding,
            "deadline_miss_worst_ms": round(1e3 * self.counters.worst_lateness, 3),
            "stale_mocap_ticks": self.counters.stale_mocap_ticks,
            "bus_read_failures": self.chain.read_failures,
            "startup_retries": dict(self.chain.startup.retries),
            "bus_write_failures": self.chain.write_failures,
            "yaw_command": self.chain.yaw_command,
            "protocol": self.chain.wiring.protocol,
            "implausible_readings": self.chain.implausible_readings,
            "pitch_setpoint_updates": self.actuation.schedule.updates,
            "faults_detected": [{"t": round(t, 6), "fault": name} for t, name in self.detected],
            "servos_stopped": list(report.stopped) if report else [],
            "servos_not_stopped": list(report.not_stopped) if report else [],
            "safe_stop_detail": report.detail if report else "",
            "mocap_rejected_datagrams": getattr(self.mocap.latest(), "rejected", 0),
            **self.chain.bus_summary(),
            **({"scheduling": {"controller": self.scheduling.as_dict()}} if self.scheduling is not None else {}),
            **self._extra_summary,
        }

    def deactivate(self) -> None:
        """The safe stop (every servo on its own), then the port and the mocap source; never raises."""
        if self._closed:
            return
        self._closed = True
        try:
            self.stop_report = self.chain.stop()
            if self.stop_report.not_stopped:
                self.event("safe_stop_incomplete", servos=list(self.stop_report.not_stopped),
                           detail=self.stop_report.detail)
        except Exception:
            log.exception("safe stop failed")
        if self.scheduling is not None:
            release(self.scheduling)
        if self._commands is not None:
            self._commands.close()
        for closing in (self.chain.close, self.mocap.close, self._on_close):
            if closing is None:
                continue
            try:
                closing()
            except Exception:
                log.exception("error while closing")


class MocapAddressError(ValueError):
    """A mocap address that is not ``host[:port]`` (one line, before anything starts)."""


def parse_mocap_address(text: str) -> tuple[str, int]:
    """``host[:port]`` -> (host, command port); raises MocapAddressError naming the text."""
    host, _, port = text.rpartition(":") if ":" in text else (text, "", "")
    if not port:
        return host or "127.0.0.1", 1510
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise MocapAddressError(f"--mocap {text!r}: the port must be a number 1..65535")
    return host or "127.0.0.1", int(port)


def connect_mocap(address: str, interface: str | None = None, pose_timeout: float = 2.0,
                  frame_port: str = "announced") -> MocapSource:
    """The mocap source on ``host[:port]``, connected and streaming a tracked pose (else TimeoutError).
    ``frame_port``: see :attr:`MocapClientConfig.frame_port`."""
    host, command_port = parse_mocap_address(address)
    config = MocapClientConfig(server=host, command_port=command_port, local=interface, frame_port=frame_port)
    source = MocapSource(config).connect()
    deadline = time.monotonic() + pose_timeout
    while source.latest().w is None and time.monotonic() < deadline:
        time.sleep(0.01)
    if source.latest().w is None:  # before torque is enabled
        source.close()
        raise TimeoutError(f"the NatNet server at {address} answers but sent no tracked pose of rigid body "
                           f"{config.rigid_body_id} within {pose_timeout:g} s")
    return source


def on_the_wire(mode: str, scenario: Scenario, setup: RunSetup, wiring: AnyWiring, port: str, mocap: str,
                interface: str | None = None, frame_port: str = "announced") -> WiredRobot:
    """WiredRobot against any port URL and mocap host, on the wall clock; everything that can fail
    before torque is checked here (wiring, port and its lock, servo models, mocap pose)."""
    check_wiring(scenario, wiring)
    chain = chain_for(scenario, wiring, port)
    try:
        source = connect_mocap(mocap, interface, frame_port=frame_port)
    except BaseException:
        chain.close()
        raise
    return WiredRobot(mode, scenario, setup, chain, source, WallPacer())


def dry_run(port: str, wiring: AnyWiring, n: int, mocap: str | None = None, interface: str | None = None,
            frame_port: str = "announced") -> list[str]:
    """Connect, check every servo's model and read positions without enabling torque; with a
    ``mocap`` address also the Motive stream (handshake and a tracked head pose), as a run checks
    it before torque. Raises what a run would (ChainError, PortError, MocapConnectError, TimeoutError)."""
    check_wiring_covers(n, wiring)
    chain = chain_class(wiring.bus).for_wiring(wiring, n, port)
    chain.open()
    try:
        lines = chain.describe()
    finally:
        chain.close()
    if mocap is None:
        return [*lines, "mocap: not checked (give --mocap HOST[:PORT] to check the Motive stream)"]
    source = connect_mocap(mocap, interface, frame_port=frame_port)
    try:
        w = source.latest().w
        if w is None:  # connect_mocap waited for one; the stream stopped since
            raise TimeoutError(f"the NatNet server at {mocap} stopped streaming the tracked pose")
        rigid_body = source.config.rigid_body_id
    finally:
        source.close()
    return [*lines, f"mocap {mocap}: rigid body {rigid_body} tracked at x = {w[0]:.3f} m, y = {w[1]:.3f} m, "
                    f"theta = {w[2]:.3f} rad"]
