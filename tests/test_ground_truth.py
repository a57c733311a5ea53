"""Ground truth against the commanded modes: checked on a run folder whose answers are known."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from snake_hil.ground_truth import ground_truth_summary, slides
from snake_hil.runs import log_columns
from snake_hil.sim.ground_truth import ground_truth_columns

N = 4  # links 2, 3, 4 have wheels
GROUNDED = {1: (2, 3, 4), 2: (2, 4)}  # mode 2 lifts link 3


def write_run(folder: Path, sigma: list[int], touch: list[tuple[int, int, int]], slip: float, forward: float,
              head_v: list[tuple[float, float]]) -> None:
    ticks = len(sigma)
    t = 0.02 * np.arange(ticks)
    columns = log_columns(N)
    log = np.zeros((ticks, len(columns)))
    log[:, columns.index("t")] = t
    log[:, columns.index("x_hd")] = 0.01 * t  # the reference heads along +x at 10 mm/s
    log[:, columns.index("sigma")] = sigma
    folder.mkdir()
    (folder / "log.csv").write_text(",".join(columns) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row)
                                                                       for row in log) + "\n")
    lines = [",".join(ground_truth_columns(N))]
    for k in range(ticks):
        loads = [5.0 if c else 0.0 for c in touch[k]]
        lines.append(",".join(str(v) for v in (t[k], *head_v[k], 123, 0, *loads, slip, slip, slip,
                                                forward, forward, forward, *touch[k],
                                                *[0.0] * (2 * N), *[math.nan] * (2 * N))))
    (folder / "plant.csv").write_text("\n".join(lines) + "\n")


def test_mismatch_slip_and_slides_are_counted_as_defined(tmp_path: Path) -> None:
    sigma = [1] * 50 + [2] * 50
    touch = [(1, 1, 1)] * 40 + [(1, 0, 1)] * 10 + [(1, 1, 1)] * 20 + [(1, 0, 1)] * 30  # 10 + 20 ticks mismatch
    head = [(0.01, 0.0)] * 60 + [(-0.05, 0.0)] * 20 + [(0.01, 0.0)] * 20  # 0.4 s sliding back at 50 mm/s
    write_run(tmp_path / "run", sigma, touch, slip=0.002, forward=0.01, head_v=head)
    keys = ground_truth_summary(tmp_path / "run", N, 0.01, GROUNDED.__getitem__)
    assert keys["lift_mismatch_fraction"] == pytest.approx(30 / 100)
    # slip ratio 0.002 / max(0.01, 0.01) on every grounded, touching wheel
    assert keys["sideslip_mean"] == pytest.approx(0.2)
    assert keys["sideslip_p95"] == pytest.approx(0.2)
    assert keys["head_slip_events"] == 1
    (span,) = keys["head_slip_spans"]
    assert span["start"] == pytest.approx(1.2)
    assert span["end"] == pytest.approx(1.58)
    assert span["peak_speed"] == pytest.approx(0.05)
    assert span["distance"] == pytest.approx(0.05 * 20 * 0.02)


def test_a_wheel_that_barely_rolls_is_measured_against_the_reference_speed(tmp_path: Path) -> None:
    write_run(tmp_path / "run", [1] * 10, [(1, 1, 1)] * 10, slip=0.003, forward=0.0, head_v=[(0.01, 0.0)] * 10)
    keys = ground_truth_summary(tmp_path / "run", N, 0.0075, GROUNDED.__getitem__)
    assert keys["sideslip_mean"] == pytest.approx(0.003 / 0.0075)
    assert keys["lift_mismatch_fraction"] == 0.0
    assert keys["head_slip_events"] == 0


def test_short_slides_are_not_events() -> None:
    t = 0.02 * np.arange(20)
    against = np.zeros(20)
    against[5:9] = 0.1  # 0.06 s: below MIN_SLIDE_S
    assert slides(t, against, 0.01) == []
    against[5:15] = 0.1
    assert len(slides(t, against, 0.01)) == 1


@pytest.mark.slow
def test_a_physics_run_writes_its_ground_truth_and_the_slip_figure(tmp_path: Path) -> None:
    from snake_hil.cli import main
    from tests.paths import SCENARIOS

    assert main(["run", str(SCENARIOS / "paper_n6_case2.toml"), "--mode", "direct", "--duration", "4",
                 "--out", str(tmp_path)]) == 0
    (folder,) = list(tmp_path.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    for key in ("sideslip_mean", "sideslip_p95", "lift_mismatch_fraction", "head_slip_events"):
        assert key in summary
    assert 0 <= summary["lift_mismatch_fraction"] <= 1
    assert summary["ground_truth_rows"] == summary["ticks"] == 200
    png = folder / "slip.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert png.stat().st_size > 20_000


def test_the_commanded_state_and_the_match_are_added_to_every_row(tmp_path: Path) -> None:
    from snake_hil.ground_truth import annotate, read_ground_truth

    sigma = [1] * 3 + [2] * 3
    touch = [(1, 1, 1), (1, 0, 1), (1, 1, 1), (1, 1, 1), (1, 0, 1), (1, 0, 1)]
    write_run(tmp_path / "run", sigma, touch, slip=0.0, forward=0.01, head_v=[(0.01, 0.0)] * 6)
    annotate(tmp_path / "run", N, GROUNDED.__getitem__)
    annotate(tmp_path / "run", N, GROUNDED.__getitem__)  # a second call changes nothing
    columns, rows = read_ground_truth(tmp_path / "run")
    assert columns[-6:] == ["cmd_2", "cmd_3", "cmd_4", "match_2", "match_3", "match_4"]
    np.testing.assert_array_equal(rows[:, columns.index("cmd_3")], [1, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(rows[:, columns.index("match_3")], [1, 0, 1, 0, 1, 1])


def test_obstacle_contacts_count_onsets_after_a_clear_gap(tmp_path: Path) -> None:
    """Link 2 touches for 5 ticks, is clear for 2 ticks (< 0.1 s: the same contact), touches again,
    is clear for 10 ticks (0.2 s) and touches once more: 2 contacts; link 3 never touches."""
    from snake_hil.ground_truth import contact_summary

    n, ticks = N, 40
    columns = ground_truth_columns(n)
    touching = np.zeros(ticks, dtype=bool)
    touching[[*range(5, 10), *range(12, 15), *range(25, 28)]] = True
    rows = np.zeros((ticks, len(columns)))
    rows[:, columns.index("t")] = 0.02 * np.arange(ticks)
    for i in range(1, n + 1):
        rows[:, columns.index(f"obst_x_{i}")] = np.nan
        rows[:, columns.index(f"obst_y_{i}")] = np.nan
    rows[touching, columns.index("obst_force_2")] = 3.0
    rows[touching, columns.index("obst_pen_2")] = 0.001
    rows[27, columns.index("obst_pen_2")] = 0.004
    rows[touching, columns.index("obst_x_2")] = 0.5
    rows[touching, columns.index("obst_y_2")] = -0.1
    tmp_path.joinpath("plant.csv").write_text(
        ",".join(columns) + "\n" + "\n".join(",".join(f"{v:.9g}" for v in row) for row in rows) + "\n")
    summary = contact_summary(tmp_path, n)
    assert summary["body_contacts"] == 2
    assert summary["contact_time_s"] == pytest.approx(11 * 0.02)
    assert summary["max_penetration_m"] == pytest.approx(0.004)
    assert summary["contact_impulse_Ns"] == pytest.approx(11 * 3.0 * 0.02)
    assert summary["contacts_by_link"]["2"]["contacts"] == 2
    assert summary["contacts_by_link"]["3"] == {"contacts": 0, "contact_time_s": 0.0, "max_penetration_m": 0.0,
                                                "contact_impulse_Ns": 0.0}
    assert summary["contact_onsets"] == [{"t": 0.1, "link": 2, "x": 0.5, "y": -0.1},
                                         {"t": 0.5, "link": 2, "x": 0.5, "y": -0.1}]
