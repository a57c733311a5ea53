"""A sweep's figures (matplotlib, Agg back end): the worst max f_i per group and the Case 2 / Case 1 ratios.

- ``worst_max_f.png``: one box per group (scenario and swept values) of its completed runs' worst
  max f_i, every seed a dot, the mean and its bootstrap CI as a bar beside the box.
- ``ratio.png``: the Case 2 / Case 1 ratio of the mean worst max f_i with its bootstrap CI, per n
  (and swept values), with a line at 1 (below 1: switching tracks better).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from snake_hil.plots import ensure_backend
from snake_hil.sweeps.results import Group, RatioRow

WORST_NAME, RATIO_NAME = "worst_max_f.png", "ratio.png"
_DPI = 150


#: characters per line of a group's tick label in the box plot and in the ratio plot
_GROUP_WIDTH = 22
_RATIO_WIDTH = 26


def _tick_inches(characters: int) -> float:
    """Room a tick label of ``characters`` per line takes at 8 pt (about 0.065 in a character), with a gap."""
    return 0.065 * characters + 0.25


def _pieces(word: str, width: int) -> list[str]:
    """A word longer than ``width`` cut after its separators (``_ . = ,``), or hard where it has none."""
    pieces = [""]
    for char in word:
        if len(pieces[-1]) >= width:
            pieces.append("")
        pieces[-1] += char
        if char in "_.=," and len(pieces[-1]) >= width // 2:
            pieces.append("")
    return [piece for piece in pieces if piece]


def _wrapped(label: str, width: int = 22) -> str:
    """A group label over lines of at most ``width`` characters (words kept whole when they fit,
    long ones such as ``controller.physical_conditions=[...]`` cut after a separator)."""
    lines: list[str] = []
    for word in label.split():
        for index, piece in enumerate(_pieces(word, width) if len(word) > width else [word]):
            glue = " " if index == 0 else ""  # the pieces of one word join without a space
            if lines and len(lines[-1]) + len(glue) + len(piece) <= width:
                lines[-1] += glue + piece
            else:
                lines.append(piece)
    return "\n".join(lines)


def plot_worst_max_f(path: Path, found: Sequence[Group], title: str = "") -> Path | None:
    """Box plot of the worst max f_i of every group, the seeds as dots (None: no completed run)."""
    shown = [g for g in found if g.values("worst_max_f")]
    if not shown:
        return None
    ensure_backend()
    import matplotlib.pyplot as plt

    width = max(6.0, _tick_inches(_GROUP_WIDTH) * len(shown) + 1.5)
    fig, ax = plt.subplots(figsize=(width, 4.8))
    data = [np.asarray(g.values("worst_max_f")) * 1e3 for g in shown]
    positions = np.arange(1, len(shown) + 1)
    ax.boxplot(data, positions=positions, widths=0.5, showfliers=False)
    jitter = np.random.default_rng(0)  # fixed: the figure is reproducible
    for x, values in zip(positions, data, strict=True):
        ax.scatter(x + jitter.uniform(-0.12, 0.12, len(values)), values, s=14, alpha=0.7, color="tab:blue",
                   zorder=3)
    for x, group in zip(positions, shown, strict=True):
        described = group.statistics["worst_max_f"]
        if described.mean is None:
            continue
        ax.plot([x + 0.32], [described.mean * 1e3], marker="D", color="tab:red", zorder=4)
        if described.ci is not None:
            ax.vlines(x + 0.32, described.ci[0] * 1e3, described.ci[1] * 1e3, color="tab:red", lw=2, zorder=4)
    ax.set_xticks(positions, [_wrapped(g.variant.label, _GROUP_WIDTH) for g in shown], fontsize=8)
    ax.set_ylabel("worst max f_i [mm]")
    ax.set_title(title or "worst max f_i per run (dots: seeds; red: mean and 95 % bootstrap CI)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def plot_ratios(path: Path, pairs: Sequence[RatioRow], title: str = "") -> Path | None:
    """The Case 2 / Case 1 ratio of the mean worst max f_i with its CI, a line at 1 (None: no ratio)."""
    shown = [r for r in pairs if r.ratio.value is not None]
    if not shown:
        return None
    ensure_backend()
    import matplotlib.pyplot as plt

    width = max(6.0, _tick_inches(_RATIO_WIDTH) * len(shown) + 1.5)
    fig, ax = plt.subplots(figsize=(width, 4.5))
    positions = np.arange(len(shown))
    values = np.array([r.ratio.value for r in shown], dtype=float)
    low = np.array([r.ratio.ci[0] if r.ratio.ci else v for r, v in zip(shown, values, strict=True)])
    high = np.array([r.ratio.ci[1] if r.ratio.ci else v for r, v in zip(shown, values, strict=True)])
    ax.errorbar(positions, values, yerr=[values - low, high - values], fmt="o", capsize=6, color="tab:blue",
                label="ratio of means, 95 % bootstrap CI")
    ax.axhline(1.0, color="0.3", lw=1, ls="--", label="1 (no difference)")
    labels = [_wrapped(f"{r.label} ({r.case2.variant.name} / {r.case1.variant.name})", _RATIO_WIDTH) for r in shown]
    ax.set_xticks(positions, labels, fontsize=8)
    ax.set_xlim(-0.6, len(shown) - 0.4)
    ax.set_ylabel("mean worst max f_i: Case 2 / Case 1")
    ax.set_title(title or "Case 2 (switching) / Case 1 (fixed mode 1)", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def plot_sweep(folder: Path, found: Sequence[Group], pairs: Sequence[RatioRow]) -> list[Path]:
    """Both figures into the sweep folder; the paths written (a figure with nothing to show is skipped)."""
    written = [plot_worst_max_f(folder / WORST_NAME, found), plot_ratios(folder / RATIO_NAME, pairs)]
    return [p for p in written if p is not None]


__all__ = ["RATIO_NAME", "WORST_NAME", "plot_ratios", "plot_sweep", "plot_worst_max_f"]
