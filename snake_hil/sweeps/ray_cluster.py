"""A sweep on a Ray cluster (``--address``): each run one Ray task (one CPU, no retries).

Joins the cluster at ``address`` (``auto``: a cluster this machine is part of, started with
``ray start``; ``ray://HOST:10001``: Ray Client) and leaves it at the end; when Ray is already
initialised in this process it is used as it is and left running. Ray's own output is kept off the
terminal (``log_to_driver=False``, its logger at ERROR). A cancelled task gets KeyboardInterrupt
(:func:`ray.cancel`) and still closes its run folder.

Every node needs this package installed (the same version); the run folders are written on the
node that ran them, so give ``--out`` on a shared file system to have them all in one place. The
cluster's ports (GCS, raylets, workers, Ray Client) listen on its nodes' addresses: secure the
cluster as Ray's documentation says (a private network; Ray's token authentication), not here.
"""

from __future__ import annotations

import contextlib
import logging
import os
from typing import Any

import ray
import ray.exceptions

from snake_hil.loop import signals_deferred
from snake_hil.sweeps import SweepError
from snake_hil.sweeps.backends import SweepBackend
from snake_hil.sweeps.engine import RunTask, Task, execute
from snake_hil.sweeps.results import CANCELLED, Outcome, describe_error, failed

__all__ = ["RayCluster"]

_remote_execute = ray.remote(num_cpus=1, max_retries=0)(execute)


class RayCluster(SweepBackend):
    """The Ray cluster at ``address`` (see the module's docstring). ``local_for_tests``: start a
    private local instance of that many CPUs instead, its session folder in ``temp_dir`` (its ports
    open on every interface: tests of this backend only)."""

    def __init__(self, address: str | None, *, local_for_tests: int | None = None, temp_dir: str | None = None) -> None:
        self.started_here = False
        if not ray.is_initialized():
            options: dict[str, Any] = {"log_to_driver": False, "logging_level": logging.ERROR}
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # a lab tool reports nothing home
            if local_for_tests is not None:
                options.update(num_cpus=local_for_tests, include_dashboard=False,
                               **({"_temp_dir": temp_dir} if temp_dir else {}))
            elif address:
                options["address"] = address
            else:
                raise SweepError("a Ray sweep needs --address (a local sweep runs on the local pool)")
            try:
                ray.init(**options)
            except Exception as err:
                with contextlib.suppress(Exception):
                    ray.shutdown()
                raise SweepError(f"--address {address}: cannot join the Ray cluster at {address}: "
                                 f"{describe_error(err)}") from None
            self.started_here = True
        with contextlib.suppress(Exception):
            self.cpus = int(ray.cluster_resources().get("CPU", 0))
        self.where = (f"the Ray cluster at {address}" if address else "a local Ray instance") + f": {self.cpus} CPU(s)"
        self.version = f"ray {ray.__version__}"
        self._pending: dict[Any, int] = {}

    def submit(self, index: int, task: RunTask | Task) -> None:
        self._pending[_remote_execute.remote(task)] = index

    def wait(self, timeout: float) -> list[tuple[int, Outcome]]:
        if not self._pending:
            return []
        ready, _ = ray.wait(list(self._pending), num_returns=1, timeout=timeout)
        return [(self._pending.pop(ref), _collect(ref)) for ref in ready]

    def cancel(self, settle: float) -> list[tuple[int, Outcome]]:
        pending, self._pending = self._pending, {}
        for ref in pending:
            with contextlib.suppress(Exception):
                ray.cancel(ref)
        ready: list[Any] = []
        with contextlib.suppress(Exception):
            ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=settle)
        for ref in pending:
            if ref not in ready:  # still running (stuck outside Python code): its worker is killed
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
        return [(index, _collect(ref) if ref in ready else CANCELLED) for ref, index in pending.items()]

    def close(self) -> None:
        if self.started_here:
            self.started_here = False
            with signals_deferred():
                ray.shutdown()


def _collect(ref: Any) -> Outcome:
    """The outcome of a finished task; a task that raised or whose worker died is ``failed``."""
    try:
        value = ray.get(ref)
    except ray.exceptions.TaskCancelledError:
        return CANCELLED
    except ray.exceptions.RayTaskError as err:
        cause = err.cause if isinstance(err.cause, BaseException) else err
        return failed(describe_error(cause))
    except ray.exceptions.RayError as err:  # worker crashed, node died, object lost, ...
        return failed(describe_error(err))
    if not isinstance(value, Outcome):
        return failed(f"TypeError: the task returned {type(value).__name__}, not an Outcome")
    return value
