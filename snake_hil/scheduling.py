"""Real-time scheduling for the two wall-clock sides of a run: the control loop and the plant process.

Each side asks for ``SCHED_FIFO`` at a moderate priority for the thread that calls
:func:`request_realtime` (and the threads it starts afterwards), as ros2_control's controller
manager does. Where the system does not permit it (not root, no ``CAP_SYS_NICE``, no
``RLIMIT_RTPRIO``) the side keeps its policy and says so in one log line; the run's summary says
which policy each side got.

Guards, because on this machine class RT throttling is off (``sched_rt_runtime_us`` equals
``sched_rt_period_us``) and a spinning ``SCHED_FIFO`` thread would own a core:

- a moderate priority (:data:`CONTROLLER_PRIORITY`, the plant one above it: it answers the
  controller), far below the kernel's own threads;
- with three or more CPUs the real-time threads are kept off CPU 0 (:func:`realtime_cpus`), left
  to normal tasks. With two they are not pinned: on one core the plant (one step above) starved
  the controller (a CAN run missed its heartbeat by 100 ms and every drive stopped); there the
  guard is that neither side ever busy-waits, so together they use well under a core;
- ``RLIMIT_RTTIME``: a real-time thread that runs :data:`RTTIME_SOFT_S` without blocking gets
  ``SIGXCPU``, on which the whole process goes back to the normal policy (logged, and counted as
  ``demoted``); past :data:`RTTIME_HARD_S` the kernel kills it;
- children do not inherit the policy (``SCHED_RESET_ON_FORK``): a recorder or a plot stays normal.

The loops themselves never busy-wait: they sleep to their next period, and the serial port's
reads block in ``select`` (:class:`snake_hil.serial_port.BlockingSerialPort`).

The garbage collector: a full collection walks every object the process holds -- with numpy,
scipy, numba, PyBullet and matplotlib loaded that is over 100 ms, and it came 4.5 s into a CAN
HIL run every time, long enough for every drive's heartbeat consumer to stop it. A wall-clock loop
runs inside :func:`collector_frozen`: what exists when the loop starts is collected once and then
frozen (``gc.freeze``), so later collections walk only what the run allocates.

Not modelled: memory locking (``mlockall``) and CPU isolation (``isolcpus``); a lab that needs hard
real-time guarantees sets those up on its robot PC.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import resource
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

#: SCHED_FIFO priority of the control loop (1..99; ros2_control's default is 50)
CONTROLLER_PRIORITY = 40
#: the plant process answers the controller's requests: one step above it
PLANT_PRIORITY = 41
#: a real-time thread that runs this long without blocking gets SIGXCPU and the process is demoted [s]
RTTIME_SOFT_S = 0.5
#: ... and the kernel kills it past this [s]
RTTIME_HARD_S = 2.0
#: ``SNAKE_HIL_RT=off`` keeps both sides at the normal policy (to compare, or on a machine shared
#: with other real-time work)
ENVIRONMENT_VARIABLE = "SNAKE_HIL_RT"

NORMAL = "SCHED_OTHER"
FIFO = "SCHED_FIFO"


@dataclass
class Scheduling:
    """The policy one side asked for and got (for the run's summary)."""

    policy: str
    priority: int = 0
    #: the CPUs the real-time thread may run on (None: not pinned)
    cpus: list[int] | None = None
    #: why it is not SCHED_FIFO (not permitted, turned off, unsupported)
    reason: str | None = None
    #: demoted to the normal policy by SIGXCPU (a real-time thread ran too long without blocking)
    demoted: bool = False
    _previous: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def realtime(self) -> bool:
        return self.policy == FIFO and not self.demoted

    def as_dict(self) -> dict[str, Any]:
        return {"policy": self.policy, "priority": self.priority, "cpus": self.cpus, "reason": self.reason,
                "demoted": self.demoted}

    @classmethod
    def parse(cls, token: str) -> Scheduling:
        """The inverse of :meth:`describe` (another process's ready line)."""
        demoted = token.endswith("(demoted)")
        token = token.removesuffix("(demoted)")
        if not token.startswith(FIFO + ":"):
            return cls(NORMAL if token in ("", NORMAL) else token)
        return cls(FIFO, int(token.removeprefix(FIFO + ":")), demoted=demoted)

    def describe(self) -> str:
        """One word-like token for a ready line: ``SCHED_FIFO:41`` or ``SCHED_OTHER``."""
        if self.policy == FIFO:
            return f"{FIFO}:{self.priority}" + ("(demoted)" if self.demoted else "")
        return NORMAL


#: the grant SIGXCPU's handler marks demoted (one assignment: no lock, a handler must not take one)
_active: Scheduling | None = None


#: the GIL switch interval of a real-time process [s] (Python's default is 5 ms)
REALTIME_SWITCH_INTERVAL = 0.0005


@contextlib.contextmanager
def short_gil_slices(enabled: bool = True) -> Iterator[None]:
    """Let threads hand over the GIL every ``REALTIME_SWITCH_INTERVAL`` until the block ends.

    Python's default (5 ms) lets a thread running Python code hold one that comes back from a
    blocking call for 5 ms: in the controller, the decision worker held the loop after every read
    of the serial port (a 22-servo sync read took 22-25 ms instead of 5 ms); in the plant process,
    the physics loop held the bus thread between the servos of a sync read (30 servos at n = 16:
    14 ms instead of 3 ms). Nothing when not ``enabled``."""
    if not enabled:
        yield
        return
    previous = sys.getswitchinterval()
    sys.setswitchinterval(REALTIME_SWITCH_INTERVAL)
    try:
        yield
    finally:
        sys.setswitchinterval(previous)


@contextlib.contextmanager
def collector_frozen(enabled: bool = True) -> Iterator[None]:
    """Collect once, then freeze what exists (see the module's docstring) until the block ends;
    nothing when not ``enabled``."""
    if not enabled:
        yield
        return
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def request_realtime(priority: int, who: str, soft_s: float = RTTIME_SOFT_S,
                     hard_s: float = RTTIME_HARD_S) -> Scheduling:
    """SCHED_FIFO at ``priority`` for the calling thread (and the threads it starts later), with
    ``RLIMIT_RTTIME`` armed; or the current policy, logged once, where that is not permitted, or
    outside the main thread (where SIGXCPU's handler is installed). Undo it with :func:`release`."""
    global _active
    if os.environ.get(ENVIRONMENT_VARIABLE, "").strip().lower() in ("0", "off", "no", "false"):
        log.info("%s: real-time priority turned off (%s=off): the normal policy", who, ENVIRONMENT_VARIABLE)
        return Scheduling(NORMAL, reason=f"{ENVIRONMENT_VARIABLE}=off")
    if not hasattr(os, "sched_setscheduler") or not hasattr(resource, "RLIMIT_RTTIME"):
        log.info("%s: this system has no SCHED_FIFO: the normal policy", who)
        return Scheduling(NORMAL, reason="unsupported")
    if threading.current_thread() is not threading.main_thread():  # SIGXCPU's handler could not be installed
        log.info("%s: not in the main thread: the normal policy", who)
        return Scheduling(NORMAL, reason="not in the main thread")
    previous: dict[str, Any] = {"policy": os.sched_getscheduler(0), "param": os.sched_getparam(0),
                                "rttime": resource.getrlimit(resource.RLIMIT_RTTIME),
                                "sigxcpu": signal.getsignal(signal.SIGXCPU)}
    soft, hard = int(soft_s * 1e6), int(hard_s * 1e6)
    try:
        # the limit first: a thread must never be real-time without it
        current_hard = previous["rttime"][1]
        if current_hard != resource.RLIM_INFINITY:
            hard = min(hard, current_hard)
        resource.setrlimit(resource.RLIMIT_RTTIME, (min(soft, hard), hard))
        signal.signal(signal.SIGXCPU, _on_sigxcpu)
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(priority))
    except OSError as err:
        _restore_limits(previous)
        why = "not permitted" if isinstance(err, PermissionError) else (err.strerror or str(err))
        log.warning("%s: SCHED_FIFO %s (%s): it runs at the normal policy, so other work on this machine can "
                    "delay it", who, why, "needs root or CAP_SYS_NICE" if isinstance(err, PermissionError) else err)
        return Scheduling(NORMAL, reason=why)
    cpus = realtime_cpus()
    if cpus is not None:
        with contextlib.suppress(OSError):
            previous["affinity"] = os.sched_getaffinity(0)
            os.sched_setaffinity(0, cpus)
    granted = Scheduling(FIFO, priority, cpus, _previous=previous)
    _active = granted
    log.info("%s: SCHED_FIFO priority %d on CPU %s (RLIMIT_RTTIME %.2f/%.2f s)", who, priority,
             "any" if cpus is None else ",".join(map(str, cpus)), soft_s, hard_s)
    return granted


def release(granted: Scheduling) -> None:
    """Back to the policy, CPUs and limits there were before :func:`request_realtime`. Never raises."""
    global _active
    if granted.policy != FIFO:
        return
    previous = granted._previous
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, previous["policy"], previous["param"])
    if "affinity" in previous:
        with contextlib.suppress(OSError):
            os.sched_setaffinity(0, previous["affinity"])
    _restore_limits(previous)
    if _active is granted:
        _active = None


def realtime_cpus() -> list[int] | None:
    """Every CPU this process may use but the first, with three or more; else None (not pinned)."""
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None
    return allowed[1:] if len(allowed) >= 3 else None


def _restore_limits(previous: dict[str, Any]) -> None:
    with contextlib.suppress(OSError, ValueError):
        resource.setrlimit(resource.RLIMIT_RTTIME, previous["rttime"])
    if threading.current_thread() is threading.main_thread():
        with contextlib.suppress(OSError, ValueError, TypeError):
            signal.signal(signal.SIGXCPU, previous["sigxcpu"])


def demote_process() -> int:
    """Every thread of this process back to the normal policy, on every CPU it had; how many were changed."""
    changed = 0
    try:
        tasks = [int(tid) for tid in os.listdir("/proc/self/task")]
    except OSError:
        tasks = [0]
    active = _active
    everywhere = active._previous.get("affinity") if active is not None else None
    for tid in tasks:
        try:
            if os.sched_getscheduler(tid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) != os.SCHED_OTHER:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                changed += 1
            if everywhere is not None:
                os.sched_setaffinity(tid, everywhere)
        except OSError:
            continue
    return changed


def _on_sigxcpu(_number: int, _frame: Any) -> None:
    """RLIMIT_RTTIME's soft limit: a real-time thread ran too long without blocking. Never crash the
    run: the process goes on at the normal policy."""
    changed = demote_process()
    active = _active
    if active is not None:
        active.demoted = True
    log.warning("a real-time thread ran %.2f s without blocking (RLIMIT_RTTIME): %d thread(s) back to the "
                "normal policy", RTTIME_SOFT_S, changed)
