"""The files of a calibration: the fitted ``[plant]`` section, the numbers, a report and figures.

``OUT/plant.toml``: the determined keys' values, each with its interval, to paste into a scenario's
``[plant]`` (or give as ``--nominal``); ``OUT/calibration.json``: every number; ``OUT/report.md``:
the keys, the windows' prediction errors before and after, the held-out recordings'; and, unless
asked not to, ``OUT/windows.png`` (measured against predicted head paths of three windows, nominal
and fitted) and ``OUT/errors.png`` (each window's error before and after).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.calibration.fitting import CalibrationResult
from snake_hil.calibration.prediction import POSITION_SCALE, WindowPredictor

log = logging.getLogger(__name__)

PLANT_NAME = "plant.toml"
JSON_NAME = "calibration.json"
REPORT_NAME = "report.md"


def _number(value: float) -> str:
    return f"{value:.6g}"


def plant_section(result: CalibrationResult) -> str:
    """The fitted ``[plant]`` keys as TOML, each with its interval and nominal value in a comment."""
    lines = ["# fitted by snake-hil calibrate from " + ", ".join(str(r.folder) for r in result.recordings),
             "[plant]"]
    for key in result.keys:
        if key.key not in result.fitted:
            continue
        interval = f" [{_number(key.interval[0])}, {_number(key.interval[1])}]" if key.interval else ""
        lines.append(f"{key.key} = {_number(result.fitted[key.key])}  # {key.how}{interval}, "
                     f"nominal {_number(key.nominal)}")
    left = [k.key for k in result.keys if k.key not in result.fitted]
    if left:
        lines.append(f"# not determined by the recording (left at nominal): {', '.join(left)}")
    return "\n".join(lines) + "\n"


def as_dict(result: CalibrationResult) -> dict[str, Any]:
    return {
        "recordings": [str(r.folder) for r in result.recordings],
        "keys": [{"key": k.key, "nominal": k.nominal, "value": k.value, "interval": k.interval,
                  "determined": k.determined, "how": k.how, "reason": k.reason} for k in result.keys],
        "fitted": result.fitted,
        "windows": [{"recording": w.recording, "start": w.start, "length": w.length} for w in result.windows],
        "error_before": result.error_before.tolist(),
        "error_after": result.error_after.tolist(),
        "improvement": result.improvement,
        "held_out_error_before": result.held_out_before.tolist(),
        "held_out_error_after": result.held_out_after.tolist(),
        "held_out_improvement": result.held_out_improvement,
        "evaluations": result.evaluations,
        "wall_s": result.wall_s,
        "where": result.where,
    }


def report_text(result: CalibrationResult) -> str:
    """The report as Markdown."""
    lines = ["# Calibration", "", f"Recordings: {', '.join(str(r.folder) for r in result.recordings)}; "
             f"{len(result.windows)} windows of {result.windows[0].length:g} s; {result.evaluations} plants "
             f"evaluated in {result.wall_s:.0f} s on {result.where}.", "",
             "| key | nominal | calibrated | 95 % interval | how | note |", "|---|---|---|---|---|---|"]
    for key in result.keys:
        value = _number(key.value) if key.value is not None else "-"
        interval = f"[{_number(key.interval[0])}, {_number(key.interval[1])}]" if key.interval else "-"
        lines.append(f"| {key.key} | {_number(key.nominal)} | {value} | {interval} | {key.how} | {key.reason} |")
    lines += ["", "Prediction error of each window (RMS of the residuals, scaled: 1 = 1 mm of head position "
              "or 0.01 rad of angle):", "",
              f"- fitted windows: {np.mean(result.error_before):.3f} before, {np.mean(result.error_after):.3f} "
              f"after (x{result.improvement:.2f} lower)"]
    if result.held_out_improvement is not None:
        lines.append(f"- held-out windows: {np.mean(result.held_out_before):.3f} before, "
                     f"{np.mean(result.held_out_after):.3f} after (x{result.held_out_improvement:.2f} lower)")
    lines += ["", "| window | start [s] | before | after |", "|---|---|---|---|"]
    for index, (window, before, after) in enumerate(zip(result.windows, result.error_before, result.error_after,
                                                        strict=True)):
        lines.append(f"| {index} | {window.start:.1f} | {before:.3f} | {after:.3f} |")
    return "\n".join(lines) + "\n"


def write_report(result: CalibrationResult, out: str | Path, plots: bool = True) -> list[Path]:
    """Write the calibration's files into ``out`` (created); their paths."""
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    written = [folder / PLANT_NAME, folder / JSON_NAME, folder / REPORT_NAME]
    written[0].write_text(plant_section(result), encoding="utf-8")
    written[1].write_text(json.dumps(as_dict(result), indent=2) + "\n", encoding="utf-8")
    written[2].write_text(report_text(result), encoding="utf-8")
    if plots:
        written += _figures(result, folder)
    return written


def _figures(result: CalibrationResult, folder: Path) -> list[Path]:
    from snake_hil.plots import ensure_backend

    ensure_backend()
    import matplotlib.pyplot as plt

    fitted = {k: v for k, v in result.fitted.items() if k != "latency_timer"}
    nominal = {k.key: k.nominal for k in result.keys if k.key != "latency_timer"}
    picks = sorted({0, len(result.windows) // 2, len(result.windows) - 1})
    windows = [result.windows[i] for i in picks]
    predictor = WindowPredictor(result.recordings)
    before = predictor.predict(windows, nominal)
    after = predictor.predict(windows, nominal | fitted)
    figure, axes = plt.subplots(1, len(windows), figsize=(4.2 * len(windows), 4.0), squeeze=False)
    for axis, window, (_, predicted_before, measured), (_, predicted_after, _) in zip(
            axes[0], windows, before, after, strict=True):
        axis.plot(measured[:, 0] * 1e3, measured[:, 1] * 1e3, "k.", markersize=2, label="measured")
        axis.plot(predicted_before[:, 0] * 1e3, predicted_before[:, 1] * 1e3, "-", color="tab:red", label="nominal")
        axis.plot(predicted_after[:, 0] * 1e3, predicted_after[:, 1] * 1e3, "-", color="tab:blue", label="calibrated")
        axis.set_title(f"window at {window.start:.1f} s")
        axis.set_xlabel("x_h [mm]")
        axis.set_ylabel("y_h [mm]")
        axis.set_aspect("equal", adjustable="datalim")
        axis.grid(alpha=0.3)
    axes[0][0].legend(loc="best", fontsize=8)
    figure.suptitle("head path: measured against predicted from each window's start")
    figure.tight_layout()
    paths = [folder / "windows.png", folder / "errors.png"]
    figure.savefig(paths[0], dpi=110)
    plt.close(figure)
    figure, axis = plt.subplots(figsize=(7.0, 3.6))
    index = np.arange(len(result.windows))
    axis.bar(index - 0.2, result.error_before, 0.4, color="tab:red", label="nominal")
    axis.bar(index + 0.2, result.error_after, 0.4, color="tab:blue", label="calibrated")
    axis.set_xlabel("window")
    axis.set_ylabel(f"prediction error (1 = {POSITION_SCALE * 1e3:g} mm or 0.01 rad)")
    axis.set_title("each window's prediction error, nominal and calibrated plant")
    axis.legend()
    axis.grid(axis="y", alpha=0.3)
    figure.tight_layout()
    figure.savefig(paths[1], dpi=110)
    plt.close(figure)
    return paths
