"""The robot contract: one base class for the joint chain of every bus, and the registry of buses.

A chain client is the controller's view of the robot's joints behind one port, in SI units. Its
lifecycle is fixed here, in the manner of ros2_control's hardware interface and python-can's
``BusABC``, and every bus follows it:

``open`` (port or interface, locked) -> ``check`` (every wired servo answers with its model) ->
``start`` = configure (torque off) -> first reading -> hold at it -> activate (torque on) ->
``read`` / ``write`` once per tick -> ``stop`` (the safe stop: hold, then each servo off on its
own, retried, confirmed) -> ``close``.

The base class owns the outline, the counters and the rules that hold on every bus: a reading
is checked for plausibility before the controller sees it (:class:`FeedbackCheck`: non-finite
values, a step larger than the joint's speed limit allows since the last good reading, a reading
older than the last), and an implausible one is held, counted and reported, never driven. A bus
client implements only its bus's hooks (the ``_``-prefixed abstract methods). The limits on the
commands are not applied here: :mod:`snake_hil.robot.actuation` applies them once per tick for
every run mode, and a chain only encodes what it is given.

Buses are found by the wiring file's ``bus`` value in :data:`CHAIN_CLIENTS`, names of
``"module:class"`` imported on use.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from snake_hil.buses import BUS_TYPES, imported
from snake_hil.clock import Clock, WallClock
from snake_hil.config import ConfigError, require_positive
from snake_hil.model.geometry import FloatArray
from snake_hil.robot.startup import StartupRetry, TransientMissError

log = logging.getLogger(__name__)

__all__ = [
    "CHAIN_CLIENTS",
    "ChainError",
    "ChainLimits",
    "FeedbackCheck",
    "JointChain",
    "JointCommand",
    "JointReading",
    "StopReport",
    "chain_class",
    "check_wiring_covers",
    "speed_cap",
]

#: the wiring file's ``bus`` value -> its chain client, ``"module:class"`` (imported on use; one
#: line per bus in :data:`snake_hil.buses.BUS_TYPES`)
CHAIN_CLIENTS: dict[str, str] = {name: bus.client for name, bus in BUS_TYPES.items()}


class ChainError(RuntimeError):
    """The chain does not match its wiring or does not answer; the message names the servo."""


@dataclass(frozen=True)
class ChainLimits:
    """Safety limits on every joint command (applied by the actuation stage in every mode), and the
    margin of the feedback plausibility check."""

    max_speed: float = 3.0  # rad/s, any joint
    yaw_limit: float = 1.9  # rad, |phi|
    pitch_limit: float = 0.3  # rad, |psi|
    #: a joint may move this much more than its speed limit allows between two readings [rad]
    #: (a servo catching up on its goal, encoder quantisation, a push from outside)
    feedback_margin: float = 0.1

    def __post_init__(self) -> None:
        require_positive(self, "max_speed", "yaw_limit", "pitch_limit", "feedback_margin")


@dataclass(frozen=True)
class JointReading:
    """Joint angles [rad] of one read; ``ok`` False: a failed or refused read (the last good values)."""

    phi: FloatArray
    psi: FloatArray
    ok: bool
    failures: int
    #: why the read was refused by the plausibility check ("" when it was not)
    implausible: str = ""


@dataclass(frozen=True)
class JointCommand:
    """One tick's command, already limited (:mod:`snake_hil.robot.actuation`): yaw and pitch rates
    [rad/s] and, for position-commanded yaw joints, their goals [rad]; ``dt`` the control period."""

    yaw_rate: FloatArray
    pitch_rate: FloatArray
    yaw_goal: FloatArray
    dt: float = 0.0

    @classmethod
    def hold(cls, reading: JointReading) -> JointCommand:
        """Zero rates, goals where the joints are."""
        return cls(np.zeros_like(reading.phi), np.zeros_like(reading.psi), reading.phi.copy())


@dataclass(frozen=True)
class StopReport:
    """What the safe stop achieved: servos confirmed torque off, and those it could not reach."""

    stopped: tuple[int, ...]
    not_stopped: tuple[int, ...]
    detail: str = ""

    @property
    def complete(self) -> bool:
        return not self.not_stopped


@dataclass
class FeedbackCheck:
    """Whether a reading can be true of the joints: finite, no joint further from its last good
    angle than the speed limit allows in the time between (plus ``ChainLimits.feedback_margin``),
    and not older than the last reading. The time between is the larger of the control periods
    and the time since the last good reading on the chain's clock (a late tick on the wall clock),
    passed in as ``now`` (None: the control periods alone)."""

    limits: ChainLimits
    dt: float
    #: readings refused, by reason (``non_finite``, ``step``, ``stale``)
    refused: dict[str, int] = field(default_factory=dict)
    _last: FloatArray | None = None
    _last_stamp: float | None = None
    _periods: int = 0
    _last_wall: float | None = None

    def reset(self, angles: FloatArray | None = None, stamp: float | None = None, now: float | None = None) -> None:
        """Start over from ``angles`` (a reading taken outside the checks: before torque, after a re-arm)."""
        self._last = None if angles is None else np.array(angles, dtype=float)
        self._last_stamp = stamp
        self._periods = 0
        self._last_wall = now

    def missed(self) -> None:
        """A control period passed without a reading (the next may have moved further)."""
        self._periods += 1

    def problem(self, angles: FloatArray, stamp: float | None = None, now: float | None = None) -> str:
        """"" if ``angles`` (every joint, yaw then pitch) is plausible -- then it becomes the last --
        else why not, naming the joint index."""
        angles = np.asarray(angles, dtype=float)
        reason = ""
        if not np.isfinite(angles).all():
            worst = int(np.flatnonzero(~np.isfinite(angles))[0])
            reason = f"non_finite: joint {worst} reads {angles[worst]}"
            key = "non_finite"
        elif stamp is not None and self._last_stamp is not None and stamp < self._last_stamp:
            reason = f"stale: sampled {self._last_stamp - stamp:.6f} s before the last reading"
            key = "stale"
        elif self._last is not None:
            wall = now - self._last_wall if now is not None and self._last_wall is not None else 0.0
            elapsed = max((self._periods + 1) * self.dt, wall)
            allowed = self.limits.max_speed * elapsed + self.limits.feedback_margin
            step = np.abs(angles - self._last)
            worst = int(np.argmax(step))
            if step[worst] > allowed:
                reason = (f"step: joint {worst} moved {step[worst]:.4f} rad in {elapsed:.4f} s "
                          f"(at most {allowed:.4f} rad at {self.limits.max_speed:g} rad/s)")
                key = "step"
        if reason:
            self.refused[key] = self.refused.get(key, 0) + 1
            self._periods += 1
            return reason
        self._last = angles
        self._last_stamp = stamp if stamp is not None else self._last_stamp
        self._periods = 0
        self._last_wall = now
        return ""


@dataclass(frozen=True)
class RawReading:
    """What a bus hook read: every joint's angle (yaw then pitch) and when it was sampled (the bus's
    own stamp, None where the bus has none); ``failures`` joints without an answer (angles unused)."""

    angles: FloatArray | None
    failures: int = 0
    stamp: float | None = None


class JointChain(ABC):
    """Yaw and pitch servos of one n-link robot behind one port or CAN bus (see the module docstring).

    Subclasses set :attr:`bus` and implement the ``_``-prefixed hooks; the public methods are the
    contract the robot I/O relies on (:class:`snake_hil.robot.io.WiredRobot`)."""

    #: the wiring file's ``bus`` value this client serves
    bus: ClassVar[str] = ""
    #: the ``target`` of the scenario's fault kinds that act on this bus (:mod:`snake_hil.scenario.faults`)
    fault_target: ClassVar[str] = ""
    #: the file suffixes a run folder's trace of the bus may have (none: the bus keeps no trace)
    trace_formats: ClassVar[tuple[str, ...]] = ()
    #: this many exchanges in a row raising from the port: the device is gone (unplugged, plant exited)
    PORT_LOST_AFTER = 3

    def __init__(self, wiring: Any, n: int, yaw_command: str = "velocity", limits: ChainLimits | None = None,
                 dt: float = 0.02) -> None:
        if yaw_command not in ("velocity", "position"):
            raise ConfigError("yaw_command", yaw_command, "must be 'velocity' or 'position'")
        self.wiring = wiring
        self.n = n
        self.yaw_command = yaw_command
        self.limits = limits or ChainLimits()
        #: the control period [s]
        self.dt = dt
        self.yaw = [wiring.by_joint(f"yaw{i}") for i in range(1, n)]
        self.pitch = [wiring.by_joint(f"pitch{i}") for i in range(2, n + 1)]
        self.servos = self.yaw + self.pitch
        self._last = JointReading(np.zeros(n - 1), np.zeros(n - 1), False, 0)
        self._torque = False
        self.read_failures = 0
        self.write_failures = 0
        #: reads refused by the plausibility check (also counted in read_failures)
        self.implausible_readings = 0
        self.feedback = FeedbackCheck(self.limits, dt)
        #: the clock the plausibility check measures late ticks by (the wall clock on the robot)
        self.clock: Clock = WallClock()
        #: the run's clock where it is not the wall's (lockstep's virtual time): what a bus that keeps
        #: a trace stamps its frames on; set before :meth:`open`. None: the wall clock
        self.run_clock: Clock | None = None
        #: the exchanges before torque are tried again when they miss (counted in its ``retries``)
        self.startup = StartupRetry()
        #: exchanges in a row whose port raised, and the last such error
        self._port_errors = 0
        self.last_port_error: str | None = None
        #: the yaw goals the last write sent (a bus may keep them closer to the joints than asked:
        #: Protocol 1.0's stepped goals), for the actuation stage to go on from
        self.yaw_goal_sent: FloatArray | None = None

    # --- state -------------------------------------------------------------------------------
    @property
    def port_lost(self) -> str | None:
        """Why the port counts as gone, or None. One exception (another process touched the port)
        is an ordinary failed exchange; several in a row are a vanished device."""
        return self.last_port_error if self._port_errors >= self.PORT_LOST_AFTER else None

    @property
    def torque_enabled(self) -> bool:
        """Torque was enabled by :meth:`start` and not yet turned off by :meth:`stop`."""
        return self._torque

    @property
    def last_reading(self) -> JointReading:
        return self._last

    @property
    def servo_models(self) -> dict[int, Any]:
        """Each wired servo's model by its ID, where the bus has a register table (the recording's names)."""
        return {}

    @property
    def protocol(self) -> int | None:
        """The Dynamixel protocol of the chain (its recording decodes packets by it); None off Dynamixel."""
        return None

    @property
    def frame_layout(self) -> Any:
        """What the recording decodes a CAN bus's frames by (a
        :class:`~snake_hil.wire.canopen.describe.FrameLayout`); None on a bus of packets."""
        return None

    @classmethod
    @abstractmethod
    def for_wiring(cls, wiring: Any, n: int, url: str = "", *, yaw_command: str = "velocity",
                   limits: ChainLimits | None = None, dt: float = 0.02, transport: Any = None) -> JointChain:
        """The client of ``wiring`` on ``url`` (the bus's own URL form; empty: the wiring's own), or
        on ``transport``, an open bus object the caller owns (lockstep's in-process CAN bus)."""

    @classmethod
    def url_in_wiring(cls, wiring: Any) -> str:
        """The robot's port or bus as its wiring file names it (--port's default), "" if none; ChainError
        if the wiring's bus cannot be opened by name alone."""
        return ""

    # --- lifecycle ---------------------------------------------------------------------------
    @abstractmethod
    def open(self, keep_startup: bool = False) -> None:
        """Open and lock the port or interface (ChainError / PortError naming it). ``keep_startup``:
        keep the exchanges from now on for a recording that opens later (where the bus records bytes)."""

    @abstractmethod
    def check(self) -> dict[int, int]:
        """Every wired servo answers and is what the wiring says: ID -> model number or device type."""

    def start(self) -> JointReading:
        """Configure every servo with torque off, read the joints, hold them there, torque on."""
        self._configure()
        reading = self.first_reading()
        self.feedback.reset(np.concatenate([reading.phi, reading.psi]), now=self.clock.now())
        self._prepare_hold(reading)
        self.write(JointCommand.hold(reading))
        self._torque = True  # from the first torque-on write: a failure half-way still needs the stop
        self._activate()
        return reading

    def first_reading(self) -> JointReading:
        """The joint positions before torque: the read tried again while it misses (:attr:`startup`;
        the misses count as start-up retries, not as the run's read failures); ChainError if none came."""
        failures_before = self.read_failures

        def attempt() -> JointReading:
            reading = self._reading_of(self._read_joints(), checked=False)
            if not reading.ok:
                raise TransientMissError(f"{reading.failures} joint(s) without an answer")
            return reading

        try:
            return self.startup.run("read", "the first read of the joint positions", attempt)
        except TransientMissError as miss:
            raise ChainError(f"cannot read the joint positions during start-up ({miss}; "
                             f"{self.startup.describe()})") from None
        finally:
            self.read_failures = failures_before

    def read(self) -> JointReading:
        """Every joint's angle -> (phi, psi), checked for plausibility; on a failed or refused read
        the last good values with ``ok`` False."""
        return self._reading_of(self._read_joints(), checked=True)

    def _reading_of(self, raw: RawReading, checked: bool) -> JointReading:
        if raw.failures or raw.angles is None:
            self.read_failures += 1
            self.feedback.missed()
            return JointReading(self._last.phi, self._last.psi, False, raw.failures or len(self.servos))
        if checked:
            problem = self.feedback.problem(raw.angles, raw.stamp, self.clock.now())
            if problem:
                self.read_failures += 1
                self.implausible_readings += 1
                log.warning("chain: reading refused as implausible (%s)", problem)
                return JointReading(self._last.phi, self._last.psi, False, len(self.servos), problem)
        angles = np.asarray(raw.angles, dtype=float)
        self._last = JointReading(angles[: self.n - 1], angles[self.n - 1 :], True, 0)
        return self._last

    def write(self, command: JointCommand) -> bool:
        """Send one tick's (limited) command; False, counted, if it did not go out."""
        try:
            ok = self._send(command)
        except ChainError:  # the port is gone
            ok = False
        if not ok:
            self.write_failures += 1
        return ok

    def stop(self, attempts: int = 3) -> StopReport:
        """The safe stop: hold (zero rates, goals where the joints are), then every servo off on its
        own, each tried up to ``attempts`` times and counted stopped only when the bus confirms it.
        Never raises."""
        if not self._torque:  # never enabled (or already stopped): nothing to stop
            return StopReport((), ())
        if self.port_lost is None:
            try:
                self._prepare_hold(self._last)
                self.write(JointCommand.hold(self._last))
            except Exception:  # the bus may be the problem; every servo is still tried below
                log.exception("chain: the hold command of the safe stop failed")
        stopped: list[int] = []
        failed: list[int] = []
        try:
            at_once = self._stop_all_at_once()
        except Exception:
            log.exception("chain: stopping every servo at once failed; one by one")
            at_once = set()
        for servo in self.servos:
            if servo.id in at_once:
                stopped.append(servo.id)
                self._after_stop(servo)
                continue
            done = False
            for _ in range(1 if self.port_lost else attempts):  # a gone port fails at once: one try each
                try:
                    done = self._stop_servo(servo)
                except Exception:
                    done = False
                if done:
                    break
            if not done:
                failed.append(servo.id)
                continue
            stopped.append(servo.id)
            self._after_stop(servo)
        self._torque = bool(failed)
        detail = self._incomplete_stop(failed) if failed else ""
        if failed:
            log.error("chain: safe stop incomplete: %s", detail)
        return StopReport(tuple(stopped), tuple(failed), detail)

    @abstractmethod
    def close(self) -> None:
        """Release the port or interface (and its lock). Never raises."""

    # --- per bus: the hooks ------------------------------------------------------------------
    @abstractmethod
    def _configure(self) -> None:
        """Torque off and every servo set up for the run (modes, delays, mappings)."""

    def _prepare_hold(self, reading: JointReading) -> None:  # noqa: B027 (a hook most buses leave empty)
        """Before a hold command at ``reading`` (start, safe stop): reset what the bus keeps of goals."""

    @abstractmethod
    def _activate(self) -> None:
        """Torque on, every servo (the hold command is in force)."""

    @abstractmethod
    def _read_joints(self) -> RawReading:
        """One read of every joint's angle in SI, yaw then pitch."""

    @abstractmethod
    def _send(self, command: JointCommand) -> bool:
        """Encode and send one command; set :attr:`yaw_goal_sent`. False if it did not go out."""

    def _stop_all_at_once(self) -> set[int]:
        """The safe stop through the cyclic traffic, every servo at once, before the one-by-one
        confirmations: the IDs it confirmed torque off (default: none, every servo one by one)."""
        return set()

    @abstractmethod
    def _stop_servo(self, servo: Any) -> bool:
        """Turn one servo's torque off; True once the bus confirms it."""

    def _after_stop(self, servo: Any) -> None:  # noqa: B027 (a hook most buses leave empty)
        """After a servo is confirmed off (disarm its watchdog); must not raise."""

    def _incomplete_stop(self, failed: list[int]) -> str:
        return f"servo(s) {failed} could not be confirmed torque off"

    # --- supervision: what a bus can tell (defaults: nothing) ----------------------------------
    def arm_watchdog(self, seconds: float) -> None:  # noqa: B027 (a hook most buses leave empty)
        """Each servo stops by itself when the controller is silent this long (where the bus has one)."""

    def hardware_errors(self) -> dict[int, int]:
        """Servo ID -> error code of every servo that reports a hardware fault (confirmed)."""
        return {}

    def expired_watchdogs(self) -> list[int]:
        """Servos whose watchdog stopped them; they refuse goals until :meth:`rearm_watchdog`."""
        return []

    def rearm_watchdog(self, ids: list[int]) -> None:  # noqa: B027 (a hook most buses leave empty)
        """Make the servos whose watchdog expired take goals again (from where they stopped)."""

    def emergencies(self) -> dict[int, int]:
        """Errors the bus reported by itself since the last call (CANopen's EMCY)."""
        return {}

    def lost_nodes(self) -> list[int]:
        """Servos the bus itself shows gone (CANopen's heartbeats)."""
        return []

    def not_enabled(self) -> dict[int, str]:
        """Servo ID -> its state, for every servo whose last reading says it is not driving (a CiA 402
        drive out of Operation Enabled, not in fault: a fault is :meth:`hardware_errors`'). Checked
        every tick where the bus reports it with the positions; {} where it does not."""
        return {}

    def not_operational(self) -> dict[int, str]:
        """Servo ID -> its network state, for every servo the bus reports out of its operational
        state (CANopen's NMT, from its heartbeat); {} where the bus has no such state."""
        return {}

    def restart_nodes(self, ids: list[int]) -> None:  # noqa: B027 (a bus without network states)
        """Put these servos back into their operational network state (CANopen: NMT Start)."""

    def second_producers(self) -> list[int]:
        """Servos whose frames the bus shows coming from two senders (one CANopen COB-ID produced
        twice in a cycle): their readings cannot be trusted; [] where the bus cannot tell."""
        return []

    def communication_faults(self) -> dict[int, str]:
        """Servo ID -> what failed, for the confirmations of the last poll that got no answer (an SDO
        timeout): neither a hardware error nor an expired watchdog until an answer says so."""
        return {}

    def bus_summary(self) -> dict[str, object]:
        """The wire's figures for the run summary."""
        return {}

    def tap(self, sink: Callable[[tuple[str, bytes]], None] | None) -> None:  # noqa: B027 (a hook most buses leave empty)
        """Hand the port's bytes to ``sink`` from now on (where the bus records bytes), or stop."""

    def record_trace(self, path: Path) -> None:
        """Write the bus's traffic to ``path`` (one of :attr:`trace_formats`), where it keeps a trace."""
        raise ChainError(f"a {self.bus} chain keeps no trace of its bus")

    @abstractmethod
    def describe(self) -> list[str]:
        """The dry run: one line for the chain, one per servo with its model and angle (torque untouched)."""


def speed_cap(max_speed: float, unit: float) -> int:
    """The largest whole number of a bus's velocity ``unit`` within ``max_speed``: a limited rate
    rounded to the wire's resolution must not round above the limit (0.04 rad/s is 1.67 units of
    0.229 rpm; to the nearest, 2 units would be 0.048 rad/s)."""
    return max(0, math.floor(max_speed / unit + 1e-9))


def chain_class(bus: str) -> type[JointChain]:
    """The chain client of a wiring's ``bus`` (its module imported now)."""
    target = CHAIN_CLIENTS.get(bus)
    if target is None:
        raise ChainError(f"no chain client for bus {bus!r} (known: {', '.join(CHAIN_CLIENTS)})")
    cls: type[JointChain] = imported(target)
    return cls


def check_wiring_covers(scenario_n: int, wiring: Any) -> None:
    """Check that a wiring drives every joint of an n-link robot (raises ChainError)."""
    joints = {s.joint for s in wiring.servos}
    wanted = [f"yaw{i}" for i in range(1, scenario_n)] + [f"pitch{i}" for i in range(2, scenario_n + 1)]
    foreign = [s for s in wiring.servos if s.joint not in wanted]
    if foreign:
        raise ChainError(f"{wiring.source}: servo {foreign[0].id} drives {foreign[0].joint!r}, not a joint of the "
                         f"n = {scenario_n} robot (yaw1..yaw{scenario_n - 1}, pitch2..pitch{scenario_n})")
    missing = [j for j in wanted if j not in joints]
    if missing:
        raise ChainError(f"{wiring.source}: no servo for joint(s) {', '.join(missing)} of the n = {scenario_n} robot")

