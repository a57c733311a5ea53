"""Sweeps: every scenario x seed x parameter combination as independent runs, and their statistics.

A sweep is the top layer (like the run modes and the command line): it composes the scenario
loader, the run modes and the run folder, and leaves one folder ``<UTC>-sweep/``:

- ``runs/``: one run folder per run (each the usual ``scenario.toml``, ``log.csv``, ...),
- ``sweep.csv``: one row per run (completed, failed with its error, or cancelled),
- ``sweep.json``: per scenario and parameter group, the mean, standard deviation and bootstrap
  confidence interval of the worst max f_i (and of the plant's sideslip and lift mismatch when the
  runs report them), and the Case 2 / Case 1 ratios,
- ``worst_max_f.png``, ``ratio.png``: the same as figures.

Modules: :mod:`~snake_hil.sweeps.plan` (the ``--set`` syntax and the variants, all validated before
anything starts), :mod:`~snake_hil.sweeps.stats` (pure statistics), :mod:`~snake_hil.sweeps.results`
(rows -> groups, ratios, ``sweep.csv`` / ``sweep.json``), :mod:`~snake_hil.sweeps.figures`, and
:mod:`~snake_hil.sweeps.engine` (the runs as Ray tasks).
"""

from __future__ import annotations


class SweepError(ValueError):
    """A sweep cannot start: bad ``--set``, mode, seeds or cluster address (one line)."""


__all__ = ["SweepError"]
