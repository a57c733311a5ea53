"""A sweep on this machine: worker processes of its own, one run each at a time, no socket.

Each worker is a ``spawn`` process (a fresh interpreter: no state of the driver's, no threads
forked) that takes tasks over a pipe and sends back their outcomes; it is started in a session of
its own, so a Ctrl-C at the terminal reaches the driver only, which then asks each running worker
to stop (SIGINT: the run gets KeyboardInterrupt and closes its run folder) and kills it after the
settle time. A worker that dies mid-run (a segfault, the OOM killer) is that run's ``failed``
outcome and is replaced. A worker whose driver dies outright gets SIGINT from the kernel (Linux's
parent-death signal), so its run stops and closes its folder.

What it does not do: spread runs over machines (that is Ray's, ``--address``), or run more at once
than the machine has cores.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any

from snake_hil.sweeps import SweepError
from snake_hil.sweeps.backends import SweepBackend
from snake_hil.sweeps.engine import RunTask, Task, execute
from snake_hil.sweeps.results import CANCELLED, Outcome, failed

log = logging.getLogger(__name__)

__all__ = ["LocalPool"]

#: Linux prctl option: the signal a process gets when its parent dies
_PR_SET_PDEATHSIG = 1
#: how long close() waits for an idle worker to exit before killing it [s]
_EXIT_WAIT = 5.0


#: the thread pools of the numeric libraries, one thread per worker: a worker is one run on one core
#: (as Ray sets them for a task of one CPU); two workers of two BLAS threads each on 2 cores made
#: a sweep 17 % slower than on Ray
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_each() -> Iterator[None]:
    """The environment a worker starts with: one thread per numeric library, unless the user set one."""
    added = [name for name in _THREAD_VARIABLES if name not in os.environ]
    for name in added:
        os.environ[name] = "1"
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


def _serve(tasks: Connection) -> None:
    """A worker: tasks in, outcomes out, until told to stop (None) or the pipe closes."""
    os.setsid()  # the terminal's Ctrl-C is the driver's to pass on
    with contextlib.suppress(Exception):  # Linux only; elsewhere a dead driver's worker finishes its run
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    while True:
        try:
            message = tasks.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if message is None:
            return
        index, task = message
        try:
            outcome = execute(task)
        except KeyboardInterrupt:  # stopped outside a run's own handling (before or after it)
            outcome = CANCELLED
        try:
            tasks.send((index, outcome))
        except (OSError, KeyboardInterrupt):
            return


@dataclass
class _Worker:
    process: Any  # multiprocessing.Process
    pipe: Connection
    task: int | None = None  # the task index it runs


class LocalPool(SweepBackend):
    """``workers`` processes on this machine (default and at most: one per core)."""

    def __init__(self, workers: int | None = None) -> None:
        cores = os.cpu_count() or 1
        if workers is not None and not 1 <= workers <= cores:
            raise SweepError(f"--workers {workers}: must be 1..{cores}, the cores of this machine (a run needs one)")
        self.size = workers or cores
        self.capacity = self.cpus = self.size
        self.where = f"this machine: {self.size} worker process(es), no network"
        self.version = "local pool"
        self._context = multiprocessing.get_context("spawn")
        self._workers: list[_Worker] = []
        self._closed = False

    # --- workers -----------------------------------------------------------------------------
    def _start_worker(self) -> _Worker:
        ours, theirs = self._context.Pipe()
        process = self._context.Process(target=_serve, args=(theirs,), name="snake-hil sweep worker", daemon=True)
        with _one_thread_each():
            process.start()
        theirs.close()
        worker = _Worker(process, ours)
        self._workers.append(worker)
        return worker

    def _retire(self, worker: _Worker) -> None:
        self._workers.remove(worker)
        with contextlib.suppress(OSError):
            worker.pipe.close()
        if worker.process.is_alive():
            worker.process.kill()
        worker.process.join(1.0)

    # --- the contract ------------------------------------------------------------------------
    def submit(self, index: int, task: RunTask | Task) -> None:
        if self._closed:
            raise SweepError("the local pool is closed")
        idle = next((w for w in self._workers if w.task is None), None)
        if idle is None:
            if len(self._workers) >= self.size:
                raise SweepError(f"the local pool runs {self.size} at once: no worker is free")
            idle = self._start_worker()
        idle.task = index
        with contextlib.suppress(OSError):  # it died while idle: the next wait() reports the task as failed
            idle.pipe.send((index, task))

    def wait(self, timeout: float) -> list[tuple[int, Outcome]]:
        busy = [w for w in self._workers if w.task is not None]
        if not busy:
            return []
        waitables: list[Any] = [w.pipe for w in busy] + [w.process.sentinel for w in busy]
        ready = set(wait(waitables, timeout))
        finished = []
        for worker in busy:
            if worker.pipe in ready or worker.process.sentinel in ready:
                finished.append(self._collect(worker))
        return finished

    def _collect(self, worker: _Worker) -> tuple[int, Outcome]:
        """The outcome of a worker's task: its answer, or ``failed`` if it died without one."""
        index = worker.task
        assert index is not None
        try:
            if worker.pipe.poll():
                answered, outcome = worker.pipe.recv()
                if answered == index and isinstance(outcome, Outcome):
                    worker.task = None
                    return index, outcome
        except (EOFError, OSError):
            pass
        worker.process.join(1.0)
        code = worker.process.exitcode
        self._retire(worker)
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        return index, failed(f"WorkerDiedError: the worker process running it died ({how})")

    def cancel(self, settle: float) -> list[tuple[int, Outcome]]:
        busy = [w for w in self._workers if w.task is not None]
        for worker in busy:
            with contextlib.suppress(ProcessLookupError, OSError):
                os.kill(worker.process.pid, signal.SIGINT)
        outcomes: list[tuple[int, Outcome]] = []
        deadline = time.monotonic() + settle
        while busy:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            for index, outcome in self.wait(left):
                outcomes.append((index, outcome))
            busy = [w for w in self._workers if w.task is not None]
        for worker in busy:  # still running (stuck outside Python code): killed
            stuck = worker.task
            assert stuck is not None
            self._retire(worker)
            outcomes.append((stuck, CANCELLED))
        # a worker that died of the interrupt itself: cancelled, not failed
        return [(i, CANCELLED if o.status == "failed" and "WorkerDiedError" in (o.error or "") else o)
                for i, o in outcomes]

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for worker in self._workers:
            with contextlib.suppress(OSError):
                worker.pipe.send(None)
        deadline = time.monotonic() + _EXIT_WAIT
        for worker in list(self._workers):
            worker.process.join(max(0.0, deadline - time.monotonic()))
            self._retire(worker)
