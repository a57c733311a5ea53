"""The servo-model registry as a test found it: a lab's models a test loads (a wiring's ``models``
folder) join the process's ``MODELS``, and are taken out again after it."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from snake_hil.wire.dynamixel.control_table import MODEL_FILES, MODELS


@contextlib.contextmanager
def models_kept() -> Iterator[None]:
    """``MODELS`` and ``MODEL_FILES`` put back as they were on leaving."""
    kept = dict(MODELS), dict(MODEL_FILES)
    try:
        yield
    finally:
        MODELS.clear()
        MODELS.update(kept[0])
        MODEL_FILES.clear()
        MODEL_FILES.update(kept[1])
