"""Mode selection (11) against an independent per-mode loop written here, and the pruned search
(the default) against the full search on random states."""

import dataclasses
import json

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from snake_hil.control import mode_selection
from snake_hil.control.mode_selection import COST_TIE_TOLERANCE, SelectionResult, SelectionSettings, select_mode
from snake_hil.model.constraints import a_sigma, b_sigma
from snake_hil.model.geometry import ChainGeometry, ChainPose
from snake_hil.model.modes import ModeSet, grounded_mask
from snake_hil.reference.placement import ReferenceTable
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.runs import json_safe
from snake_hil.scenario import load_scenario
from snake_hil.scenario.sections import PitchConfig
from tests.paths import SCENARIOS


def cog_strictly_inside(geom: ChainGeometry, q: np.ndarray, grounded: tuple[int, ...]) -> bool:
    if len(grounded) < 2:
        return False
    pose = ChainPose(geom, q)
    points = pose.contacts[[g - 2 for g in grounded]].reshape(-1, 2)
    hull = ConvexHull(points)
    return bool(np.all(hull.equations[:, :2] @ pose.body_cog + hull.equations[:, 2] < 0))


def loop_selection(geom: ChainGeometry, table: ReferenceTable, modes: ModeSet, t_k: float, w: np.ndarray,
                   phi: np.ndarray, previous: tuple[int, ...], previous_number: int,
                   settings: SelectionSettings) -> tuple[int, np.ndarray, np.ndarray]:
    """The paper's full search, one mode at a time, with pinv, RK4 and scipy's hull."""
    steps = round(settings.horizon / settings.prediction_dt)
    h = settings.horizon / steps
    e_k = w - table.sample(t_k).w_d
    q_now = np.concatenate([w, phi])
    costs, admissible = [], []
    for mode in modes.modes:
        def w_hat(t: float) -> np.ndarray:
            return table.sample(t).w_d + e_k * np.exp(-settings.k * (t - t_k))

        def phi_rate(t: float, phi_now: np.ndarray, grounded: tuple[int, ...] = mode.grounded) -> np.ndarray:
            ref = table.sample(t)
            q = np.concatenate([w_hat(t), phi_now])
            a, b = a_sigma(geom, q, grounded), b_sigma(geom, q, grounded)
            pinv = np.linalg.pinv(b)
            phi_r_dot = ref.phi_d_dot - settings.k_r * (phi_now - ref.phi_d)
            v = ref.w_d_dot - settings.k * (q[:3] - ref.w_d)
            return pinv @ a @ v + (np.eye(geom.n - 1) - pinv @ b) @ phi_r_dot

        common = tuple(sorted(set(previous) & set(mode.grounded)))
        ok = cog_strictly_inside(geom, q_now, common)  # (7)

        def conditions_hold(t: float, phi_at: np.ndarray, grounded: tuple[int, ...] = mode.grounded) -> bool:
            q_at = np.concatenate([w_hat(t), phi_at])
            a = a_sigma(geom, q_at, grounded)
            return cog_strictly_inside(geom, q_at, grounded) and np.linalg.det(a.T @ a) > settings.c_s  # (8), (9)

        phi_hat = phi.copy()
        for j in range(steps):
            t = t_k + j * h
            k1 = phi_rate(t, phi_hat)
            k2 = phi_rate(t + h / 2, phi_hat + h / 2 * k1)
            k3 = phi_rate(t + h / 2, phi_hat + h / 2 * k2)
            k4 = phi_rate(t + h, phi_hat + h * k3)
            phi_next = phi_hat + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            # half step from the cubic Hermite interpolant through both nodes and their slopes
            phi_half = (phi_hat + phi_next) / 2 + h / 8 * (k1 - phi_rate(t + h, phi_next))
            ok = ok and conditions_hold(t, phi_hat) and conditions_hold(t + h / 2, phi_half)
            phi_hat = phi_next
        q_hat = np.concatenate([w_hat(t_k + settings.horizon), phi_hat])
        desired = ChainPose(geom, table.sample(t_k + settings.horizon).q_d).anterior
        costs.append(np.linalg.norm(np.linalg.norm(ChainPose(geom, q_hat).anterior - desired, axis=1)))
        admissible.append(bool(ok))
    costs_arr, ok_arr = np.array(costs), np.array(admissible)
    if not ok_arr.any():
        return previous_number, costs_arr, ok_arr
    best = costs_arr[ok_arr].min()
    tied = [m.number for m, c, a in zip(modes.modes, costs_arr, ok_arr, strict=True)
            if a and c <= best + COST_TIE_TOLERANCE]
    return (previous_number if previous_number in tied else tied[0]), costs_arr, ok_arr


@pytest.mark.slow
@pytest.mark.parametrize("exhaustive", [True, False], ids=["full", "pruned"])
@pytest.mark.parametrize("fixture_name", ["setup_n6", "setup_n8"])
def test_batched_selection_matches_per_mode_loop(fixture_name: str, exhaustive: bool,
                                                 request: pytest.FixtureRequest) -> None:
    setup = request.getfixturevalue(fixture_name)
    geom, table = setup.geom, setup.reference
    config = setup.scenario.controller
    settings = dataclasses.replace(SelectionSettings.from_config(config), exhaustive=exhaustive)
    modes = ModeSet.for_robot(geom.n, config.lift_limit)
    rng = np.random.default_rng(geom.n)
    previous_choices = [modes.modes[0], modes.modes[len(modes) // 2], modes.modes[-1]]
    decided = []
    for t_k in (0.0, 6.0, 14.0, 22.0):
        q_d = table.sample(t_k).q_d
        q = q_d + np.concatenate([rng.normal(0, 0.004, 2), rng.normal(0, 0.02, 1), rng.normal(0, 0.08, geom.n - 1)])
        previous = previous_choices[int(t_k) % 3]
        result = select_mode(geom, table, modes, t_k, q[:3], q[3:], grounded_mask(geom.n, previous.grounded),
                             previous.number, settings)
        chosen, costs, admissible = loop_selection(geom, table, modes, t_k, q[:3], q[3:], previous.grounded,
                                                   previous.number, settings)
        predicted = np.isfinite(result.predicted_cost)  # all for the full search; the pruned one stops modes
        assert predicted.all() if exhaustive else predicted[admissible].all()
        np.testing.assert_allclose(result.predicted_cost[predicted], costs[predicted], atol=1e-10)
        np.testing.assert_array_equal(result.admissible, admissible)
        assert result.chosen == chosen
        decided.append(admissible.sum())
    assert max(decided) >= 3  # the comparison covers real choices among several modes


def test_cog_outside_the_polygon_is_rejected() -> None:
    geom = ChainGeometry(6)
    modes = ModeSet.for_robot(6)
    # straight robot moving along a straight path: the CoG (mean of P_1..P_6) lies ahead of P_4
    from snake_hil.reference.paths import path_from_points
    from snake_hil.reference.placement import minimum_head_arc, reference_table

    path = path_from_points(np.stack([np.linspace(-2, 2, 50), np.zeros(50)], axis=1))
    table = reference_table(path, 6, geom.link_length, minimum_head_arc(path, 6, geom.link_length) + 0.1,
                            0.01, 5.0, 0.1)
    q = table.sample(0.0).q_d
    settings = SelectionSettings(2.0, 1.0, 2.0, 0.2, 1e-9)
    rear_three = modes.by_number(16)  # {4, 5, 6}
    result = select_mode(geom, table, modes, 0.0, q[:3], q[3:], np.ones(5), 1, settings)
    row = modes.index_of(16)
    assert not result.cog_in_polygon_ok[row]  # (8): CoG outside {4,5,6} throughout
    assert result.cog_in_polygon_ok[0]  # all grounded: inside
    # (7): switching from {2,3,4} to {4,5,6} leaves only link 4 in common, a segment
    front_three = modes.by_number(7)
    result7 = select_mode(geom, table, modes, 0.0, q[:3], q[3:], grounded_mask(6, front_three.grounded), 7, settings)
    assert not result7.cog_before_after_ok[row]
    assert not result7.admissible[row]
    assert rear_three.grounded == (4, 5, 6)


def test_no_admissible_mode_keeps_the_current_one(setup_n6) -> None:
    geom, table = setup_n6.geom, setup_n6.reference
    modes = ModeSet.for_robot(6)
    q = table.sample(4.0).q_d
    impossible = SelectionSettings(2.0, 1.0, 2.0, 0.2, c_s=1e6)  # no mode has k that large
    result = select_mode(geom, table, modes, 4.0, q[:3], q[3:], np.ones(5), 9, impossible)
    assert result.kept_because_none_admissible
    assert result.chosen == 9
    assert result.rejection_counts()["cond9_singular"] == len(modes)


def test_wheel_load_extension_rejects_modes_that_cannot_load_their_wheels(setup_n6) -> None:
    import dataclasses

    geom, table = setup_n6.geom, setup_n6.reference
    modes = ModeSet.for_robot(6)
    q = table.sample(10.0).q_d
    paper = SelectionSettings.from_config(setup_n6.scenario.controller)
    strict = dataclasses.replace(paper, min_wheel_load=0.04)
    plain = select_mode(geom, table, modes, 10.0, q[:3], q[3:], np.ones(5), 1, paper)
    loaded = select_mode(geom, table, modes, 10.0, q[:3], q[3:], np.ones(5), 1, strict)
    # the extension only removes modes, and here it removes some that the paper's (8) admits
    assert np.all(loaded.cog_in_polygon_ok <= plain.cog_in_polygon_ok)
    assert loaded.cog_in_polygon_ok.sum() < plain.cog_in_polygon_ok.sum()
    assert loaded.admissible[0]  # all wheels grounded still carries every wheel


def check_pruned_equals_full(pruned: SelectionResult, full: SelectionResult, c_s: float) -> None:
    """The pruned search decides as the full search; what it records for stopped modes is consistent."""
    assert pruned.chosen == full.chosen
    assert pruned.kept_because_none_admissible == full.kept_because_none_admissible
    np.testing.assert_array_equal(pruned.admissible, full.admissible)
    predicted = np.isfinite(pruned.predicted_cost)
    assert predicted[full.admissible].all()  # every admissible mode is predicted to the end ...
    np.testing.assert_allclose(pruned.predicted_cost[predicted], full.predicted_cost[predicted], rtol=0, atol=1e-10)
    # ... and a mode predicted to the end went through every check, so its record is the full one
    for pruned_flag, full_flag in ((pruned.cog_before_after_ok, full.cog_before_after_ok),
                                   (pruned.cog_in_polygon_ok, full.cog_in_polygon_ok),
                                   (pruned.nonsingular_ok, full.nonsingular_ok)):
        np.testing.assert_array_equal(pruned_flag[predicted], full_flag[predicted])
        assert not full_flag[~pruned_flag].any()  # a failure the pruned search saw, the full search sees
    np.testing.assert_allclose(pruned.min_predicted_k[predicted], full.min_predicted_k[predicted], rtol=1e-9,
                               atol=1e-15)
    # a stopped mode was checked on fewer samples: its least k is no lower, and it failed something
    # (k is a 3 x 3 determinant: near 0 its round-off is absolute, ~1e-14 here)
    assert np.all(pruned.min_predicted_k[~predicted] >= full.min_predicted_k[~predicted] * (1 - 1e-9) - 1e-12)
    stopped = ~predicted
    saw_failure = ~(pruned.cog_before_after_ok & pruned.cog_in_polygon_ok & pruned.nonsingular_ok)
    assert (pruned.lifted_slip_ok is None) == (full.lifted_slip_ok is None)
    if pruned.lifted_slip_ok is not None and full.lifted_slip_ok is not None:
        saw_failure |= ~pruned.lifted_slip_ok
        np.testing.assert_array_equal(pruned.lifted_slip_ok[predicted], full.lifted_slip_ok[predicted])
        assert not full.lifted_slip_ok[~pruned.lifted_slip_ok].any()
    # the physical conditions: the kernel stops a mode at the first that fails; the full search
    # evaluates load and friction on the modes that passed the others (and lift, in both, lazily)
    assert set(pruned.physical_flags()) == set(full.physical_flags())
    for name, flags in pruned.physical_flags().items():
        if name == "lifted_wheel_slip":
            continue
        np.testing.assert_array_equal(flags[predicted], full.physical_flags()[name][predicted])
        assert not full.admissible[~flags].any()
        if name != "lift":  # lift is decided after the search, on modes predicted to the end
            saw_failure |= ~flags
    if full.friction_use is not None:
        assert pruned.friction_use is not None
        np.testing.assert_allclose(pruned.friction_use[predicted], full.friction_use[predicted], rtol=1e-9,
                                   atol=1e-12)
    assert np.all(saw_failure[stopped])
    np.testing.assert_array_equal(pruned.cog_before_after_ok, full.cog_before_after_ok)  # (7) is always checked
    assert np.all((pruned.min_predicted_k > c_s) >= pruned.nonsingular_ok)


@pytest.fixture(scope="module")
def setup_n10() -> RunSetup:
    base = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(30.0)
    return prepare(dataclasses.replace(base, robot=ChainGeometry(10), name="n10"))


@pytest.mark.parametrize(("fixture_name", "lift_limit", "states"), [
    ("setup_n6", False, 80), ("setup_n8", False, 50), ("setup_n8", True, 30), ("setup_n10", False, 15),
])
@pytest.mark.slow
def test_pruned_search_equals_full_search_on_random_states(fixture_name: str, lift_limit: bool, states: int,
                                                           request: pytest.FixtureRequest) -> None:
    setup = request.getfixturevalue(fixture_name)
    geom, table = setup.geom, setup.reference
    paper = SelectionSettings.from_config(setup.scenario.controller)
    modes = ModeSet.for_robot(geom.n, lift_limit)
    rng = np.random.default_rng(100 + geom.n + lift_limit)
    admissible_counts = []
    for state in range(states):
        t_k = float(rng.uniform(0.0, 25.0))
        # from the benchmark's noise to postures far off the reference (few admissible modes)
        scale = (0.05, 0.15, 0.4)[state % 3]
        q = table.sample(t_k).q_d + np.concatenate([rng.normal(0, 0.003, 3), rng.normal(0, scale, geom.n - 1)])
        previous = modes.modes[0] if state % 2 else modes.modes[int(rng.integers(len(modes)))]
        settings = paper
        if state % 5 == 3:  # the wheel-load extension of (8)
            settings = dataclasses.replace(paper, min_wheel_load=float(rng.uniform(0.0, 0.06)))
        elif state % 5 == 1:  # the lifted-wheel slip condition (issue 14)
            settings = dataclasses.replace(paper, max_lifted_slip=float(rng.choice([0.01, 0.03, 0.1])))
        elif state % 5 == 2:  # the physical selection, its thresholds drawn (issue 34: in the kernel)
            config = dataclasses.replace(
                setup.scenario.controller, selection="physical", min_link_load=float(rng.uniform(0.0, 0.08)),
                max_friction_use=float(rng.choice([0.05, 0.2, 0.5, 2.0])),
                constraint_force_weight=float(rng.choice([0.0, 0.01])))
            settings = SelectionSettings.from_config(config, PitchConfig(pattern="geometric"))
        args = (geom, table, modes, t_k, q[:3], q[3:], grounded_mask(geom.n, previous.grounded), previous.number)
        full = select_mode(*args, dataclasses.replace(settings, exhaustive=True))
        check_pruned_equals_full(select_mode(*args, settings), full, settings.c_s)
        admissible_counts.append(int(full.admissible.sum()))
        # a stricter (9) that leaves two admissible modes, or none: most of them pass at t_k and
        # are stopped later in the horizon
        least_k = np.sort(full.min_predicted_k[full.admissible])
        # (c_s halfway between two modes' least k: a threshold at a mode's own k would let round-off decide)
        if len(least_k) >= 3 and least_k[-2] - least_k[-3] > 1e-6 * least_k[-2]:
            c_s = float(0.5 * (least_k[-3] + least_k[-2]) if state % 2 else least_k[-1] * (1 + 1e-6))
            strict = dataclasses.replace(settings, c_s=c_s)
            full = select_mode(*args, dataclasses.replace(strict, exhaustive=True))
            check_pruned_equals_full(select_mode(*args, strict), full, c_s)
            admissible_counts.append(int(full.admissible.sum()))
    counts = np.array(admissible_counts)
    assert (counts == 0).any()  # decisions that keep the mode because none is admissible ...
    assert ((counts > 0) & (counts <= 3)).any()  # ... decisions among very few ...
    assert counts.max() >= len(modes) // 2  # ... and among many


def test_threads_split_the_modes_without_changing_anything(setup_n8, monkeypatch: pytest.MonkeyPatch) -> None:
    geom, table = setup_n8.geom, setup_n8.reference
    modes = ModeSet.for_robot(8)
    settings = SelectionSettings.from_config(setup_n8.scenario.controller)
    q = table.sample(12.0).q_d + np.random.default_rng(3).normal(0, 0.05, geom.n + 2)
    monkeypatch.setattr(mode_selection, "PARALLEL_MIN_MODES", 1)
    results = [select_mode(geom, table, modes, 12.0, q[:3], q[3:], np.ones(7), 1,
                           dataclasses.replace(settings, threads=threads)) for threads in (1, 2)]
    for field in ("predicted_cost", "cog_before_after_ok", "cog_in_polygon_ok", "nonsingular_ok", "min_predicted_k"):
        np.testing.assert_array_equal(getattr(results[0], field), getattr(results[1], field))
    assert results[0].chosen == results[1].chosen


def test_costs_of_stopped_modes_are_nan_and_written_as_null(setup_n6) -> None:
    geom, table = setup_n6.geom, setup_n6.reference
    modes = ModeSet.for_robot(6)
    q = table.sample(4.0).q_d
    result = select_mode(geom, table, modes, 4.0, q[:3], q[3:], np.ones(5), 1,
                         SelectionSettings.from_config(setup_n6.scenario.controller))
    stopped = ~result.admissible
    assert stopped.any()
    assert result.admissible.any()
    assert np.isnan(result.predicted_cost[stopped]).all()
    assert np.isfinite(result.predicted_cost[result.admissible]).all()
    # as the events file writes them (snake_hil.loop): strict JSON, a stopped mode's cost null
    costs = {int(m): round(float(c), 9) for m, c in zip(modes.numbers, result.predicted_cost, strict=True)}
    decoded = json.loads(json.dumps(json_safe(costs), allow_nan=False))
    assert all((decoded[str(m)] is None) == bool(s) for m, s in zip(modes.numbers, stopped, strict=True))


def axle_sideways_speeds(geom: ChainGeometry, q: np.ndarray, q_dot: np.ndarray, step: float = 1e-7) -> np.ndarray:
    """Sideways speed of every axle P_2..P_n for the motion q_dot, by central differences of the
    axle positions (independent of the constraint rows)."""
    ahead, behind = ChainPose(geom, q + step * q_dot), ChainPose(geom, q - step * q_dot)
    velocity = (ahead.axles - behind.axles) / (2 * step)
    return np.einsum("ij,ij->i", velocity, ChainPose(geom, q).normals)[1:]


def test_lifted_wheel_slip_is_the_sideways_speed_of_the_lifted_axles(setup_n8) -> None:
    from snake_hil.control.joint_input import joint_input
    from snake_hil.control.mode_selection import lifted_wheel_slip, predict_modes

    geom, table = setup_n8.geom, setup_n8.reference
    settings = dataclasses.replace(SelectionSettings.from_config(setup_n8.scenario.controller), max_lifted_slip=0.03)
    modes = ModeSet.for_robot(8)
    rng = np.random.default_rng(11)
    t_k = 9.0
    ref = table.sample(t_k)
    q = ref.q_d + np.concatenate([rng.normal(0, 0.003, 3), rng.normal(0, 0.1, 7)])
    _, q_hat, _, _, _ = predict_modes(geom, table, modes.masks, t_k, q[:3], q[3:], settings)
    slip = lifted_wheel_slip(geom, table, modes.masks, t_k, q[:3], q_hat, settings)
    assert slip.shape == (round(settings.horizon / settings.prediction_dt), len(modes))
    v = ref.w_d_dot - settings.k * (q[:3] - ref.w_d)
    for row in (0, 30, 60, len(modes) - 1):
        mask = modes.masks[row]
        u = joint_input(geom, q, mask, ref.w_d, ref.w_d_dot, ref.phi_d, ref.phi_d_dot, settings.k, settings.k_r)
        sideways = np.abs(axle_sideways_speeds(geom, q, np.concatenate([v, u])))
        np.testing.assert_allclose(sideways[mask > 0], 0.0, atol=1e-7)  # the grounded wheels roll
        expected = sideways[mask == 0].max(initial=0.0)
        assert slip[0, row] == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert slip[:, 0].max() == 0.0  # all wheels grounded: nothing lifted can slide


def test_lifted_wheel_slip_rejects_a_mode_beyond_the_limit_and_keeps_one_within(setup_n8) -> None:
    geom, table = setup_n8.geom, setup_n8.reference
    paper = SelectionSettings.from_config(setup_n8.scenario.controller)
    modes = ModeSet.for_robot(8)
    q = table.sample(9.0).q_d
    args = (geom, table, modes, 9.0, q[:3], q[3:], np.ones(7), 1)
    measured = select_mode(*args, dataclasses.replace(paper, max_lifted_slip=1e9, exhaustive=True))
    assert measured.lifted_slip_ok is not None
    assert measured.lifted_slip_ok.all()
    from snake_hil.control.mode_selection import lifted_wheel_slip, predict_modes

    _, q_hat, _, _, _ = predict_modes(geom, table, modes.masks, 9.0, q[:3], q[3:], paper)
    worst = lifted_wheel_slip(geom, table, modes.masks, 9.0, q[:3], q_hat, paper).max(axis=0)
    candidates = np.flatnonzero(measured.admissible & (worst > 0))
    fast_one, slow_one = candidates[np.argmax(worst[candidates])], candidates[np.argmin(worst[candidates])]
    limit = 0.5 * (worst[fast_one] + worst[slow_one])
    for exhaustive in (True, False):
        result = select_mode(*args, dataclasses.replace(paper, max_lifted_slip=float(limit), exhaustive=exhaustive))
        assert result.lifted_slip_ok is not None
        assert not result.lifted_slip_ok[fast_one]  # its lifted wheels would slide faster than the limit
        assert result.lifted_slip_ok[slow_one]
        assert result.admissible[slow_one]
        assert not result.admissible[fast_one]
        beyond = int((worst >= limit).sum())
        counted = result.rejection_counts()["lifted_wheel_slip"]
        # the pruned search counts only what it checked: modes stopped by (7)-(9) first are not
        assert counted == beyond if exhaustive else 1 <= counted <= beyond
    plain = select_mode(*args, paper)
    assert plain.lifted_slip_ok is None  # off: the paper's conditions, and no such count in the events
    assert "lifted_wheel_slip" not in plain.rejection_counts()
