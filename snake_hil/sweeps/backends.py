"""Where a sweep's runs go: one contract (:class:`SweepBackend`) and the backends by name.

A sweep on this machine runs on a pool of worker processes of its own
(:class:`~snake_hil.sweeps.local_pool.LocalPool`): it opens no socket at all. Ray is for a cluster
(``--address``: :class:`~snake_hil.sweeps.ray_cluster.RayCluster`), where its ports are the
cluster's business (see the README's network exposure table); a local Ray instance would listen
on every interface, which Ray 2.60 cannot be told not to do.

The lifecycle: open (the context manager) -> :meth:`SweepBackend.submit` each task, up to
:attr:`SweepBackend.capacity` at once -> :meth:`SweepBackend.wait` for the finished ones ->
:meth:`SweepBackend.cancel` what is still running (Ctrl-C) -> :meth:`SweepBackend.close`. A task's
own failure, or its worker's death, is a ``failed`` outcome, never an exception.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from types import TracebackType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from snake_hil.sweeps.engine import RunTask, Task
    from snake_hil.sweeps.results import Outcome

__all__ = ["BACKENDS", "SweepBackend", "open_backend"]

#: the backends by name, as "module:class", imported on use (Ray only for a cluster)
BACKENDS = {
    "local": "snake_hil.sweeps.local_pool:LocalPool",
    "ray": "snake_hil.sweeps.ray_cluster:RayCluster",
}


class SweepBackend(ABC):
    """What runs a sweep's tasks (see the module's docstring)."""

    #: what the sweep runs on, for people ("3 worker processes on this machine")
    where: str = ""
    #: CPUs the runs have (one run per CPU)
    cpus: int = 0
    #: runs it takes at once (None: any number; it queues them itself)
    capacity: int | None = None
    #: what it is, for sweep.json ("local pool", "ray 2.60.0")
    version: str = ""

    @abstractmethod
    def submit(self, index: int, task: RunTask | Task) -> None:
        """Start task ``index`` (at most :attr:`capacity` in flight)."""

    @abstractmethod
    def wait(self, timeout: float) -> list[tuple[int, Outcome]]:
        """The tasks that finished, waiting at most ``timeout`` [s] for the first."""

    @abstractmethod
    def cancel(self, settle: float) -> list[tuple[int, Outcome]]:
        """End every task in flight: each is asked to stop (a run then closes its folder) and gets
        ``settle`` [s] before its worker is killed; the outcome of each (cancelled where it did not
        finish)."""

    @abstractmethod
    def close(self) -> None:
        """Stop the workers (or leave the cluster). Idempotent."""

    def __enter__(self) -> SweepBackend:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def open_backend(workers: int | None = None, address: str | None = None) -> SweepBackend:
    """The local pool of ``workers`` processes (default: one per core), or the Ray cluster at
    ``address``. SweepError (one line) if it cannot start, before any run."""
    name = "local" if address is None else "ray"
    module, _, attribute = BACKENDS[name].partition(":")
    backend_class = getattr(importlib.import_module(module), attribute)
    backend: SweepBackend = backend_class(workers) if address is None else backend_class(address)
    return backend
