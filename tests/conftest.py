"""Session-wide test set-up: a temp dir of each test's own, a short one for Ray, kernels compiled once.

- Every test gets its own ``TMPDIR`` (for this process's :mod:`tempfile` and every child process it
  starts), so no test sees another's -- or another program's -- temporary files.
- Ray puts its Unix sockets under ``RAY_TMPDIR``: one short directory of this session's own (a
  socket path is limited to 107 bytes, more than a pytest temp path leaves).
- The interpreter lock changes hands every 0.5 ms (:func:`quick_interpreter_lock_handoff`).
- numba's kernels are compiled (or loaded from their on-disk cache) once, before the first test,
  rather than inside whichever test comes first.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

#: the machine's temp dir, before any test's own replaced it
SYSTEM_TEMP = tempfile.gettempdir()


@pytest.fixture(autouse=True)
def own_temp_dir(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temp dir of this test's own, as ``TMPDIR`` and :data:`tempfile.tempdir`."""
    own = tmp_path_factory.mktemp("tmp", numbered=True)
    monkeypatch.setenv("TMPDIR", str(own))
    monkeypatch.setattr(tempfile, "tempdir", str(own))
    return own


@pytest.fixture(scope="session", autouse=True)
def short_ray_temp_dir() -> Iterator[Path]:
    """``RAY_TMPDIR``: a short directory of this session's own, removed at the end."""
    path = Path(tempfile.mkdtemp(prefix="ray", dir=SYSTEM_TEMP))
    kept = os.environ.get("RAY_TMPDIR")
    os.environ["RAY_TMPDIR"] = str(path)
    try:
        yield path
    finally:
        if kept is None:
            os.environ.pop("RAY_TMPDIR", None)
        else:
            os.environ["RAY_TMPDIR"] = kept
        shutil.rmtree(path, ignore_errors=True)


@pytest.fixture(scope="session", autouse=True)
def quick_interpreter_lock_handoff() -> Iterator[None]:
    """The interpreter lock handed over every 0.5 ms, not 5 ms: the SDK's ``PortHandler`` polls its
    port holding the lock, and an emulated chain served by a thread of the same test process waited
    for it -- on a loaded machine past the SDK's packet timeout (-3001). Separate processes, as in
    a real HIL run, do not share it."""
    kept = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    yield
    sys.setswitchinterval(kept)


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels() -> None:
    """numba's kernels, compiled or loaded from the cache once for the session."""
    warm_kernels()


def warm_kernels() -> None:
    """numba's kernels compiled into their on-disk cache, or loaded from it. ``make test`` runs it
    once before the workers start: on a fresh clone each worker, and every process a test starts
    before the cache exists, would compile them again (18 s of a core each)."""
    from snake_hil.control.mode_selection import compile_selection_kernel
    from snake_hil.model.geometry import ChainGeometry
    from snake_hil.model.kernels import TickKernels

    compile_selection_kernel()
    TickKernels(ChainGeometry(6)).warm_up()


@pytest.fixture(autouse=True)
def signal_handlers_kept(request: pytest.FixtureRequest) -> Iterator[None]:
    """SIGINT and SIGTERM as they were before each test (a CLI called in-process installs its own):
    a test that leaves SIGINT ignored fails here, naming itself -- every process the worker starts
    after it would inherit the ignored SIGINT and never hear a Ctrl-C."""
    import signal

    kept = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    left = signal.getsignal(signal.SIGINT)
    for sig, handler in kept.items():
        signal.signal(sig, handler)
    if left == signal.SIG_IGN and kept[signal.SIGINT] != signal.SIG_IGN:
        pytest.fail(f"{request.node.nodeid} left SIGINT ignored", pytrace=False)


@pytest.fixture(scope="session", autouse=True)
def ctrl_c_heard() -> None:
    """SIGINT raises KeyboardInterrupt here and in every process a test starts, as at a terminal --
    also when pytest itself was started with SIGINT ignored (``cmd &`` in a script, ``nohup``),
    which every child would inherit: the tests of Ctrl-C would then test nothing."""
    import signal

    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
