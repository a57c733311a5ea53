"""The online reference against the offline table, and the live path's rules for its targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from snake_hil.reference.online import (
    ConstantSpeed,
    GrowingPath,
    IncrementalPlacement,
    LiveLimits,
    LivePath,
    OnlineReference,
    TimedPoints,
)
from snake_hil.reference.paths import SerpenoidParams, path_from_points, serpenoid_path, serpenoid_range
from snake_hil.reference.placement import place_on_path, reference_table

L = 0.176
SPEED = 0.0075


def serpenoid(n: int, travel: float = 1.0):
    return serpenoid_path(SerpenoidParams(), *serpenoid_range(n, L, travel))


@pytest.mark.parametrize("n", [6, 16])
def test_online_reference_gives_the_offline_table_on_the_same_path(n: int) -> None:
    path = serpenoid(n)
    t_end = 42.0
    table = reference_table(path, n, L, 0.0, SPEED, t_end, 0.02)
    online = OnlineReference(GrowingPath.from_path(path), ConstantSpeed(0.0, SPEED), n, L, t_end)
    worst = 0.0
    for t in np.arange(0, 2001) * 0.02:
        a, b = online.sample(float(t)), table.sample(float(t))
        worst = max(worst, float(np.abs(a.phi_d - b.phi_d).max()), float(np.abs(a.w_d - b.w_d).max()),
                    float(np.abs(a.phi_d_dot - b.phi_d_dot).max()), float(np.abs(a.points_d - b.points_d).max()))
    assert worst < 1e-9
    assert online.fallbacks == 0  # every tick's chords came from the warm-started Newton steps
    # the mode selection's horizon: many times at once
    times = 20.0 + np.linspace(0.0, 2.0, 21)
    ahead, offline = online.sample(times), table.sample(times)
    assert ahead.phi_d.shape == offline.phi_d.shape == (21, n - 1)
    assert np.abs(ahead.phi_d - offline.phi_d).max() < 1e-9
    assert np.abs(ahead.w_d - offline.w_d).max() < 1e-9


def test_growing_path_evaluates_like_the_path_it_was_given_and_grows_past_its_capacity() -> None:
    path = path_from_points(np.array([[0.0, 0.0], [0.3, 0.1], [0.6, -0.1], [0.9, 0.05], [1.2, 0.0]]))
    grown = GrowingPath(path.s_nodes[:2], path.points[:2], path.tangents[:2])
    for k in range(2, len(path.s_nodes)):  # far beyond the first capacity of 64 nodes
        grown.append(float(path.s_nodes[k]), path.points[k], path.tangents[k])
    s = np.linspace(path.s_min, path.s_max, 777)
    assert np.abs(grown.position(s) - path.position(s)).max() < 1e-12
    x, y, dx, dy = grown.point_and_derivative(float(s[300]))
    position, derivative = path.position_and_derivative(s[300:301])
    assert np.allclose([x, y, dx, dy], [*position[0], *derivative[0]], atol=1e-12)
    with pytest.raises(ValueError, match="outside the path"):
        grown.point_and_derivative(path.s_max + 0.01)
    with pytest.raises(ValueError, match="increase"):
        grown.append(path.s_max, np.zeros(2), np.array([1.0, 0.0]))


def test_incremental_placement_falls_back_and_still_finds_the_offline_solution() -> None:
    path = serpenoid(6)
    grown = GrowingPath.from_path(path)
    placement = IncrementalPlacement(6, L)
    placement.place(grown, 0.0)
    # a head that jumps half a metre: the warm start is far off
    arcs = placement.place(grown, 0.5)
    expected = place_on_path(path, np.array([0.5]), 6, L)[0]
    assert np.abs(np.array(arcs) - expected).max() < 1e-10
    chords = np.linalg.norm(np.diff(path.position(np.array(arcs)), axis=0), axis=1)
    assert np.allclose(chords, L, atol=1e-10)


def test_prediction_continues_the_known_path_straight_beyond_its_end() -> None:
    n = 6
    path = serpenoid(n, travel=0.05)
    end = path.s_max
    grown = GrowingPath.from_path(path)
    online = OnlineReference(grown, ConstantSpeed(end - 0.01, 0.02), n, L, 10.0)
    sample = online.sample(np.array([0.0, 1.0, 2.0]))  # the head leaves the known path after 0.5 s
    tangent = path.tangent(np.array([end]))[0]
    expected = path.position(np.array([end]))[0] + (0.04 - 0.01) * tangent
    assert np.allclose(sample.w_d[2, :2], expected, atol=1e-9)
    # the body behind it still at chord L, joint 1 on the known path's end or its continuation
    chords = np.linalg.norm(np.diff(sample.points_d[2], axis=0), axis=1)
    assert np.allclose(chords, L, atol=1e-9)


def start_path() -> GrowingPath:
    params = SerpenoidParams()
    return GrowingPath.from_path(serpenoid_path(params, serpenoid_range(6, L, 0.0)[0], 5e-4), s_to=0.0)


def test_live_path_refuses_what_it_cannot_use_and_says_why() -> None:
    live = LivePath(start_path(), LiveLimits(spacing=0.01, max_speed=0.1, delay=1.0))
    end = live.path.points[-1]
    heading = live.start_heading
    step = np.array([math.cos(heading), math.sin(heading)])
    first = end + 0.02 * step
    assert live.add(0.0, 1.0, *first) is None
    assert live.add(0.0, 0.5, *(first + 0.02 * step)).reason == "out_of_order"  # type: ignore[union-attr]
    assert live.add(3.0, 2.0, *(first + 0.02 * step)).reason == "late"  # type: ignore[union-attr]
    jump = live.add(0.0, 2.0, *(first + 0.5 * step))  # 0.5 m in 1 s at most 0.1 m/s
    assert jump is not None
    assert jump.reason == "jump"
    assert "live_max_speed" in jump.detail
    assert live.add(0.0, float("nan"), 0.0, 0.0).reason == "not_finite"  # type: ignore[union-attr]
    nodes = len(live.path)
    assert live.add(0.0, 2.0, *(first + 0.005 * step)) is None  # closer than the spacing: merged
    assert len(live.path) == nodes
    assert live.accepted == 2
    assert live.rejected == 4
    # an unstamped target: there live_delay after it arrived
    assert live.add(1.5, None, *(first + 0.03 * step)) is None
    assert live.schedule.times[-1] == pytest.approx(2.5)


def test_a_waiting_head_sets_off_from_where_it_waits() -> None:
    live = LivePath(start_path())
    end = live.path.points[-1].copy()
    heading = live.start_heading
    step = np.array([math.cos(heading), math.sin(heading)])
    live.add(0.0, 1.0, *(end + 0.02 * step))
    assert live.schedule.at(5.0) == (pytest.approx(0.02, rel=1e-6), 0.0)  # waiting at the last target
    live.add(5.0, 7.0, *(end + 0.04 * step))  # arrives while it waits
    s, rate = live.schedule.at(5.0)
    assert s == pytest.approx(0.02, rel=1e-6)  # no jump at the moment it sets off
    assert rate == pytest.approx(0.01, rel=1e-6)


def test_timed_points_predict_at_the_last_speed_unless_waiting() -> None:
    schedule = TimedPoints(0.0, 0.0)
    schedule.add(1.0, 0.01)
    schedule.add(2.0, 0.03)
    s, rate = schedule.predicted(np.array([1.5, 3.0]))
    assert np.allclose(s, [0.02, 0.05])
    assert np.allclose(rate, [0.02, 0.02])
    s, rate = schedule.predicted(np.array([2.5, 3.0]))  # the head is already waiting at 2.5 s
    assert np.allclose(s, [0.03, 0.03])
    assert np.allclose(rate, 0.0)
    with pytest.raises(ValueError, match="knots must increase"):
        schedule.add(1.5, 0.04)


def test_heading_stays_continuous_round_a_full_circle() -> None:
    """Targets round a circle: theta_hd grows through pi without a 2 pi jump (the table unwraps too)."""
    n = 6
    live = LivePath(start_path(), LiveLimits(spacing=0.01, max_speed=0.5, delay=0.0))
    end = live.path.points[-1]
    heading = live.start_heading
    radius = 0.4
    centre = end + radius * np.array([-math.sin(heading), math.cos(heading)])
    for k in range(1, 300):
        angle = heading - math.pi / 2 + k * 0.025
        point = centre + radius * np.array([math.cos(angle), math.sin(angle)])
        assert live.add(0.0, 0.1 * k, *point) is None
    online = OnlineReference(live.path, live.schedule, n, L, 40.0)
    theta = np.array([online.sample(float(t)).w_d[2] for t in np.arange(1, 1500) * 0.02])
    assert np.abs(np.diff(theta)).max() < 0.05
    assert theta[-1] - theta[0] > 2 * math.pi * 0.8  # it went (most of the way) round


def unit(heading: float) -> np.ndarray:
    return np.array([math.cos(heading), math.sin(heading)])


def test_live_path_refuses_late_far_ahead_out_of_range_and_hairpin_targets() -> None:
    live = LivePath(start_path(), LiveLimits(spacing=0.01, max_speed=0.1, delay=1.0, max_lead=60.0))
    end, step = live.path.points[-1].copy(), unit(live.start_heading)
    assert live.add(5.0, 5.0, *(end + 0.02 * step)).reason == "late"  # type: ignore[union-attr]  # t == now
    assert live.add(0.0, 61.0, *(end + 0.02 * step)).reason == "too_far_ahead"  # type: ignore[union-attr]
    assert live.add(0.0, 1.0, 2000.0, 0.0).reason == "out_of_range"  # type: ignore[union-attr]
    a = end + 0.02 * step
    assert live.add(0.0, 1.0, *a) is None
    b = a + 0.02 * step
    assert live.add(0.0, 2.0, *b) is None
    back = live.add(0.0, 3.0, *a)  # straight back onto the node before: a hairpin
    assert back is not None
    assert back.reason == "too_sharp"
    assert np.all(np.isfinite(live.path.tangents))
    OnlineReference(live.path, live.schedule, 6, L, 10.0).sample(1.5)  # still a path the body can be placed on


def test_a_waiting_head_cannot_be_sent_off_faster_than_the_limit() -> None:
    live = LivePath(start_path(), LiveLimits(spacing=0.01, max_speed=0.1, delay=1.0))
    end, step = live.path.points[-1].copy(), unit(live.start_heading)
    assert live.add(0.0, 1.0, *(end + 0.02 * step)) is None  # the head waits there from 1 s
    far = live.add(100.0, 100.1, *(end + 10.0 * step))  # 10 m in the 0.1 s it has from now
    assert far is not None
    assert far.reason == "jump"
    assert live.add(100.0, 101.0, *(end + 0.1 * step)) is None  # 0.08 m in 1 s: fine


def test_a_sample_is_recomputed_when_the_path_grows_at_the_same_time() -> None:
    live = LivePath(start_path(), LiveLimits(spacing=0.01, max_speed=0.5, delay=1.0))
    online = OnlineReference(live.path, live.schedule, 6, L, 10.0)
    end, step = live.path.points[-1].copy(), unit(live.start_heading)
    waiting = online.sample(0.5)
    assert waiting.w_d_dot[:2] == pytest.approx([0.0, 0.0])
    live.add(0.5, 1.5, *(end + 0.05 * step))
    moving = online.sample(0.5)  # the same time, a grown path: the head sets off now
    assert np.hypot(*moving.w_d_dot[:2]) == pytest.approx(0.05, rel=1e-6)


def test_prediction_at_the_last_knot_already_moves_at_the_last_speed() -> None:
    schedule = TimedPoints(0.0, 0.0)
    schedule.add(1.0, 0.01)
    schedule.add(2.0, 0.03)
    _, rate = schedule.predicted(np.array([1.5, 2.0, 2.5]))
    assert np.allclose(rate, 0.02)


def test_predictions_in_another_thread_never_see_half_added_knots() -> None:
    import threading

    schedule = TimedPoints(0.0, 0.0)
    errors: list[BaseException] = []
    stop = threading.Event()

    def predict() -> None:
        while not stop.is_set():
            try:
                schedule.predicted(np.linspace(0.0, 50.0, 81))
            except BaseException as err:  # any error is the race
                errors.append(err)
                return

    worker = threading.Thread(target=predict)
    worker.start()
    try:
        for k in range(1, 20_000):
            schedule.add(0.001 * k, 0.0001 * k)
    finally:
        stop.set()
        worker.join()
    assert errors == []
