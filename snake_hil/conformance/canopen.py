"""Conformance of the emulated CiA 402 drives against a recorded CAN trace (``bus.asc``/``.blf``).

Every frame the controller sent (Tx) is sent again, at its recorded time, to a fresh
:class:`~snake_hil.emulator.canopen.chain.CanDriveChain` of emulated drives on ideal servos over
a python-can virtual bus, and the drives' answers are compared with the recorded ones, window
by window (the answers between one controller frame and the next; a TPDO from one SYNC to the
next). Rules: SDO responses byte for byte, except uploads of physics-valued objects
(:data:`PHYSICS_OBJECTS`: command byte, index and sub only); TPDO1 (statusword + position actual)
by statusword, its position only as a statistic; other TPDOs by length (their mapping is not
known here); boot-ups byte for byte. Asynchronous frames are left out of the windows (their
timing follows the drives' clock, not a request): each node's EMCYs as one ordered sequence over
the whole trace, byte for byte; its periodic heartbeats by their sequence of states (repeats
removed) and their number (a wrong or dead producer heartbeat time, 0x1017: see
:func:`heartbeat_tolerance`). Error frames counted, not replayed; where the recording stopped
(after the controller's last frame) or has an error frame, a TPDO or SDO response of the replay
missing from it is noted, not a mismatch (those are what a real bus destroys or a recorder misses
as the run ends). Answers before the first controller frame are compared only when the trace has
some (a recording that starts after power-on has no boot-ups).

The drives' time: the trace's own by default (real-time HIL and the robot: the drives ran on the
wall clock, ticked by their thread). A lockstep run's drives ran on its virtual clock instead,
which stands still while the controller sets up (a first mode decision can take most of a second
of wall time: on the trace's time every drive's heartbeat consumer would fault) and which the
run ticks once after each control tick: :class:`LockstepTiming` replays that, ticking the drives
at the same points. Not modelled: the recorded plant (ideal servos stop and reach their targets at
once, hence no position comparison and the statusword rule of :func:`statuswords_agree`), wire
timing and arbitration, the lockstep run's last tick after its last SYNC, other nodes' traffic.
Given the drives (``configs``), nodes of the trace missing from them and nodes of theirs the trace
does not have are noted in the report.
"""

from __future__ import annotations

import itertools
import logging
import math
import struct
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from difflib import SequenceMatcher
from itertools import zip_longest
from pathlib import Path
from typing import Any, NamedTuple

from snake_hil.clock import Clock, WallClock
from snake_hil.conformance import ConformanceReport, Finding, id_ranges
from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.canopen.chain import CanDriveChain
from snake_hil.emulator.canopen.drive import DriveConfig
from snake_hil.wire.canopen import cia402
from snake_hil.wire.canopen.cia402 import State
from snake_hil.wire.canopen.protocol import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    RPDO_BASES,
    SDO_RX_BASE,
    SDO_TX_BASE,
    SYNC_COB_ID,
    TPDO_BASES,
    Abort,
    NmtCommand,
    NmtState,
)

log = logging.getLogger(__name__)

__all__ = ["PHYSICS_OBJECTS", "LockstepTiming", "Mismatch", "ReplayReport", "TraceError", "TraceFrame", "compare",
           "heartbeat_tolerance", "infer_nodes", "read_trace", "replay", "statuswords_agree"]

#: objects whose uploaded value follows the plant, not the protocol: only the SDO response's
#: command byte, index and sub are compared (demand, actual and sensor values of CiA 402)
PHYSICS_OBJECTS = frozenset({
    0x6062,  # position demand value
    0x6063,  # position actual internal value
    0x6064,  # position actual value
    0x6069,  # velocity sensor actual value
    0x606B,  # velocity demand value
    0x606C,  # velocity actual value
    0x6074,  # torque demand
    0x6077,  # torque actual value
    0x6078,  # current actual value
    0x6079,  # DC link circuit voltage
    0x60F4,  # following error actual value
})
#: an expedited upload response of the statusword (0x6041), compared by :func:`statuswords_agree`
_STATUSWORD_UPLOAD = bytes([0x4B, 0x41, 0x60, 0x00])
#: how long after the trace's last frame the replay still collects answers [s]
_TAIL = 0.02
#: answers a real bus can destroy (an error frame in their place) or a recording can miss as it
#: stops: the requested ones (SDO responses) and the SYNC's (TPDOs); others are always compared
_MAY_GO_MISSING = frozenset({"sdo", "tpdo1", "tpdo"})
#: periodic heartbeats of a node: the number the replay may differ from the recorded one by, for
#: the phase at the trace's start and the cut at its end (see :func:`heartbeat_tolerance`)
HEARTBEAT_SLACK = 2
#: ... and, on the wall clock, this fraction of the recorded number more (see :func:`heartbeat_tolerance`)
HEARTBEAT_DRIFT = 0.1


@dataclass(frozen=True)
class LockstepTiming:
    """How a lockstep run's drives kept time: ``period`` [s] of virtual time per control tick, one
    SYNC per tick, the drives ticked after each; the ticks are the trace's last ``ticks`` SYNCs
    (the ones before, the controller's set-up, at time 0; None: every SYNC is a tick)."""

    period: float
    ticks: int | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"lockstep period {self.period}: must be a finite number of seconds > 0")
        if self.ticks is not None and self.ticks < 0:
            raise ValueError(f"lockstep ticks {self.ticks}: must be >= 0")


class TraceError(ValueError):
    """A trace that cannot be replayed (missing, unreadable, empty, no controller frames)."""


@dataclass(frozen=True)
class TraceFrame:
    """One CAN frame of a trace; ``timestamp`` [s] from the trace's first frame."""

    timestamp: float
    cob_id: int
    data: bytes
    is_rx: bool
    is_error_frame: bool = False

    @property
    def from_controller(self) -> bool:
        return not self.is_rx and not self.is_error_frame

    def __str__(self) -> str:
        if self.is_error_frame:
            return "error frame"
        return f"0x{self.cob_id:03X} [{_hex(self.data) or '-'}]"


class Mismatch(NamedTuple):
    """An answer the replay did not give back as recorded: ``t`` [s] of the controller frame it
    answers (``request``: None before the first one, or for an asynchronous frame -- a heartbeat
    or an EMCY, ``t`` then its own time); ``expected`` the recorded answer, ``got`` the replayed
    one (None: there was none)."""

    t: float
    request: TraceFrame | None
    expected: TraceFrame | None
    got: TraceFrame | None
    description: str


@dataclass
class ReplayReport(ConformanceReport):
    """What the CAN replay sent to the emulated drives and every answer that differs from the trace."""

    frames_replayed: int
    answers_compared: int
    mismatches: list[Mismatch]
    #: largest |recorded - replayed| TPDO1 position [counts] (None: no TPDO1 compared)
    max_position_difference: int | None
    nodes: list[int]
    speed: float = 1.0
    #: trace time the replay covered [s]
    duration: float = 0.0
    error_frames: int = 0
    #: None: the drives ran on the trace's time
    lockstep: LockstepTiming | None = None
    notes: list[str] = field(default_factory=list)

    def findings(self) -> list[Finding]:
        return [Finding(m.t, "mismatch", _node_of(m), m.description) for m in self.mismatches]

    def lines(self, limit: int = 10) -> list[str]:
        """A short human report: what was replayed, the verdict, the first ``limit`` mismatches."""
        clock = ("the trace's" if self.lockstep is None
                 else f"lockstep, {self.lockstep.period:g} s per control tick (SYNC)")
        out = [f"replayed {self.frames_replayed} controller frames ({self.duration:.2f} s of trace at "
               f"{self.speed:g}x) to {len(self.nodes)} emulated drive(s) ({_nodes(self.nodes)}); "
               f"drives' time: {clock}",
               f"  {self.answers_compared} recorded answers compared: "
               + ("conformant" if self.conformant else f"NOT conformant, {len(self.mismatches)} mismatch(es)")]
        if self.max_position_difference is not None:
            out.append(f"  TPDO1 position actual: at most {self.max_position_difference} counts from the recorded "
                       "(not compared: ideal servos, not the recorded plant)")
        if self.error_frames:
            out.append(f"  {self.error_frames} error frame(s) in the trace (counted, not replayed)")
        out.extend(f"  note: {note}" for note in self.notes)
        out.extend(f"  {m.description}" for m in self.mismatches[:limit])
        if len(self.mismatches) > limit:
            out.append(f"  ... and {len(self.mismatches) - limit} more")
        return out


# --- reading ---------------------------------------------------------------------------------------

def read_trace(path: str | Path, notes: list[str] | None = None) -> list[TraceFrame]:
    """The frames of a python-can log (``.asc``, ``.blf``, ...) in time order, times from the first
    frame. Time order, not the file's: a recorder logs the frames it receives from another thread,
    so a reply can be written after the controller's next frame. Remote and extended-ID frames
    (not CANopen's) are left out. An ASC file's lines are checked as well (python-can skips what
    it cannot read): what was skipped, a frame line whose data is not its DLC, and a file without
    its end (a recording that stopped early) go to ``notes``; a line that stops python-can's
    reader is named in the TraceError."""
    import can

    path = Path(path)
    if not path.is_file():
        raise TraceError(f"{path}: no such trace file" if not path.exists() else f"{path}: not a file")
    scan = _scan_asc(path) if path.suffix.lower() == ".asc" else None
    try:
        if path.suffix.lower() == ".blf":
            with path.open("rb") as file:  # ours to close: a BLF reader that refuses the header does not
                messages = _messages(can.BLFReader(file))
        else:
            messages = _messages(can.LogReader(str(path)))
    except Exception as err:  # python-can's readers raise whatever their parser meets
        where = f" at line {scan.unreadable[0][0]} ({scan.unreadable[0][1]})" if scan and scan.unreadable else ""
        raise TraceError(f"{path}: cannot read it as a CAN trace{where} ({type(err).__name__}: {err})") from None
    if not messages:
        raise TraceError(f"{path}: the trace holds no CAN frames")
    if scan is not None and notes is not None:
        notes.extend(scan.notes())
    _check_times(path, [float(m.timestamp) for m in messages])
    messages.sort(key=lambda m: m.timestamp)  # stable: frames logged at the same time keep their order
    start = messages[0].timestamp
    frames = [TraceFrame(float(m.timestamp - start), int(m.arbitration_id), bytes(m.data), bool(m.is_rx),
                         bool(m.is_error_frame)) for m in messages]
    if not any(f.from_controller for f in frames):
        raise TraceError(f"{path}: no frame sent by the controller (Tx) in the trace: nothing to replay")
    return frames


#: in file order, a frame stamped this long before the one logged before it is out of order [s]
#: (a recorder fed by two threads writes a reply a few ms after the next request; not seconds)
MAX_BACKWARDS = 1.0
#: in file order, a gap this long between two frames is not a run's trace [s] (a replay would wait it out)
MAX_GAP = 600.0


def _check_times(path: Path, stamps: list[float]) -> None:
    """Refuse a trace whose times a replay could not keep: not finite, going back by more than
    :data:`MAX_BACKWARDS`, or jumping ahead by more than :data:`MAX_GAP`, naming the frame."""
    for k, stamp in enumerate(stamps):
        if not math.isfinite(stamp):
            raise TraceError(f"{path}: frame {k + 1} (in file order) has no finite time ({stamp})")
        if k == 0:
            continue
        step = stamp - stamps[k - 1]
        if step < -MAX_BACKWARDS:
            raise TraceError(f"{path}: frame {k + 1} (in file order) is stamped {-step:.3f} s before the frame "
                             f"logged before it (at most {MAX_BACKWARDS:g} s): its times go backwards")
        if step > MAX_GAP:
            raise TraceError(f"{path}: frame {k + 1} (in file order) comes {step:.6g} s after the frame before it "
                             f"(at most {MAX_GAP:g} s): a replay would wait that long")


@dataclass
class _AscScan:
    """What a line-by-line look at an ASC file found besides its frames: lines python-can skips
    (``skipped``: line number, text), frame lines it cannot read or reads short (``unreadable``:
    line number, why), and whether the file has its ``End TriggerBlock``."""

    skipped: list[tuple[int, str]] = field(default_factory=list)
    unreadable: list[tuple[int, str]] = field(default_factory=list)
    ended: bool = False

    def notes(self) -> list[str]:
        out = []
        if self.skipped:
            first = ", ".join(f"{k} ({text[:40]!r})" for k, text in self.skipped[:3])
            out.append(f"{len(self.skipped)} line(s) of the trace skipped, not frames: line {first}"
                       + (" ..." if len(self.skipped) > 3 else ""))
        if self.unreadable:
            first = ", ".join(f"{k} ({why})" for k, why in self.unreadable[:3])
            out.append(f"{len(self.unreadable)} frame line(s) not as their DLC says: line {first}"
                       + (" ..." if len(self.unreadable) > 3 else ""))
        if not self.ended:
            out.append("the trace has no 'End TriggerBlock': its recording ended early (a run killed?)")
        return out


#: the lines of an ASC body python-can reads as events, not frames (by their text after the time)
_ASC_EVENTS = ("Start of measurement", "ErrorFrame")
_HEX_BYTE = frozenset("0123456789abcdefABCDEF")


def _scan_asc(path: Path) -> _AscScan:
    """Each line of an ASC file's body classified as python-can's reader takes it (see
    :class:`_AscScan`): ``<time> <channel> <id>[x] Rx|Tx d|r <dlc> <data>`` is a frame."""
    scan = _AscScan()
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return scan
    body = False
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        lowered = stripped.lower()
        if lowered.startswith("begin triggerblock"):
            body = True
            continue
        if lowered.startswith("end triggerblock"):
            body, scan.ended = False, True
            continue
        if not body or not stripped or stripped.startswith("//"):
            continue
        tokens = stripped.split()
        try:
            float(tokens[0])
        except ValueError:
            scan.skipped.append((number, stripped))
            continue
        rest = " ".join(tokens[1:])
        if tokens[1:2] == ["CANFD"] or any(event in rest for event in _ASC_EVENTS):
            continue  # read by python-can, not checked here
        if len(tokens) < 6 or tokens[3] not in ("Rx", "Tx") or tokens[4] not in ("d", "r"):
            scan.skipped.append((number, stripped))
            continue
        identifier = tokens[2][:-1] if tokens[2][-1:] in "xX" else tokens[2]
        if not identifier or not set(identifier) <= _HEX_BYTE:
            scan.unreadable.append((number, f"identifier {tokens[2]!r}"))
            continue
        if tokens[4] == "r":
            continue
        try:
            dlc = int(tokens[5], 16)
        except ValueError:
            scan.unreadable.append((number, f"DLC {tokens[5]!r}"))
            continue
        data = tokens[6:6 + min(dlc, 8)]
        if any(len(byte) != 2 or not set(byte) <= _HEX_BYTE for byte in data):
            scan.unreadable.append((number, f"data {' '.join(data)!r}"))
        elif len(data) < min(dlc, 8):
            scan.unreadable.append((number, f"DLC {dlc} with {len(data)} data byte(s)"))
    return scan


def _messages(reader: Any) -> list[Any]:
    try:
        return [m for m in reader if not m.is_remote_frame and (m.is_error_frame or not m.is_extended_id)]
    finally:
        reader.stop()


# --- replaying -------------------------------------------------------------------------------------

class _DriveTime:
    """The drives' clock: the trace's time as the replay runs, or set step by step (lockstep)."""

    def __init__(self, wall: Clock, speed: float, stepped: bool) -> None:
        self.wall = wall
        self.start = wall.now()
        self._speed = speed
        self._stepped = stepped
        self.value = 0.0

    def trace_time(self) -> float:
        """Trace seconds since the replay began (wall time times the speed)."""
        return (self.wall.now() - self.start) * self._speed

    def now(self) -> float:
        return self.value if self._stepped else self.trace_time()


def infer_nodes(frames: Sequence[TraceFrame], controller_node: int | None = None) -> list[int]:
    """The drives' node IDs seen in a trace: SDO requests and responses, TPDO1s, heartbeats and
    boot-ups (not the controller's)."""
    nodes: set[int] = set()
    for frame in frames:
        if frame.is_error_frame:
            continue
        bases = (SDO_TX_BASE, TPDO_BASES[0], HEARTBEAT_BASE) if frame.is_rx else (SDO_RX_BASE,)
        if frame.cob_id & 0x780 in bases and frame.cob_id & 0x7F:
            nodes.add(frame.cob_id & 0x7F)
    nodes.discard(controller_node if controller_node is not None else _controller_node(frames))
    return sorted(nodes)


def _controller_node(frames: Sequence[TraceFrame]) -> int:
    """The controller's node: the one whose heartbeat it sent (default 127)."""
    for frame in frames:
        if frame.from_controller and HEARTBEAT_BASE < frame.cob_id < HEARTBEAT_BASE + 128:
            return frame.cob_id - HEARTBEAT_BASE
    return 127


def replay(frames: Sequence[TraceFrame], configs: Sequence[DriveConfig] | None = None, speed: float = 1.0,
           controller_node: int | None = None, lockstep: LockstepTiming | None = None,
           wall: Clock | None = None) -> ReplayReport:
    """Send the trace's controller frames to emulated drives (``configs``, else one per node seen
    in the trace with DriveConfig defaults) at their recorded times divided by ``speed`` on the
    ``wall`` clock; compare the answers. ``lockstep``: the trace is a lockstep run's (see the
    module)."""
    import can

    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed {speed}: must be a finite number > 0")
    controller = [f for f in frames if f.from_controller]
    if not controller:
        raise ValueError("the trace has no controller (Tx) frames to replay")
    seen = infer_nodes(frames, controller_node)
    wiring_note = None if configs is None else _wiring_note(seen, [c.node_id for c in configs])
    if configs is None:
        configs = [DriveConfig(node) for node in seen]
    if not configs:
        raise ValueError("no drive to replay to: none given and no node seen in the trace")
    ticks = _lockstep_ticks(controller, lockstep) if lockstep is not None else {}

    channel = f"snake_hil-replay-{uuid.uuid4().hex[:12]}"
    servos = {c.node_id: IdealServo() for c in configs}
    clock = _DriveTime(wall or WallClock(), speed, stepped=lockstep is not None)
    replayed: list[TraceFrame] = []
    host = can.Bus(interface="virtual", channel=channel)  # the controller's end; open first: it hears the boot-ups
    chain: CanDriveChain | None = None
    try:
        device = can.Bus(interface="virtual", channel=channel)
        try:
            chain = CanDriveChain(device, configs, servos, clock=clock, tick_in_thread=lockstep is None)
            chain.start()
            chain.settle()
            _drain(host, clock, replayed)
            previous = 0.0
            late = 0.0  # how far behind the trace's schedule the replay sent a frame, at most [s]
            for i, frame in enumerate(controller):
                _sleep_until(clock, frame.timestamp / speed)
                if lockstep is None:
                    late = max(late, clock.wall.now() - clock.start - frame.timestamp / speed)
                _drain(host, clock, replayed)
                now = frame.timestamp if lockstep is None else ticks.get(i, previous)
                if now > previous:  # the servos move on with the drives' time
                    for servo in servos.values():
                        servo.advance(now - previous)
                    previous = now
                    if lockstep is not None:  # as the run did: physics, clock, then the drives' tick
                        clock.value = now
                        chain.tick(now)
                        _drain(host, clock, replayed)
                replayed.append(TraceFrame(frame.timestamp, frame.cob_id, frame.data, is_rx=False))
                host.send(can.Message(arbitration_id=frame.cob_id, data=frame.data, is_extended_id=False))
                if not chain.settle():
                    log.warning("replay: the drives did not take 0x%03X within 1 s", frame.cob_id)
            _sleep_until(clock, (frames[-1].timestamp + _TAIL) / speed)
            _drain(host, clock, replayed)
        finally:
            if chain is not None:
                chain.stop()
            device.shutdown()
    finally:
        host.shutdown()
    # a replay that fell behind the trace sent what followed closer together: the drives' periodic
    # frames in that span are fewer, and a state that short may get no beat (as a stalled thread)
    stall = max(chain.longest_tick_gap if chain is not None else 0.0, late * speed)
    report = compare(frames, replayed, sorted(c.node_id for c in configs), on_wall_clock=lockstep is None,
                     drive_stall=stall)
    report.frames_replayed = len(controller)
    report.speed = speed
    report.duration = frames[-1].timestamp
    report.lockstep = lockstep
    if wiring_note is not None:
        report.notes.insert(0, wiring_note)
    return report


def _wiring_note(seen: Sequence[int], given: Sequence[int]) -> str | None:
    """What the drives given to replay to and the nodes seen in the trace do not share (None: the
    same nodes)."""
    only_trace, only_given = sorted(set(seen) - set(given)), sorted(set(given) - set(seen))
    if not only_trace and not only_given:
        return None
    parts = []
    if only_trace:
        parts.append(f"{_nodes(only_trace)} in the trace but not in the drives given (the wiring): their "
                     "recorded answers have no drive to come from")
    if only_given:
        parts.append(f"{_nodes(only_given)} in the drives given (the wiring) but not seen in the trace")
    return "the wiring does not match the trace's nodes: " + "; ".join(parts)


def _lockstep_ticks(controller: Sequence[TraceFrame], timing: LockstepTiming) -> dict[int, float]:
    """Controller frame index -> the virtual time the lockstep run had ticked its drives to before
    that frame: k periods before the SYNC of control tick k (k >= 1)."""
    syncs = [i for i, frame in enumerate(controller) if frame.cob_id == SYNC_COB_ID]
    first = len(syncs) - timing.ticks if timing.ticks is not None and timing.ticks <= len(syncs) else 0
    return {i: k * timing.period for k, i in enumerate(syncs[first:]) if k > 0}


def _sleep_until(clock: _DriveTime, due: float) -> None:
    """Wait until ``due`` seconds of wall time after the replay began."""
    remaining = due - (clock.wall.now() - clock.start)
    if remaining > 0:
        time.sleep(remaining)


def _drain(bus: Any, clock: _DriveTime, out: list[TraceFrame]) -> None:
    """Every frame the drives have put on the bus so far, as answers at the replay's trace time."""
    while (message := bus.recv(timeout=0)) is not None:
        out.append(TraceFrame(clock.trace_time(), int(message.arbitration_id), bytes(message.data), True,
                              bool(message.is_error_frame)))


# --- comparing -------------------------------------------------------------------------------------

#: (window: index of the controller frame opening it, -1 before the first; kind; node)
_Key = tuple[int, str, int]


@dataclass
class _Grouped:
    windows: dict[_Key, list[TraceFrame]] = field(default_factory=dict)
    heartbeats: dict[int, list[TraceFrame]] = field(default_factory=dict)
    emcys: dict[int, list[TraceFrame]] = field(default_factory=dict)
    requests: list[TraceFrame] = field(default_factory=list)
    error_frames: int = 0
    #: window -> error frames in it
    errors_in: dict[int, int] = field(default_factory=dict)


def _kind(frame: TraceFrame) -> tuple[str, int]:
    """What a drive's frame is ("sdo", "tpdo1", "tpdo", "emcy", "bootup", "heartbeat", else
    "other") and its node (its COB-ID for "other")."""
    cob, node, base = frame.cob_id, frame.cob_id & 0x7F, frame.cob_id & 0x780
    if node == 0 or cob > 0x7FF:
        return "other", cob
    if base == SDO_TX_BASE:
        return "sdo", node
    if base == TPDO_BASES[0]:
        return "tpdo1", node
    if base in TPDO_BASES:
        return "tpdo", node
    if base == EMCY_BASE:
        return "emcy", node
    if base == HEARTBEAT_BASE and frame.data:
        return ("bootup" if frame.data[0] == NmtState.BOOT_UP else "heartbeat"), node
    return "other", cob


def _group(sequence: Sequence[TraceFrame]) -> _Grouped:
    """Split a trace into the controller's frames and the answers of each window (a TPDO's window
    opens at the SYNC it answers); periodic heartbeats and EMCYs by node; error frames counted."""
    grouped = _Grouped()
    window = sync = -1
    for frame in sequence:
        if frame.is_error_frame:
            grouped.error_frames += 1
            grouped.errors_in[window] = grouped.errors_in.get(window, 0) + 1
            continue
        if frame.from_controller:
            grouped.requests.append(frame)
            window = len(grouped.requests) - 1
            if frame.cob_id == SYNC_COB_ID:
                sync = window
            continue
        kind, node = _kind(frame)
        if kind in ("heartbeat", "emcy"):
            (grouped.heartbeats if kind == "heartbeat" else grouped.emcys).setdefault(node, []).append(frame)
            continue
        key = (sync if kind in ("tpdo1", "tpdo") else window, kind, node)
        grouped.windows.setdefault(key, []).append(frame)
    return grouped


def _physics_upload(data: bytes) -> bool:
    """An SDO initiate-upload response of a physics-valued object."""
    return len(data) == 8 and data[0] & 0xE0 == 0x40 and struct.unpack_from("<H", data, 1)[0] in PHYSICS_OBJECTS


def statuswords_agree(expected: int, got: int) -> bool:
    """The recorded statusword ``expected`` and the replayed ``got`` equal but for what follows the
    motion, not the protocol, in the one direction it can go: the recorded plant's joints may still
    be moving where the replay's ideal servos, which stop and reach their targets at once, already
    are at rest -- the recorded target not yet reached (bit 10) where the replayed one is, the
    recorded stop still ramping where the replayed one has ended (quick stop active / switch on
    disabled, fault reaction active / fault). Not the other way round: a replayed drive still
    ramping or short of its target where the recorded one was done is a discrepancy."""
    difference = expected ^ got
    if difference == 0:
        return True
    if difference == cia402.TARGET_REACHED:
        return bool(got & cia402.TARGET_REACHED)
    ending = (cia402.state_of(expected), cia402.state_of(got))
    others = ~(0x006F | cia402.VOLTAGE_ENABLED | cia402.TARGET_REACHED)  # bits besides the state's
    return ending in _STOP_ENDINGS and difference & others == 0


#: (recorded, replayed): a stop the recorded plant was still ramping, ended at once in the replay
_STOP_ENDINGS = frozenset({(State.QUICK_STOP_ACTIVE, State.SWITCH_ON_DISABLED),
                           (State.FAULT_REACTION_ACTIVE, State.FAULT)})


def _agrees(kind: str, expected: TraceFrame, got: TraceFrame) -> bool:
    e, g = expected.data, got.data
    if kind == "sdo":
        if e == g or (_physics_upload(e) and g[:4] == e[:4]):
            return True
        return (len(e) == len(g) == 8 and e[:4] == g[:4] == _STATUSWORD_UPLOAD and e[6:] == g[6:]
                and statuswords_agree(_u16(e, 4), _u16(g, 4)))
    if kind == "tpdo1":
        return len(e) == len(g) >= 2 and statuswords_agree(_u16(e, 0), _u16(g, 0))
    if kind == "tpdo":
        return len(e) == len(g)
    return e == g


def _u16(data: bytes, offset: int) -> int:
    return int(struct.unpack_from("<H", data, offset)[0])


def _position(data: bytes) -> int | None:
    return struct.unpack_from("<i", data, 2)[0] if len(data) >= 6 else None


def compare(recorded: Sequence[TraceFrame], replayed: Sequence[TraceFrame], nodes: Sequence[int],
            on_wall_clock: bool = True, drive_stall: float = 0.0) -> ReplayReport:
    """Compare a replay's sequence (the controller's frames with the answers in between) with the
    recorded trace, by the rules of the module; ``on_wall_clock``: the drives' time was the trace's
    (False: a lockstep run's virtual time, see :func:`heartbeat_tolerance`). ``drive_stall``: the
    longest the emulated drives' thread went unscheduled [s]; a heartbeat state that lasted less
    than that may have had no beat of its own (noted, not a mismatch)."""
    rec, rep = _group(recorded), _group(replayed)
    notes: list[str] = []
    # before the first controller frame: drives that booted before the recording began are not in
    # the trace there (the recorder opens its bus while the drives come up: all, the first few or
    # none). Those the replay sent before the first the trace has are left out; a later one missing
    # is a mismatch
    before = _booted_before_the_recording(replayed, rec)
    dropped = sum(len(rep.windows.pop(k)) for k in before)
    if dropped:
        notes.append(f"the trace starts after the boot-up of {len(before)} drive(s): the replay's {dropped} "
                     "frame(s) of theirs before the first controller frame not compared")
    behind = _regroup_late_tpdos(rec, rep)
    if behind:
        notes.append(f"{behind} recorded TPDO(s) came after the next SYNC, two in its window (a drive's thread late "
                     "on a loaded machine): compared with the SYNC they answer")
    mismatches: list[Mismatch] = []
    compared = late = destroyed = 0
    max_difference: int | None = None
    last = len(rec.requests) - 1
    errors_left = dict(rec.errors_in)
    for key in sorted(set(rec.windows) | set(rep.windows)):
        index, kind, _node = key
        request = rec.requests[index] if index >= 0 else None
        t = request.timestamp if request is not None else 0.0
        for expected, got in zip_longest(rec.windows.get(key, []), rep.windows.get(key, [])):
            compared += expected is not None
            if expected is None and kind in _MAY_GO_MISSING:
                if index == last:  # the recording may have stopped before it came
                    late += 1
                    continue
                if errors_left.get(index, 0) > 0:  # an error frame took its place on the wire
                    errors_left[index] -= 1
                    destroyed += 1
                    continue
            if expected is not None and got is not None:
                if kind == "tpdo1":
                    a, b = _position(expected.data), _position(got.data)
                    if a is not None and b is not None:
                        max_difference = max(max_difference or 0, abs(a - b))
                if _agrees(kind, expected, got):
                    continue
            where = f"after {_describe(request)}" if request is not None else "before the first controller frame"
            mismatches.append(Mismatch(t, request, expected, got,
                                       f"t={t:.4f} s {where}: expected {_show(expected)}, got {_show(got)}"))
    end = recorded[-1].timestamp if recorded else 0.0
    for node in sorted(set(rec.emcys) | set(rep.emcys)):
        expected_emcys = rec.emcys.get(node, [])
        compared += len(expected_emcys)
        # a replay that fell behind (a loaded machine: drive_stall counts its lateness) stamps its
        # answers that much later: one that came before the recording's end plus that is the trace's
        found, after_end = _compare_emcys(node, expected_emcys, rep.emcys.get(node, []),
                                          end + (drive_stall if on_wall_clock else 0.0))
        mismatches.extend(found)
        late += after_end
    for node in sorted(set(rec.heartbeats) | set(rep.heartbeats)):
        expected_beats, got_beats = rec.heartbeats.get(node, []), rep.heartbeats.get(node, [])
        compared += len(expected_beats)
        want, have = _states(expected_beats), _states(got_beats)
        if (not _same_states(want, have, expected_beats, got_beats) and on_wall_clock
                and _within_a_stall(want, have, expected_beats, drive_stall)):
            notes.append(f"node {node}: heartbeat states {_state_names(have)} for {_state_names(want)}: the drives' "
                         f"thread went {1e3 * drive_stall:.0f} ms unscheduled (a loaded machine), longer than a "
                         "period: a state that short may send no beat; not compared")
        elif not _same_states(want, have, expected_beats, got_beats):
            t = expected_beats[0].timestamp if expected_beats else 0.0
            mismatches.append(Mismatch(
                t, None, expected_beats[0] if expected_beats else None, got_beats[0] if got_beats else None,
                f"heartbeat states of node {node} (repeats removed): expected {_state_names(want)}, "
                f"got {_state_names(have)}"))
        tolerance = heartbeat_tolerance(len(expected_beats), on_wall_clock)
        if on_wall_clock and drive_stall > 0 and len(expected_beats) >= 2:  # the beats a stall may have cost
            period = (expected_beats[-1].timestamp - expected_beats[0].timestamp) / (len(expected_beats) - 1)
            tolerance += math.ceil(drive_stall / period) if period > 0 else 0
        if expected_beats and got_beats and abs(len(got_beats) - len(expected_beats)) > tolerance:
            mismatches.append(Mismatch(
                expected_beats[0].timestamp, None, expected_beats[0], got_beats[0],
                f"periodic heartbeats of node {node}: expected {len(expected_beats)} as recorded, got "
                f"{len(got_beats)} (more than {tolerance} apart: is its producer heartbeat time, 0x1017, "
                "right?)"))
    if destroyed:
        notes.append(f"{destroyed} replayed answer(s) (TPDO or SDO response) missing from the trace where it has an "
                     "error frame in the same window (destroyed on the wire): not compared")
    if late:
        notes.append(f"{late} replayed answer(s) (TPDO, SDO response or EMCY) after the recording stopped are not in "
                     "the trace: not compared")
    mismatches.sort(key=lambda m: m.t)
    return ReplayReport(len(rec.requests), compared, mismatches, max_difference, list(nodes),
                        error_frames=rec.error_frames, notes=notes)


def _booted_before_the_recording(replayed: Sequence[TraceFrame], rec: _Grouped) -> list[_Key]:
    """The replay's windows before its first controller frame, in the order it sent them, up to
    the first one the recording has too (all of them if it has none)."""
    keys: list[_Key] = []
    for frame in replayed:
        if frame.from_controller:
            break
        if frame.is_error_frame:
            continue
        kind, node = _kind(frame)
        if kind in ("heartbeat", "emcy"):
            continue
        key = (-1, kind, node)
        if key in rec.windows:
            break
        if key not in keys:
            keys.append(key)
    return keys


def _regroup_late_tpdos(rec: _Grouped, rep: _Grouped) -> int:
    """A synchronous TPDO the recording has one SYNC late -- none in its SYNC's window, two in the
    next one, where the replay has one in each -- was one answer a drive sent late: its first
    frame of the next window goes back to the window of the SYNC it answers. The count moved."""
    syncs = sorted({key[0] for key in rec.windows if key[1] == "tpdo1"} | {key[0] for key in rep.windows
                                                                             if key[1] == "tpdo1"})
    following = dict(itertools.pairwise(syncs))
    moved = 0
    for key in sorted(k for k in rep.windows if k[1] == "tpdo1"):
        index, kind, node = key
        after = following.get(index)
        if after is None or rec.windows.get(key):
            continue
        later = (after, kind, node)
        if len(rep.windows[key]) == 1 and len(rep.windows.get(later, [])) == 1 and len(rec.windows.get(later, [])) == 2:
            rec.windows[key] = [rec.windows[later].pop(0)]
            moved += 1
    return moved


def heartbeat_tolerance(recorded: int, on_wall_clock: bool = True) -> int:
    """How many periodic heartbeats a node's replay may send more or fewer than the ``recorded``
    number: :data:`HEARTBEAT_SLACK` for where the trace cuts the period at its start and end; on
    the wall clock :data:`HEARTBEAT_DRIFT` of the number more, as the drift grows with the trace:
    an emulated producer sends at the first tick of its thread (1 ms, more on a loaded machine)
    at or after its period, so its beats fall behind by a few percent of a short period (and the
    recorded drives had timers of their own). A lockstep run's are ticked on the virtual clock,
    which the replay keeps exactly: the slack only. Either way a dead or unset producer, or a period
    off by a unit or a factor, is far out."""
    drift = math.ceil(HEARTBEAT_DRIFT * recorded) if on_wall_clock else 0
    return HEARTBEAT_SLACK + drift


def _compare_emcys(node: int, expected: Sequence[TraceFrame], got: Sequence[TraceFrame],
                   end: float) -> tuple[list[Mismatch], int]:
    """A node's EMCYs, recorded and replayed, as ordered sequences, byte for byte, whenever they
    came (an asynchronous EMCY such as the heartbeat consumer's follows the drives' clock, not a
    request): the mismatches, and how many of the replay's came after the recording's ``end`` [s]
    (the recording stopped before them: not mismatches)."""
    mismatches: list[Mismatch] = []
    extra_after_end = 0
    matcher = SequenceMatcher(None, [f.data for f in expected], [f.data for f in got], autojunk=False)
    for tag, i1, i2, j1, j2 in matcher.get_opcodes():
        if tag == "equal":
            continue
        if tag == "insert" and i1 == len(expected) and j2 == len(got):  # extra ones at the end
            after_end = [g for g in got[j1:j2] if g.timestamp > end]
            extra_after_end += len(after_end)
            j2 -= len(after_end)
        for k, (e, g) in enumerate(zip_longest(expected[i1:i2], got[j1:j2])):
            t = e.timestamp if e is not None else g.timestamp if g is not None else 0.0
            which = f"recorded EMCY #{i1 + k + 1}" if e is not None else f"replayed EMCY #{j1 + k + 1}"
            mismatches.append(Mismatch(t, None, e, g, f"t={t:.4f} s {which} of node {node} (its EMCYs in order, "
                                       f"whenever they came): expected {_show(e)}, got {_show(g)}"))
    return mismatches, extra_after_end


def _states(beats: Sequence[TraceFrame]) -> list[int]:
    """The heartbeat states in order, repeats removed."""
    states: list[int] = []
    for beat in beats:
        state = beat.data[0] & 0x7F  # bit 7: the toggle bit of node guarding
        if not states or states[-1] != state:
            states.append(state)
    return states


def _beat_bringing(beats: Sequence[TraceFrame], count: int) -> TraceFrame | None:
    """The beat that brings the count-th state of :func:`_states` (None: there is none)."""
    seen, previous = 0, None
    for beat in beats:
        state = beat.data[0] & 0x7F
        if state != previous:
            seen, previous = seen + 1, state
            if seen == count:
                return beat
    return None


def _within_a_stall(want: list[int], have: list[int], expected: Sequence[TraceFrame], stall: float) -> bool:
    """The replayed states are the recorded ones with some left out, and the drives' thread stalled
    for at least one recorded heartbeat period."""
    if len(expected) < 2 or not have:
        return False
    period = (expected[-1].timestamp - expected[0].timestamp) / (len(expected) - 1)
    remaining = iter(want)
    return stall >= period and all(state in remaining for state in have)


def _same_states(want: list[int], have: list[int], expected: Sequence[TraceFrame], got: Sequence[TraceFrame]) -> bool:
    """Equal sequences of heartbeat states; or one the other's beginning, when the longer one moved
    on only after the shorter one's last beat (its next beat fell past the end of the trace:
    heartbeats are periodic, not answers)."""
    if want == have:
        return True
    (short, short_beats), (long, long_beats) = sorted([(want, expected), (have, got)], key=lambda side: len(side[0]))
    if not short or long[: len(short)] != short:
        return False
    moved_on = _beat_bringing(long_beats, len(short) + 1)
    return moved_on is not None and moved_on.timestamp > short_beats[-1].timestamp


def _state_names(states: Sequence[int]) -> str:
    if not states:
        return "none"
    return " -> ".join(NmtState(s).name.lower().replace("_", "-") if s in NmtState._value2member_map_
                       else f"0x{s:02X}" for s in states)


# --- describing ------------------------------------------------------------------------------------

def _hex(data: bytes) -> str:
    return " ".join(f"{b:02X}" for b in data)


def _describe(request: TraceFrame) -> str:
    """A controller frame in words: "SDO download 0x6040 to node 1", "SYNC", "RPDO2 to node 3"."""
    cob, data = request.cob_id, request.data
    node, base = cob & 0x7F, cob & 0x780
    if cob == NMT_COB_ID and len(data) >= 2:
        command = (NmtCommand(data[0]).name.lower().replace("_", " ") if data[0] in NmtCommand._value2member_map_
                   else f"command 0x{data[0]:02X}")
        return f"NMT {command} to " + ("all nodes" if data[1] == 0 else f"node {data[1]}")
    if cob == SYNC_COB_ID:
        return "SYNC"
    if base == SDO_RX_BASE and node and len(data) == 8:
        index, sub = struct.unpack_from("<HB", data, 1)
        target = f"0x{index:04X}" + (f" sub {sub}" if sub else "")
        return {
            0: f"SDO download segment to node {node}",
            1: f"SDO download {target} to node {node}",
            2: f"SDO upload {target} from node {node}",
            3: f"SDO upload segment from node {node}",
            4: f"SDO abort to node {node}",
        }.get(data[0] >> 5, f"SDO request 0x{data[0]:02X} to node {node}")
    if base in RPDO_BASES and node:
        return f"RPDO{RPDO_BASES.index(base) + 1} to node {node}"
    if base == HEARTBEAT_BASE and node:
        return f"the controller's heartbeat (node {node})"
    return f"frame {request}"


def _show(frame: TraceFrame | None) -> str:
    """A drive's frame with what it means where that helps (an abort code, a statusword)."""
    if frame is None:
        return "nothing"
    data, base = frame.data, frame.cob_id & 0x780
    note = ""
    if base == SDO_TX_BASE and len(data) == 8 and data[0] == 0x80:
        code = struct.unpack_from("<I", data, 4)[0]
        name = Abort(code).name.lower().replace("_", " ") if code in Abort._value2member_map_ else "unknown code"
        note = f" (abort 0x{code:08X}: {name})"
    elif base == TPDO_BASES[0] and len(data) >= 2:
        note = f" (statusword 0x{struct.unpack_from('<H', data)[0]:04X})"
    elif base == EMCY_BASE and frame.cob_id != SYNC_COB_ID and len(data) >= 2:
        note = f" (error code 0x{struct.unpack_from('<H', data)[0]:04X})"
    return f"{frame}{note}"


def _node_of(mismatch: Mismatch) -> int | None:
    """The node a mismatch is about: its recorded answer's, else its replayed one's."""
    frame = mismatch.expected or mismatch.got
    return None if frame is None else frame.cob_id & 0x7F


def _nodes(nodes: Sequence[int]) -> str:
    """"nodes 1-5, 7" for [1, 2, 3, 4, 5, 7]."""
    return ("node " if len(set(nodes)) == 1 else "nodes ") + id_ranges(nodes)
