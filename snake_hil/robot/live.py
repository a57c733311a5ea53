"""Live head-path sources (controller side): where target head positions come from while running.

``[reference] path = "live"`` takes its targets from one source (``live_source``):

- ``udp``: JSON lines in UDP datagrams on ``live_listen`` (loopback by default), one target per line:
  ``{"t": 12.5, "x": 0.31, "y": -0.02}`` -- ``t`` (run time [s] at which the head should be there) may
  be left out, then the head is there ``live_delay`` after the line arrived. Several lines may share
  a datagram.
- ``natnet``: a second rigid body of the mocap stream (``live_rigid_body``): a pointer the operator
  moves, read from the run's own NatNet client; each new frame's position is a target, unstamped.
  The mocap emulator moves it along ``live_pointer_points`` at ``live_pointer_speed``.
- ``script``: nothing but the targets a Python session's ``steer(x, y)`` hands in
  (:meth:`LiveFeed.push`; a session can also steer a path with any of the other sources).
- ``keyboard``: arrow keys steer a target ahead of the head (left/right turn it, on a path of
  curvature ``live_turn_curvature``, while held;
  up/down change its speed by a step per press, space stops it); the keys come from the PyBullet
  GUI (``snake-hil drive``) or from a script (:class:`ScriptedKeys`, for headless tests).

:class:`LiveFeed` polls the source once per tick, hands the targets to the pure
:class:`~snake_hil.reference.online.LivePath` and says what the safety policy should see:
``live_path_rejected`` on a tick whose input was all refused (garbage, out of order, late, a jump
beyond ``live_max_speed``), and ``live_path_silent`` when the head has waited at the end of what was
announced for ``live_timeout`` with nothing valid arriving. The run loop treats both like a mocap
fault: hold, keep the mode, safe stop after ``[safety] safe_stop_after``.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import socket
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from snake_hil.reference.online import LivePath, Rejection
from snake_hil.run_setup import RunSetup
from snake_hil.scenario import Scenario, ScenarioError

log = logging.getLogger(__name__)

#: the largest datagram read (a UDP datagram cannot be longer)
MAX_DATAGRAM = 65_535
#: datagrams read per tick at most (a flood cannot stall the loop)
MAX_DATAGRAMS_PER_TICK = 256
#: the keyboard's target goes at most this fraction of live_max_speed (its own targets are never jumps)
KEYBOARD_SPEED_MARGIN = 0.9
#: longest JSON line read (a target is ~50 characters)
MAX_LINE = 1000

#: PyBullet's key codes and key states (pybullet.B3G_*_ARROW, KEY_IS_DOWN, KEY_WAS_TRIGGERED)
KEY_LEFT, KEY_RIGHT, KEY_UP, KEY_DOWN, KEY_SPACE = 65295, 65296, 65297, 65298, ord(" ")
KEY_IS_DOWN, KEY_WAS_TRIGGERED = 1, 2
KEY_NAMES = {"left": KEY_LEFT, "right": KEY_RIGHT, "up": KEY_UP, "down": KEY_DOWN, "space": KEY_SPACE}

#: what reads the keyboard: run time -> {key code: state bits}, as pybullet.getKeyboardEvents()
KeyReader = Callable[[float], Mapping[int, int]]


@dataclass(frozen=True)
class Target:
    """One target head position as a source delivered it (``t`` None: unstamped)."""

    t: float | None
    x: float
    y: float


def parse_targets(datagram: bytes) -> tuple[list[Target], list[str]]:
    """The targets in one datagram of JSON lines, and a description of every line that is not one.
    Never raises: whatever a datagram holds is either targets or descriptions."""
    targets: list[Target] = []
    problems: list[str] = []
    try:
        text = datagram.decode("utf-8")
    except UnicodeDecodeError as err:
        return [], [f"not UTF-8 text ({err.reason} at byte {err.start})"]
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        shown = line if len(line) <= 80 else line[:77] + "..."
        if len(line) > MAX_LINE:
            problems.append(f"line {number} is longer than {MAX_LINE} characters: {shown!r}")
            continue
        try:
            value = json.loads(line)
        except (ValueError, RecursionError) as err:  # JSONDecodeError, too many digits, too deep
            problems.append(f"line {number} is not JSON ({getattr(err, 'msg', None) or err}): {shown!r}")
            continue
        if not isinstance(value, dict):
            problems.append(f"line {number} is not a JSON object: {shown!r}")
            continue
        missing = [key for key in ("x", "y") if key not in value]
        if missing:
            problems.append(f"line {number} has no {' or '.join(missing)}: {shown!r}")
            continue
        numbers = {key: value[key] for key in ("t", "x", "y") if key in value}
        bad = [key for key, v in numbers.items() if isinstance(v, bool) or not isinstance(v, (int, float))]
        if bad:
            problems.append(f"line {number}: {', '.join(bad)} must be numbers: {shown!r}")
            continue
        try:
            t = float(numbers["t"]) if "t" in numbers else None
            targets.append(Target(t, float(numbers["x"]), float(numbers["y"])))
        except OverflowError:  # an integer too large for a float
            problems.append(f"line {number}: a number is too large: {shown!r}")
    return targets, problems


class TargetSource(ABC):
    """Where a live path's targets come from: read once per tick (targets, and a description of
    each piece of input that was not one), closed at the end."""

    #: where it listens (host, port), for a network source
    address: tuple[str, int] | None = None
    #: the senders it takes, for a network source
    allowed: list[str] | None = None

    @abstractmethod
    def read(self, now: float) -> tuple[list[Target], list[str]]:
        """The targets that arrived since the last read, and what was not one."""

    def new_refused_senders(self) -> list[str]:
        """Senders refused (not allowed) for the first time since the last call."""
        return []

    def summary(self) -> dict[str, Any]:
        """What the run's summary adds for this source (a network source: what it refused)."""
        return {}

    def close(self) -> None:  # noqa: B027 (most sources hold nothing)
        """Release what it holds."""


class UdpTargetSource(TargetSource):
    """Targets from JSON lines in UDP datagrams, read without blocking, from allowed senders only.

    ``allow``: the IP addresses or networks whose datagrams are read (default: the address it
    listens on, a loopback one). A datagram from anyone else is refused before it is parsed: counted
    (:attr:`refused_datagrams`) and its sender reported once (:meth:`new_refused_senders`); it is
    not bad input of the run's and holds nothing."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0, allow: Sequence[str] | None = None) -> None:
        networks = [ipaddress.ip_network(entry, strict=False) for entry in (allow if allow is not None else [host])]
        self._allowed = networks
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.bind((host, port))
        except OSError as err:
            self._socket.close()
            raise OSError(err.errno, f"live path: cannot listen on udp {host}:{port}: {err.strerror}") from None
        self._socket.setblocking(False)
        self.address = self._socket.getsockname()
        self.allowed = [str(network) for network in networks]
        #: datagrams from senders not allowed, and each such sender's count
        self.refused_datagrams = 0
        self.refused_senders: dict[str, int] = {}
        self._reported: set[str] = set()
        listening = self._socket.getsockname()
        if not ipaddress.ip_address(listening[0]).is_loopback:
            log.warning("live path: listening for targets on udp %s:%d, BEYOND LOOPBACK; senders allowed: %s",
                        *listening, ", ".join(self.allowed))
        else:
            log.info("live path: listening for targets on udp %s:%d", *listening)

    def _allows(self, sender: str) -> bool:
        try:
            address = ipaddress.ip_address(sender)
        except ValueError:
            return False
        return any(address in network for network in self._allowed)

    def read(self, now: float) -> tuple[list[Target], list[str]]:
        targets: list[Target] = []
        problems: list[str] = []
        for _ in range(MAX_DATAGRAMS_PER_TICK):
            try:
                datagram, (sender, _port) = self._socket.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as err:  # e.g. ICMP errors surfacing on a UDP socket: not data
                log.debug("live path socket: %s", err)
                break
            if not self._allows(sender):
                self.refused_datagrams += 1
                self.refused_senders[sender] = self.refused_senders.get(sender, 0) + 1
                continue
            found, bad = parse_targets(datagram)
            targets += found
            problems += bad
        return targets, problems

    def summary(self) -> dict[str, Any]:
        return {"live_refused_datagrams": self.refused_datagrams,
                "live_refused_senders": dict(sorted(self.refused_senders.items()))}

    def new_refused_senders(self) -> list[str]:
        """The senders refused for the first time since the last call."""
        new = [sender for sender in self.refused_senders if sender not in self._reported]
        self._reported.update(new)
        return new

    def close(self) -> None:
        self._socket.close()


@dataclass
class ScriptedKeys:
    """Key presses at given run times, for headless tests: ``[(t, "left" | ..., "down" | "up"), ...]``.
    Reads like :func:`pybullet.getKeyboardEvents`: held keys are down, a press is also triggered."""

    script: Sequence[tuple[float, str, str]]
    _held: set[int] = field(default_factory=set)
    _next: int = 0

    def __post_init__(self) -> None:
        for t, key, action in self.script:
            if key not in KEY_NAMES or action not in ("down", "up"):
                raise ValueError(f"scripted key ({t}, {key!r}, {action!r}): keys {sorted(KEY_NAMES)}, "
                                 "actions 'down' / 'up'")

    def __call__(self, now: float) -> Mapping[int, int]:
        triggered: set[int] = set()
        script = sorted(self.script, key=lambda item: item[0])
        while self._next < len(script) and script[self._next][0] <= now + 1e-9:
            _, key, action = script[self._next]
            code = KEY_NAMES[key]
            if action == "down":
                self._held.add(code)
                triggered.add(code)
            else:
                self._held.discard(code)
            self._next += 1
        return {code: KEY_IS_DOWN | (KEY_WAS_TRIGGERED if code in triggered else 0)
                for code in self._held | triggered}


class KeyboardSteering(TargetSource):
    """A target point driven by the arrow keys, one unstamped target per tick.

    It starts at the head's start pose and moves at ``speed`` along its heading; left/right turn it
    on a path of curvature ``turn_curvature`` while held (heading rate = curvature x speed),
    up/down multiply the speed by ``speed_step`` per press (up to 0.9 ``max_speed``), space stops it
    (up sets it going again)."""

    def __init__(self, keys: KeyReader, x0: float, y0: float, heading: float, speed: float, turn_curvature: float,
                 max_speed: float, speed_step: float = 1.25) -> None:
        self.keys = keys
        self.x, self.y, self.heading = x0, y0, heading
        self.speed = min(speed, KEYBOARD_SPEED_MARGIN * max_speed)
        self._cruise = self.speed
        self.turn_curvature = turn_curvature
        self.max_speed = max_speed
        self.speed_step = speed_step
        self._time: float | None = None

    def read(self, now: float) -> tuple[list[Target], list[str]]:
        keys = self.keys(now)
        dt = 0.0 if self._time is None else now - self._time
        self._time = now
        turn = (1 if keys.get(KEY_LEFT, 0) & KEY_IS_DOWN else 0) - (1 if keys.get(KEY_RIGHT, 0) & KEY_IS_DOWN else 0)
        self.heading += turn * self.turn_curvature * self.speed * dt
        if keys.get(KEY_UP, 0) & KEY_WAS_TRIGGERED:  # faster, or going again after a stop
            if self.speed > 0:
                self._cruise = min(KEYBOARD_SPEED_MARGIN * self.max_speed, self._cruise * self.speed_step)
            self.speed = self._cruise
        if keys.get(KEY_DOWN, 0) & KEY_WAS_TRIGGERED:
            self._cruise /= self.speed_step
            if self.speed > 0:
                self.speed = self._cruise
        if keys.get(KEY_SPACE, 0) & KEY_WAS_TRIGGERED:
            self.speed = 0.0
        self.x += self.speed * dt * math.cos(self.heading)
        self.y += self.speed * dt * math.sin(self.heading)
        return [Target(None, self.x, self.y)], []

    def close(self) -> None:
        pass


class NatNetPointerSource(TargetSource):
    """Targets from a second rigid body of the mocap stream (a pointer the operator moves): its floor
    position in every new frame, unstamped (the head is there ``live_delay`` later)."""

    def __init__(self, mocap: Any, rigid_body_id: int) -> None:
        """``mocap``: the run's :class:`~snake_hil.robot.mocap.MocapSource` (it decodes every body)."""
        self.mocap = mocap
        self.rigid_body_id = rigid_body_id
        self._frame: int | None = None

    def read(self, now: float) -> tuple[list[Target], list[str]]:
        seen = self.mocap.body(self.rigid_body_id)
        if seen is None or seen.frame == self._frame:
            return [], []
        self._frame = seen.frame
        return [Target(None, seen.x, seen.y)], []

    def close(self) -> None:
        pass  # the mocap source is the run's: its robot I/O closes it


class ScriptTargets(TargetSource):
    """``live_source = "script"``: no input of its own; the targets are what the script stepping the
    run pushes (:meth:`LiveFeed.push`)."""

    def read(self, now: float) -> tuple[list[Target], list[str]]:
        return [], []


@dataclass(frozen=True)
class FeedReport:
    """One tick of the live feed: the faults to observe and the rejections to log."""

    observations: tuple[tuple[str, bool, dict[str, Any]], ...]
    rejections: tuple[Rejection, ...]
    #: senders refused for the first time this tick (not allowed to steer: not a fault of the run's)
    refused_senders: tuple[str, ...] = ()


class LiveFeed:
    """Polls a live source each tick into a :class:`LivePath` and reports what the policy should see."""

    def __init__(self, live: LivePath, source: TargetSource, timeout: float) -> None:
        self.live = live
        self.source = source
        self.timeout = timeout
        self._last_valid = 0.0
        self.rejections_by_reason: dict[str, int] = {}
        self.events_logged = 0
        #: targets a script handed in since the last poll (:meth:`push`)
        self._pushed: list[Target] = []

    def push(self, target: Target) -> None:
        """A target from the script stepping the run: read at the next poll, after the source's own,
        with the same checks (speed, order, jumps)."""
        self._pushed.append(target)

    def describe(self) -> dict[str, Any]:
        """What the run's events say about the source: its kind, where it listens, whom it takes."""
        address, allowed = self.source.address, self.source.allowed
        return {"source": type(self.source).__name__, "timeout_s": self.timeout,
                **({"listen": f"{address[0]}:{address[1]}"} if address is not None else {}),
                **({"allow": allowed} if allowed is not None else {})}

    def poll(self, now: float) -> FeedReport:
        try:
            targets, problems = self.source.read(now)
        except Exception as err:  # a source's own failure is bad input this tick, never the run's end
            log.warning("live path source failed: %s", err)
            targets, problems = [], [f"the source failed: {type(err).__name__}: {err}"]
        if self._pushed:
            targets, self._pushed = [*targets, *self._pushed], []
        rejections = [Rejection(now, "garbage", (math.nan, math.nan, math.nan), text) for text in problems]
        accepted = 0
        for target in targets:
            refused = self.live.add(now, target.t, target.x, target.y)
            if refused is None:
                accepted += 1
            else:
                rejections.append(refused)
        if problems:
            self.live.rejected += len(problems)
        for rejection in rejections:
            self.rejections_by_reason[rejection.reason] = self.rejections_by_reason.get(rejection.reason, 0) + 1
        if accepted:
            self._last_valid = now
        # silent: the head has been waiting at the end of what was announced, with nothing valid
        # arriving, for longer than the timeout
        reached = self.live.schedule.times[-1]
        silent = now >= reached and now - max(self._last_valid, reached) > self.timeout
        observations = (
            ("live_path_rejected", bool(rejections) and not accepted,
             {"reasons": sorted({r.reason for r in rejections})} if rejections else {}),
            ("live_path_silent", silent, {"since": round(self._last_valid, 6)} if silent else {}),
        )
        return FeedReport(observations, tuple(rejections), tuple(self.source.new_refused_senders()))

    def summary(self) -> dict[str, Any]:
        return {
            "live_targets_accepted": self.live.accepted,
            "live_targets_rejected": dict(sorted(self.rejections_by_reason.items())),
            "live_path_nodes": len(self.live.path),
            "live_path_length_m": round(self.live.path.s_max, 6),
            **self.source.summary(),
        }

    def close(self) -> None:
        self.source.close()


def open_feed(setup: RunSetup, robot: Any = None) -> LiveFeed | None:
    """The run's live source, opened (a UDP socket is bound here); None unless path = "live".
    ``robot``: the run's robot I/O, whose mocap source a ``natnet`` pointer is read from.

    Raises OSError when the UDP port cannot be had, ValueError for a keyboard path without a
    keyboard or a natnet one without a mocap stream."""
    if setup.live is None:
        return None
    ref = setup.scenario.reference
    source: TargetSource
    if ref.live_source == "udp":
        host, _, port = ref.live_listen.rpartition(":")
        source = UdpTargetSource(host, int(port), ref.live_allow)
    elif ref.live_source == "script":
        source = ScriptTargets()
    elif ref.live_source == "natnet":
        mocap = None if robot is None else robot.mocap_source
        if mocap is None:
            raise ValueError(
                f'{setup.scenario.source}: [reference] live_source = "natnet" reads a pointer from the mocap stream: '
                "run it where there is one (--mode lockstep, hil, or on the robot), or use live_source = \"udp\""
            )
        source = NatNetPointerSource(mocap, ref.live_rigid_body)
    else:
        if setup.key_reader is None:
            raise ValueError(
                f'{setup.scenario.source}: [reference] live_source = "keyboard" needs a keyboard: run it with '
                '"snake-hil drive" (the PyBullet GUI), or use live_source = "udp"'
            )
        source = KeyboardSteering(setup.key_reader, ref.x0, ref.y0, setup.live.start_heading, ref.speed,
                                  ref.live_turn_curvature, ref.live_max_speed)
    return LiveFeed(setup.live, source, ref.live_timeout)


def check_live_source(scenario: Scenario, mode: str, session: bool = False) -> None:
    """A live head path's source must be there for the mode: the keyboard only in ``drive``, a mocap
    pointer only where there is a mocap stream, a script's targets only in a ``session``, a UDP port
    free -- refused (:class:`~snake_hil.scenario.ScenarioError`) before anything starts."""
    ref = scenario.reference
    if ref.path != "live":
        return
    where = f'{scenario.source}: [reference] live_source = "{ref.live_source}"'
    if ref.live_source == "script" and not session:
        raise ScenarioError(f"{where}: only a Python session steers the head (snake_hil.session(...).steer); "
                            'for a run of the command line use live_source = "udp", "natnet" or "keyboard"')
    if ref.live_source == "keyboard" and mode != "drive":
        raise ScenarioError(f"{where}: the keyboard steers the head in snake-hil drive {scenario.source} (the "
                            'PyBullet GUI); for other runs use live_source = "udp" or "natnet"')
    if ref.live_source == "natnet" and mode in ("kinematic", "direct"):
        raise ScenarioError(f"{where} reads a pointer from the mocap stream, which --mode {mode} does not have: "
                            "use --mode lockstep, snake-hil hil, or the robot")
    if ref.live_source == "natnet" and mode in ("lockstep", "hil") and ref.live_pointer_points is None:
        raise ScenarioError(f"{where}: the mocap emulator has no pointer to stream; give [reference] "
                            "live_pointer_points (on the robot, Motive streams the real one)")
    if ref.live_source == "udp":
        import socket

        host, _, port = ref.live_listen.rpartition(":")
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind((host, int(port)))
            except OSError as err:
                raise ScenarioError(f"{scenario.source}: [reference] live_listen = {ref.live_listen!r}: cannot listen "
                                    f"there ({err.strerror or err})") from None
