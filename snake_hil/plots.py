"""Figures of a run folder, in the manner of the paper's Figs. 8-11 and 14-20.

Everything is drawn from ``log.csv`` (and the resolved scenario for the reference path), so
``snake-hil plot RUN_DIR`` redraws any run, including one that was interrupted. Needs the
``figures`` extra (matplotlib); the Agg backend is used, no display is required.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.model.geometry import ChainGeometry, FloatArray, tracked_points
from snake_hil.runs import GROUND_TRUTH_NAME, read_events, read_log
from snake_hil.scenario.obstacles import Solid

FIGURE_NAMES = ("paths.png", "f.png", "joint_angles.png", "w_sigma.png", "error.png", "d_k.png")
#: drawn too when the run has the plant's ground truth
GROUND_TRUTH_FIGURES = ("slip.png",)


def _columns(columns: list[str], data: FloatArray, prefix: str, count: int) -> FloatArray:
    index = [columns.index(f"{prefix}{i}") for i in range(1, count + 1)]
    return data[:, index]


def fault_spans(events: list[dict[str, Any]], t_end: float) -> list[tuple[float, float, str]]:
    """(start, end, fault) of every detected fault, from ``fault_detected`` to ``fault_recovered``
    (or the end of the run)."""
    open_since: dict[str, float] = {}
    spans: list[tuple[float, float, str]] = []
    for event in events:
        if event.get("event") == "fault_detected":
            open_since.setdefault(event["fault"], event["t"])
        elif event.get("event") == "fault_recovered" and event["fault"] in open_since:
            spans.append((open_since.pop(event["fault"]), event["t"], event["fault"]))
    spans += [(since, t_end, fault) for fault, since in open_since.items()]
    return sorted(spans)


class FiguresUnavailableError(RuntimeError):
    """matplotlib cannot draw here (not installed, or its back end fails)."""


def ensure_backend() -> None:
    """Load matplotlib's Agg back end now (a run checks this before the robot moves)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot
    except Exception as err:
        raise FiguresUnavailableError(f"cannot draw figures ({type(err).__name__}: {err}); install the 'figures' "
                                 "extra or pass --no-plots") from None


def obstacle_contact_points(run_dir: Path, n: int) -> tuple[FloatArray, FloatArray] | None:
    """Where and when each link touched an obstacle, from plant.csv: (t (T,), points (T, n, 2) with
    NaN where a link touches nothing), or None when the run recorded no contact columns."""
    from snake_hil.ground_truth import read_ground_truth

    if not (run_dir / GROUND_TRUTH_NAME).exists():
        return None
    columns, truth = read_ground_truth(run_dir)
    if f"obst_x_{n}" not in columns or len(truth) == 0:
        return None
    x = truth[:, [columns.index(f"obst_x_{i}") for i in range(1, n + 1)]]
    y = truth[:, [columns.index(f"obst_y_{i}") for i in range(1, n + 1)]]
    return truth[:, columns.index("t")], np.stack([x, y], axis=-1)


def plot_run(
    run_dir: str | Path, geom: ChainGeometry, reference_curve: FloatArray | None = None, title: str = "",
    obstacles: Sequence[Solid] = (),
) -> list[Path]:
    """Write the run's PNG figures and return their paths.

    ``reference_curve`` (points, 2) is the desired path drawn under the joint paths; without it
    the desired head trajectory and the desired body at the start are drawn instead.
    ``obstacles``: drawn on the path figure, with every contact a link made with them marked
    (there and on the f_i figure) from the plant's ground truth.
    """
    ensure_backend()
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    columns, data = read_log(run_dir)
    if len(data) == 0:
        raise ValueError(f"{run_dir / 'log.csv'} has no rows to plot")
    n = geom.n
    t = data[:, columns.index("t")]
    w = data[:, [columns.index(c) for c in ("x_h", "y_h", "theta_h")]]
    w_d = data[:, [columns.index(c) for c in ("x_hd", "y_hd", "theta_hd")]]
    phi = _columns(columns, data, "phi_", n - 1)
    phi_d = _columns(columns, data, "phi_d_", n - 1)
    f = _columns(columns, data, "f_", n)
    sigma = data[:, columns.index("sigma")]
    d = data[:, columns.index("d")]
    k = data[:, columns.index("k")]
    label = title or run_dir.name
    events = read_events(run_dir)
    spans = fault_spans(events, float(t[-1]))
    stop = next((e["t"] for e in events if e.get("event") == "safe_stop"), None)

    def mark_faults(ax: Any) -> None:
        """Shade the detected faults and mark a safe stop (time axes only)."""
        visible = 0.003 * float(t[-1] - t[0])  # a one-tick fault still shows on a long run
        for start, end, _fault in spans:
            ax.axvspan(start, max(end, start + visible), color="tab:red", alpha=0.15, lw=0)
        if stop is not None:
            ax.axvline(stop, color="tab:red", lw=1.2, ls="--")
    cmap = plt.get_cmap("viridis")
    colours = [cmap(i / max(n - 1, 1)) for i in range(n)]
    written: list[Path] = []

    def save(fig: object, name: str) -> None:
        path = run_dir / name
        try:
            fig.savefig(path, dpi=110)  # type: ignore[attr-defined]
        except OSError:  # a full disk: no half-written figure is left
            path.unlink(missing_ok=True)
            raise
        finally:
            plt.close(fig)  # type: ignore[arg-type]
        written.append(path)

    # Fig. 8 / 14: paths of the tracked points over the reference
    points = tracked_points(geom, np.concatenate([w, phi], axis=1))
    points_d = tracked_points(geom, np.concatenate([w_d, phi_d], axis=1))
    extent = np.concatenate([points.reshape(-1, 2), points_d.reshape(-1, 2)])
    span = np.ptp(extent, axis=0) + 0.05
    width = 11.0
    fig, ax = plt.subplots(figsize=(width, float(np.clip(width * span[1] / span[0], 3.0, 9.0)) + 1.2))
    trace = reference_curve if reference_curve is not None else np.concatenate([points_d[0, ::-1], points_d[:, 0]])
    if reference_curve is not None and np.min(np.linalg.norm(reference_curve - w_d[-1, :2], axis=1)) > 0.01:
        trace = np.concatenate([reference_curve, w_d[:, :2]])  # a live path known here only in part: the log's
    ax.plot(trace[:, 0], trace[:, 1], "k--", lw=1.2, label="reference")
    contacts = obstacle_contact_points(run_dir, n) if obstacles else None
    for number, solid in enumerate(obstacles):
        outline = solid.outline()
        ax.fill(outline[:, 0], outline[:, 1], color="0.55", lw=0, label="obstacles" if number == 0 else None)
    for i in range(n):
        ax.plot(points[:, i, 0], points[:, i, 1], color=colours[i], lw=1.0,
                label="head" if i == 0 else f"joint {i}")
    for row, style in ((0, ":"), (-1, "-")):
        body = points[row]
        ax.plot(body[:, 0], body[:, 1], style, color="tab:red", lw=2, marker="o", ms=3,
                label="body at start" if row == 0 else "body at end")
    touched = 0
    if contacts is not None:
        for i in range(n):
            where = contacts[1][:, i]
            where = where[np.isfinite(where[:, 0])]
            touched += len(where)
            if len(where):
                ax.scatter(where[:, 0], where[:, 1], s=14, marker="x", color=colours[i], lw=1.0, zorder=5,
                           label=f"contact, link {i + 1}")
    if obstacles:  # the view stays on the robot: obstacles far away do not shrink it
        ax.set_xlim(extent[:, 0].min() - 0.1, extent[:, 0].max() + 0.1)
        ax.set_ylim(extent[:, 1].min() - 0.1, extent[:, 1].max() + 0.1)
        ax.set_aspect("equal", adjustable="box")
    else:
        ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    contact_note = f"; x: obstacle contacts ({touched} link-ticks)" if obstacles else ""
    ax.set_title(f"Paths of the tracked points - {label}{contact_note}", fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save(fig, "paths.png")

    # Fig. 9 / 16: f_i over time
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(n):
        ax.plot(t, f[:, i], color=colours[i], lw=1.0, label=f"f_{i + 1}")
    if contacts is not None:  # the ticks on which link i touched an obstacle, on its f_i curve
        nearest = np.clip(np.searchsorted(t, contacts[0]), 0, len(t) - 1)
        for i in range(n):
            hit = np.isfinite(contacts[1][:, i, 0])
            if hit.any():
                ax.scatter(t[nearest[hit]], f[nearest[hit], i], s=8, marker="x", color=colours[i], lw=0.8, zorder=5)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("f_i [m]")
    mark_faults(ax)
    faults_note = f"; {len(spans)} faults shaded" if spans else ""
    faults_note += "; dashed: safe stop" if stop is not None else ""
    faults_note += "; x: touching an obstacle" if obstacles else ""
    ax.set_title(f"Positional error of the tracked points - {label}{faults_note}", fontsize=10)
    ax.legend(fontsize=7, ncol=n)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save(fig, "f.png")

    # Fig. 10 / 17: joint angles against the reference
    fig, axes = plt.subplots(n - 1, 1, figsize=(8, 1.6 * (n - 1) + 0.6), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        ax.plot(t, phi[:, i], color=colours[i + 1], lw=1.1, label=f"phi_{i + 1}")
        ax.plot(t, phi_d[:, i], "k--", lw=0.9, label="reference")
        ax.set_ylabel(f"phi_{i + 1} [rad]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(f"Joint angles - {label}")
    fig.tight_layout()
    save(fig, "joint_angles.png")

    # Fig. 18: w and sigma
    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    for i, name in enumerate(("x_h [m]", "y_h [m]", "theta_h [rad]")):
        axes[i].plot(t, w[:, i], lw=1.1, label="measured")
        axes[i].plot(t, w_d[:, i], "k--", lw=0.9, label="reference")
        axes[i].set_ylabel(name)
        axes[i].grid(alpha=0.3)
        axes[i].legend(fontsize=7, loc="upper right")
    axes[3].step(t, sigma, where="post", lw=1.1, color="tab:purple")
    axes[3].set_ylabel("sigma")
    axes[3].set_xlabel("t [s]")
    axes[3].grid(alpha=0.3)
    for ax in axes:
        mark_faults(ax)
    switches = int(np.count_nonzero(np.diff(sigma)))  # as in the summary: changes during the run
    axes[3].set_title(f"{switches} mode switches", fontsize=8)
    fig.suptitle(f"Head pose and mode - {label}")
    fig.tight_layout()
    save(fig, "w_sigma.png")

    # Fig. 19: e = w - w_d
    e = w - w_d
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for i, name in enumerate(("e_x [m]", "e_y [m]", "e_theta [rad]")):
        axes[i].plot(t, e[:, i], lw=1.0)
        mark_faults(axes[i])
        axes[i].set_ylabel(name)
        axes[i].grid(alpha=0.3)
    axes[2].set_xlabel("t [s]")
    fig.suptitle(f"Head error e = w - w_d - {label}")
    fig.tight_layout()
    save(fig, "error.png")

    # Fig. 20: d and k
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(t, d, lw=1.0)
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set_ylabel("d [m]")
    axes[0].set_title(f"min d = {np.min(d):.4f} m", fontsize=8)
    axes[0].grid(alpha=0.3)
    axes[1].plot(t, k, lw=1.0)
    axes[1].set_yscale("log")
    axes[1].set_ylabel("k = det(A^T A)")
    axes[1].set_xlabel("t [s]")
    axes[1].set_title(f"min k = {np.min(k):.3g}", fontsize=8)
    axes[1].grid(alpha=0.3, which="both")
    fig.suptitle(f"Stability margin and singularity measure - {label}")
    fig.tight_layout()
    save(fig, "d_k.png")

    if (run_dir / GROUND_TRUTH_NAME).exists():
        fig = slip_figure(run_dir, geom, t, sigma.astype(int), w_d, label, mark_faults)
        if fig is not None:
            save(fig, "slip.png")
    return written


#: the four cells of the contact timeline: what the mode commands x what the plant did
CONTACT_STATES = ("grounded, carries load", "grounded, carries no load", "lifted, off the floor",
                  "lifted, touches the floor")


def contact_states(commanded: Any, touch: Any, loaded: Any) -> Any:
    """0..3 per tick and link, in the order of :data:`CONTACT_STATES`."""
    return np.where(commanded, np.where(loaded, 0, 1), np.where(touch, 3, 2))


def slip_figure(run_dir: Path, geom: ChainGeometry, t: FloatArray, sigma: Any, w_d: FloatArray, label: str,
                mark_faults: Any) -> Any:
    """Per link: the contact timeline against the commanded mode, and the wheels' sideways slip;
    and the head's speed against the reference direction, with its slides shaded."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from snake_hil.ground_truth import read_ground_truth, slides
    from snake_hil.model.modes import ModeSet

    truth_columns, truth = read_ground_truth(run_dir)
    if len(truth) == 0:
        return None
    col = {name: i for i, name in enumerate(truth_columns)}
    nearest = np.clip(np.searchsorted(truth[:, col["t"]], t), 0, len(truth) - 1)
    rows = truth[nearest]
    n = geom.n
    links = list(range(2, n + 1))
    modes = ModeSet.for_robot(n)
    commanded = np.array([[i in modes.by_number(int(s)).grounded for i in links] for s in sigma])
    touch = rows[:, [col[f"touch_{i}"] for i in links]] > 0.5  # a wheel above the grounded-force threshold
    states = contact_states(commanded, touch, touch)
    slip = rows[:, [col[f"slip_{i}"] for i in links]]
    direction = np.gradient(w_d[:, :2], t, axis=0) if len(t) > 1 else np.zeros((len(t), 2))
    norm = np.linalg.norm(direction, axis=1, keepdims=True)
    direction = np.divide(direction, norm, out=np.zeros_like(direction), where=norm > 0)
    against = -np.einsum("ij,ij->i", rows[:, [col["head_vx"], col["head_vy"]]], direction)
    speed = float(np.median(norm)) if len(norm) else 0.0

    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True, gridspec_kw={"height_ratios": [2.2, 1.6, 1.0]})
    colours = ListedColormap(["#4caf50", "#e53935", "#e0e0e0", "#fb8c00"])
    axes[0].imshow(states.T, aspect="auto", interpolation="nearest", cmap=colours, vmin=-0.5, vmax=3.5,
                   extent=(float(t[0]), float(t[-1]), links[-1] + 0.5, links[0] - 0.5))
    axes[0].set_yticks(links)
    axes[0].set_ylabel("link")
    mismatch = float(np.isin(states, (1, 3)).any(axis=1).mean())
    axes[0].set_title(f"contact against the commanded mode: not met on {100 * mismatch:.1f} % of ticks", fontsize=9)
    from matplotlib.patches import Rectangle

    handles = [Rectangle((0, 0), 1, 1, color=colours(k)) for k in range(4)]
    axes[0].legend(handles, CONTACT_STATES, fontsize=7, ncol=4, loc="upper center", bbox_to_anchor=(0.5, -0.02),
                   frameon=False)
    cmap = plt.get_cmap("viridis")
    for k, link in enumerate(links):
        axes[1].plot(t, 1e3 * np.where(commanded[:, k], slip[:, k], np.nan), lw=0.8,
                     color=cmap(k / max(len(links) - 1, 1)), label=f"link {link}")
    axes[1].set_ylabel("sideways wheel\nspeed [mm/s]")
    axes[1].set_title("wheels of the links the mode grounds", fontsize=9)
    axes[1].legend(fontsize=7, ncol=min(len(links), 8), loc="upper right")
    axes[1].grid(alpha=0.3)
    axes[2].plot(t, 1e3 * against, lw=0.9, color="tab:purple")
    axes[2].axhline(1e3 * speed, color="k", lw=0.8, ls="--")
    for span in slides(t, against, speed):
        axes[2].axvspan(span["start"], span["end"], color="tab:red", alpha=0.2, lw=0)
    axes[2].set_ylabel("head against the\nreference [mm/s]")
    axes[2].set_xlabel("t [s]")
    axes[2].grid(alpha=0.3)
    for ax in axes[1:]:
        mark_faults(ax)
    fig.suptitle(f"Ground truth: contacts, wheel slip and head slides - {label}")
    fig.tight_layout()
    return fig
