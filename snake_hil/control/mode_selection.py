"""Mode selection of the paper, eq. (11) subject to conditions (7), (8) and (9).

At a switching time t_k every candidate mode is predicted over [t_k, t_k + Delta T]: the head
follows the solution of (5), ``w_hat(t) = w_d(t) + e(t_k) exp(-K (t - t_k))``, and the joints
integrate the input (3) of that mode (classical RK4 with step ``prediction_dt``, conditions
sampled at every half step). A mode is admissible when

- (7) the CoG at t_k lies strictly inside the support polygon of the links grounded both before
  and after the switch,
- (8) the predicted CoG lies strictly inside the mode's polygon at every prediction sample in
  [t_k, t_k + Delta T), and
- (9) k = det(A^T A) > c_s at every such sample.

Among admissible modes the one with the least predicted V(t_k + Delta T) = |f| is chosen. Costs
within ``COST_TIE_TOLERANCE`` of the least are ties, so that round-off never decides: a tie
keeps the current mode if it is among them, else goes to the lowest mode number.

Two searches give the same choice and the same admissible set:

- the full search (``SelectionSettings.exhaustive = True``, :func:`predict_modes`): every mode
  predicted over the whole horizon as one numpy batch, every condition evaluated at every
  sample. It is the reference; its memory grows as modes x samples x links (~1.4 GB at n = 16).
- the pruned search (the default, :mod:`snake_hil.control.selection_kernel`): a compiled kernel
  predicts one mode at a time, on up to ``SelectionSettings.threads`` threads, and stops a mode
  at its first failing check -- (7), (8) and (9) at t_k, then (8) and (9) sample by sample, and
  under ``selection = "physical"`` the lifted-wheel slip, load and friction at every node but the
  last. A mode that fails any check is inadmissible whatever the rest of its prediction, so
  stopping it cannot change the admissible set nor the argmin over it. Memory is O(modes x links).
  The lift condition, which depends on the posture at t_k only, follows in cost order, compiled
  (:mod:`snake_hil.control.lift_kernel`); the full search uses the numpy reference for both.

What a stopped mode records differs (SelectionResult): its ``predicted_cost`` is NaN (the events
file writes it as null), its condition flags are False only for the conditions seen failing up
to where it stopped (a mode rejected by (7) has (8) and (9) checked at t_k only), and
``min_predicted_k`` is the least k over the samples it was checked at. The costs of the modes
predicted to the end agree with the full search to round-off (~1e-12 m).
"""

from __future__ import annotations

import os
import threading
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from snake_hil.control.joint_input import head_command, joint_input_from_rows, redundancy_velocity
from snake_hil.control.physical_selection import NodeMotion, PhysicalSettings, lift_ok, loads_and_friction
from snake_hil.model.constraints import a_rows_from_headings, constraint_rows_from_headings, masked_k
from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray
from snake_hil.model.modes import ModeSet
from snake_hil.model.support import inside_support_batch, min_elastic_wheel_load
from snake_hil.reference.placement import Reference, ReferenceSample
from snake_hil.scenario.sections import ControllerConfig, PhysicsConfig, PitchConfig


@dataclass(frozen=True)
class SelectionSettings:
    """Parameters of one mode-selection decision."""

    k: float
    k_r: float
    horizon: float
    prediction_dt: float
    c_s: float
    #: optional extension of (8): every grounded wheel carries at least this share of the weight
    #: on equally stiff tyres; None keeps the paper's condition
    min_wheel_load: float | None = None
    #: optional condition (issue 14): the wheels a mode lifts would slide sideways slower than this
    #: [m/s] were they to touch, at every prediction node but the last; None keeps the paper's
    max_lifted_slip: float | None = None
    #: True: the full search (every mode predicted to the end, every condition at every sample);
    #: False: the pruned search, same choice and admissible set (see the module docstring)
    exhaustive: bool = False
    #: threads the pruned search splits the modes between (it releases the GIL)
    threads: int = 2
    #: the physical conditions of ``selection = "physical"`` (load, friction, lift, cost term);
    #: None: the paper's selection (see :mod:`snake_hil.control.physical_selection`)
    physical: PhysicalSettings | None = None

    @classmethod
    def from_config(cls, config: ControllerConfig, pitch: PitchConfig | None = None) -> SelectionSettings:
        """The settings of a scenario's ``[controller]`` section (``pitch``: the run's pitch pattern,
        which the lift condition checks; default Table I)."""
        physical = None
        if config.selection == "physical":
            on = set(config.physical_conditions)
            pitch = pitch or PitchConfig()
            physical = PhysicalSettings(
                min_link_load=config.min_link_load if "load" in on else None,
                max_friction_use=config.max_friction_use if "friction" in on else None,
                rolling_resistance=(config.rolling_resistance if config.rolling_resistance is not None
                                    else PhysicsConfig().rolling_resistance),
                wheel_friction=config.wheel_friction,
                lift="lift" in on,
                pitch_pattern=pitch.pattern,
                epsilon=pitch.epsilon,
                pitch_tolerance=config.pitch_tolerance,
                min_lift_height=config.min_lift_height,
                max_lift_torque=config.max_lift_torque * config.pitch_stall_torque,
                link_mass=config.link_mass,
                constraint_force_weight=config.constraint_force_weight,
            )
        return cls(config.k, config.k_r, config.switch_period, config.prediction_dt, config.c_s,
                   config.min_wheel_load, max_lifted_slip=config.effective_max_lifted_slip, physical=physical)


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of one decision; arrays are indexed like the mode set."""

    t: float
    chosen: int  # mode number
    previous: int  # mode number before the decision
    kept_because_none_admissible: bool
    #: V_hat(t_k + Delta T) per mode; NaN for a mode the pruned search stopped (inadmissible)
    predicted_cost: FloatArray
    #: conditions (7), (8), (9); the pruned search sets False only what it saw failing before it
    #: stopped a mode, so the admissible set is exact and each flag a lower bound on rejections
    cog_before_after_ok: NDArray[np.bool_]
    cog_in_polygon_ok: NDArray[np.bool_]
    nonsingular_ok: NDArray[np.bool_]
    #: least k over the samples checked (all but the last one, or up to where a mode was stopped)
    min_predicted_k: FloatArray
    #: the lifted-wheel slip condition (``SelectionSettings.max_lifted_slip``); None when it is off
    lifted_slip_ok: NDArray[np.bool_] | None = None
    #: the physical conditions (None when off): load and friction for every mode that passed the
    #: others, lift for the modes tried in cost order (False: tried and failed)
    load_ok: NDArray[np.bool_] | None = None
    friction_ok: NDArray[np.bool_] | None = None
    lift_ok: NDArray[np.bool_] | None = None
    #: largest predicted friction use per mode (NaN where not evaluated: the full search evaluates
    #: the modes that passed the other conditions, the pruned one the modes it predicted to the end,
    #: and gives a lower bound for a mode the friction condition stopped); None when not computed
    friction_use: FloatArray | None = None

    def physical_flags(self) -> dict[str, NDArray[np.bool_]]:
        """The conditions beyond the paper's that are on, by their event names."""
        named = {"lifted_wheel_slip": self.lifted_slip_ok, "load": self.load_ok, "friction": self.friction_ok,
                 "lift": self.lift_ok}
        return {name: flags for name, flags in named.items() if flags is not None}

    @property
    def admissible(self) -> NDArray[np.bool_]:
        out: NDArray[np.bool_] = self.cog_before_after_ok & self.cog_in_polygon_ok & self.nonsingular_ok
        for flags in self.physical_flags().values():
            out = out & flags
        return out

    def rejection_counts(self) -> dict[str, int]:
        """How many modes each condition rejected (a mode can fail several; the pruned search
        counts only the failures it saw before stopping a mode)."""
        return {
            "cond7_cog_common_polygon": int((~self.cog_before_after_ok).sum()),
            "cond8_cog_predicted_polygon": int((~self.cog_in_polygon_ok).sum()),
            "cond9_singular": int((~self.nonsingular_ok).sum()),
            **{name: int((~flags).sum()) for name, flags in self.physical_flags().items()},
        }


def prediction_times(t_k: float, settings: SelectionSettings, t_limit: float) -> FloatArray:
    """Integration nodes t_k, t_k + h, .., t_k + Delta T (the horizon is cut at ``t_limit``)."""
    horizon = min(settings.horizon, t_limit - t_k)
    steps = max(1, round(horizon / settings.prediction_dt))
    out: FloatArray = t_k + np.linspace(0.0, horizon, steps + 1)
    return out


def _horizon(
    reference: Reference, t_k: float, w: FloatArray, settings: SelectionSettings
) -> tuple[FloatArray, float, ReferenceSample, FloatArray, FloatArray]:
    """Sample times (nodes at even, half steps at odd indices), step h, the reference there, the
    head pose on the solution of (5) and its commanded velocity."""
    nodes = prediction_times(t_k, settings, reference.t_end)
    h = float(nodes[1] - nodes[0])
    times = np.linspace(nodes[0], nodes[-1], 2 * (len(nodes) - 1) + 1)
    ref = reference.sample(times)
    w_hat = ref.w_d + (w - ref.w_d[0]) * np.exp(-settings.k * (times - t_k))[:, None]  # times[0] = t_k
    v_all = head_command(w_hat, ref.w_d, ref.w_d_dot, settings.k)
    return times, h, ref, w_hat, v_all


def predict_modes(
    geom: ChainGeometry,
    reference: Reference,
    masks: FloatArray,
    t_k: float,
    w: FloatArray,
    phi: FloatArray,
    settings: SelectionSettings,
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray]:
    """Predict every mode of ``masks`` (M, n - 1) from (w, phi) at t_k (the full search).

    The joints are integrated with classical RK4 at step h = ``prediction_dt``; the states at
    half steps come from the cubic Hermite interpolant through the nodes (the derivative at
    every node is RK4's first stage), so conditions are sampled every h / 2 at the cost of one
    extra evaluation. Returns ``(times, q_hat, k_hat, inside_hat, cost)`` with the S = 2 N + 1
    sample times, q_hat (S, M, n + 2), k_hat and inside_hat (S, M), and cost (M,) = |f| at the
    end of the horizon.
    """
    times, h, ref, w_hat, v_all = _horizon(reference, t_k, w, settings)
    steps = (len(times) - 1) // 2
    mode_count = masks.shape[0]

    def rate(sample: int, phi_now: FloatArray) -> FloatArray:
        theta = np.empty((mode_count, geom.n))
        theta[:, 0] = w_hat[sample, 2]
        theta[:, 1:] = w_hat[sample, 2] + phi_now.cumsum(axis=-1)
        a_full, b_full = constraint_rows_from_headings(geom, theta)
        phi_r_dot = redundancy_velocity(phi_now, ref.phi_d[sample], ref.phi_d_dot[sample], settings.k_r)
        return joint_input_from_rows(a_full, b_full, masks, np.broadcast_to(v_all[sample], (mode_count, 3)), phi_r_dot)

    phi_nodes = np.empty((steps + 1, mode_count, geom.n - 1))
    slopes = np.empty_like(phi_nodes)
    phi_nodes[0] = phi
    slopes[0] = rate(0, phi_nodes[0])
    for j in range(steps):
        mid, nxt = 2 * j + 1, 2 * j + 2
        k1 = slopes[j]
        k2 = rate(mid, phi_nodes[j] + 0.5 * h * k1)
        k3 = rate(mid, phi_nodes[j] + 0.5 * h * k2)
        k4 = rate(nxt, phi_nodes[j] + h * k3)
        phi_nodes[j + 1] = phi_nodes[j] + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        slopes[j + 1] = rate(nxt, phi_nodes[j + 1])

    q_hat = np.empty((len(times), mode_count, geom.n + 2))
    q_hat[:, :, :3] = w_hat[:, None, :]
    q_hat[0::2, :, 3:] = phi_nodes
    q_hat[1::2, :, 3:] = 0.5 * (phi_nodes[:-1] + phi_nodes[1:]) + (h / 8.0) * (slopes[:-1] - slopes[1:])

    pose = ChainPose(geom, q_hat)
    a_all = a_rows_from_headings(geom, pose.theta)
    sample_masks = np.broadcast_to(masks, a_all.shape[:-1])
    k_hat = masked_k(a_all, sample_masks)
    inside_hat = inside_support_batch(pose.body_cog, pose.contacts, sample_masks)
    if settings.min_wheel_load is not None:
        loadable = min_elastic_wheel_load(pose.body_cog, pose.contacts, sample_masks) >= settings.min_wheel_load
        inside_hat = inside_hat & loadable
    errors = np.linalg.norm(pose.anterior[-1] - ref.points_d[-1], axis=-1)
    cost: FloatArray = np.linalg.norm(errors, axis=-1)
    return times, q_hat, k_hat, inside_hat, cost


#: predicted costs closer than this are a tie [m]; ties keep the current mode, else the lowest number
COST_TIE_TOLERANCE = 1e-9


def _least_cost_mode(modes: ModeSet, cost: FloatArray, admissible: NDArray[np.bool_], previous: int) -> int:
    best = float(np.min(cost[admissible]))
    tied = admissible & (cost <= best + COST_TIE_TOLERANCE)
    numbers = modes.numbers[tied]
    if previous in numbers:
        return previous
    return int(numbers[0])


#: the pruned search splits the modes between threads only from this many modes on
PARALLEL_MIN_MODES = 256

@dataclass(frozen=True)
class _Conditions:
    """What a search found for every mode: cost, (7), (8), (9), min k, the lifted-wheel slip (None
    when off) and, from the pruned search, load and friction (None: off, or left to ``_forces_check``)."""

    cost: FloatArray
    cond7: NDArray[np.bool_]
    cond8: NDArray[np.bool_]
    cond9: NDArray[np.bool_]
    min_k: FloatArray
    slip_ok: NDArray[np.bool_] | None
    #: True when load, friction and the friction use below were evaluated in the search itself
    forces_done: bool = False
    load_ok: NDArray[np.bool_] | None = None
    friction_ok: NDArray[np.bool_] | None = None
    use: FloatArray | None = None


def node_motion(geom: ChainGeometry, reference: Reference, masks: FloatArray, t_k: float, w: FloatArray,
                q_hat: FloatArray, settings: SelectionSettings) -> tuple[NodeMotion, FloatArray]:
    """The modes' predicted states, headings, rows and inputs at the prediction nodes but the last,
    and the constraint rows b of (3) there; ``q_hat`` is :func:`predict_modes`' prediction (nodes
    at its even samples)."""
    _, _, ref, w_hat, v_all = _horizon(reference, t_k, w, settings)
    nodes = np.arange(0, q_hat.shape[0] - 1, 2)
    phi = q_hat[nodes, :, 3:]
    theta = np.empty((*phi.shape[:-1], geom.n))
    theta[..., 0] = w_hat[nodes, 2][:, None]
    theta[..., 1:] = w_hat[nodes, 2][:, None, None] + phi.cumsum(axis=-1)
    a_full, b_full = constraint_rows_from_headings(geom, theta)
    phi_r_dot = redundancy_velocity(phi, ref.phi_d[nodes][:, None, :], ref.phi_d_dot[nodes][:, None, :], settings.k_r)
    v = np.ascontiguousarray(np.broadcast_to(v_all[nodes][:, None, :], (*phi.shape[:-1], 3)))
    mask = np.ascontiguousarray(np.broadcast_to(masks, phi.shape))
    u = joint_input_from_rows(a_full, b_full, mask, v, phi_r_dot)
    return NodeMotion(q_hat[nodes], theta, a_full, v, u, mask), b_full


def lifted_wheel_slip(geom: ChainGeometry, reference: Reference, masks: FloatArray, t_k: float, w: FloatArray,
                      q_hat: FloatArray, settings: SelectionSettings) -> FloatArray:
    """max |a_r v - b_r u| over each mode's lifted rows r at the prediction nodes but the last, (N, M).

    The sideways speed the wheels of link r + 2 would need if they touched the floor: the joint
    input u of (3) only keeps the grounded rows' wheels from sliding."""
    motion, b_full = node_motion(geom, reference, masks, t_k, w, q_hat, settings)
    residual = (motion.a_rows @ motion.v[..., None])[..., 0] - (b_full @ motion.u[..., None])[..., 0]
    out: FloatArray = np.max(np.abs(residual) * (1.0 - motion.mask), axis=-1)
    return out


def _full_search(
    geom: ChainGeometry,
    reference: Reference,
    modes: ModeSet,
    t_k: float,
    w: FloatArray,
    phi: FloatArray,
    previous_mask: FloatArray,
    settings: SelectionSettings,
) -> _Conditions:
    """(cost, (7), (8), (9), min k) of every mode, predicted to the end (the reference)."""
    masks = modes.masks
    _, q_hat, k_hat, inside_hat, cost = predict_modes(geom, reference, masks, t_k, w, phi, settings)
    pose_now = ChainPose(geom, np.concatenate([w, phi]))
    common = masks * previous_mask[None, :]
    cond7 = inside_support_batch(
        np.broadcast_to(pose_now.body_cog, (len(modes), 2)),
        np.broadcast_to(pose_now.contacts, (len(modes), geom.n - 1, 2, 2)),
        common,
    )
    cond8: NDArray[np.bool_] = np.all(inside_hat[:-1], axis=0)
    cond9: NDArray[np.bool_] = np.all(k_hat[:-1] > settings.c_s, axis=0)
    slip_ok = None
    if settings.max_lifted_slip is not None:
        slip = lifted_wheel_slip(geom, reference, masks, t_k, w, q_hat, settings)
        slip_ok = np.all(slip < settings.max_lifted_slip, axis=0)
    return _Conditions(cost, cond7, cond8, cond9, k_hat[:-1].min(axis=0), slip_ok)


def grounded_rows(masks: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Each mode's grounded rows ascending, padded with -1, (M, n - 1); and their counts (M,)."""
    mode, row = np.nonzero(masks > 0)  # row-major: by mode, then by row
    counts = np.bincount(mode, minlength=masks.shape[0]).astype(np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rows = np.full(masks.shape, -1, dtype=np.int64)
    rows[mode, np.arange(len(mode)) - starts[mode]] = row
    return rows, counts


#: the last mode set's grounded rows (a controller passes the same ModeSet at every decision)
_rows_cache: tuple[weakref.ref[ModeSet], NDArray[np.int64], NDArray[np.int64]] | None = None
_rows_lock = threading.Lock()


def _grounded_rows_of(modes: ModeSet) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    global _rows_cache
    with _rows_lock:
        cached = _rows_cache
        if cached is not None and cached[0]() is modes:
            return cached[1], cached[2]
        rows, counts = grounded_rows(modes.masks)
        _rows_cache = (weakref.ref(modes), rows, counts)
        return rows, counts


def _in_threads(work: Callable[[NDArray[np.int64]], None], chunks: list[NDArray[np.int64]]) -> None:
    """``work`` on every chunk, the first in this thread and the others in their own threads."""
    errors: list[BaseException] = []

    def run(chunk: NDArray[np.int64]) -> None:
        try:
            work(chunk)
        except BaseException as error:  # re-raised in the calling thread
            errors.append(error)

    others = [threading.Thread(target=run, args=(chunk,), name="mode-selection", daemon=True)
              for chunk in chunks[1:]]
    for thread in others:
        thread.start()
    run(chunks[0])
    for thread in others:
        thread.join()
    if errors:
        raise errors[0]


def compile_selection_kernel() -> None:
    """Compile the pruned search's kernels now (or load them from numba's on-disk cache): the
    search's and the lift condition's.

    The first decision of a process does this otherwise: about 5 s on a machine that has never
    compiled them (a fresh clone), about 0.2 s from the cache. Call it before a run's clock starts.
    """
    from snake_hil.control import lift_kernel, selection_kernel

    selection_kernel.compile_kernels()
    lift_kernel.compile_lift_kernel()


def _pruned_search(
    geom: ChainGeometry,
    reference: Reference,
    modes: ModeSet,
    t_k: float,
    w: FloatArray,
    phi: FloatArray,
    previous_mask: FloatArray,
    settings: SelectionSettings,
) -> _Conditions:
    """Every mode's conditions, each mode stopped at its first failing check (the physical ones too)."""
    from snake_hil.control import selection_kernel  # numba is imported on first use only

    selection_kernel.compile_kernels()
    _, h, ref, w_hat, v_all = _horizon(reference, t_k, w, settings)
    rows, counts = _grounded_rows_of(modes)
    count = len(modes)
    cost = np.empty(count)
    ok7 = np.empty(count, dtype=np.bool_)
    ok8 = np.empty(count, dtype=np.bool_)
    ok9 = np.empty(count, dtype=np.bool_)
    min_k = np.empty(count)
    min_load = settings.min_wheel_load
    max_slip = settings.max_lifted_slip
    ok_slip = np.empty(count, dtype=np.bool_)
    physical = settings.physical
    min_link_load = None if physical is None else physical.min_link_load
    max_use = None if physical is None else physical.max_friction_use
    with_use = physical is not None and physical.needs_forces  # the use is reported even when not a condition
    ok_link_load = np.empty(count, dtype=np.bool_)
    ok_friction = np.empty(count, dtype=np.bool_)
    most_use = np.empty(count)

    def fresh(values: FloatArray) -> FloatArray:
        # a writable C array: the kernel is compiled for those only (a read-only array, such as
        # geom.mass_weights, would compile a second specialisation)
        return np.array(values, dtype=np.float64, order="C")

    previous = np.array(previous_mask > 0, dtype=np.bool_)
    w_now, phi_now, head, vel = fresh(w), fresh(phi), fresh(w_hat), fresh(v_all)
    phi_d, phi_d_dot, points_end, weights = fresh(ref.phi_d), fresh(ref.phi_d_dot), fresh(ref.points_d[-1]), fresh(
        geom.mass_weights)

    def work(todo: NDArray[np.int64]) -> None:
        selection_kernel.predict_and_check(
            todo, rows, counts, previous, w_now, phi_now, head, vel, phi_d, phi_d_dot, points_end, weights,
            float(geom.link_length), float(geom.l_f), float(geom.l_g), float(geom.l_w), float(settings.k_r),
            float(settings.c_s), h, min_load is not None, 0.0 if min_load is None else float(min_load),
            max_slip is not None, 0.0 if max_slip is None else float(max_slip),
            min_link_load is not None, 0.0 if min_link_load is None else float(min_link_load),
            max_use is not None, 0.0 if max_use is None else float(max_use), with_use,
            0.0 if physical is None else float(physical.rolling_resistance),
            1.0 if physical is None else float(physical.wheel_friction),
            cost, ok7, ok8, ok9, min_k, ok_slip, ok_link_load, ok_friction, most_use,
        )

    everything = np.arange(count, dtype=np.int64)
    threads = max(1, min(settings.threads, os.cpu_count() or 1, count // PARALLEL_MIN_MODES))
    # interleaved: neighbouring modes have similar sizes, so the halves get similar work
    _in_threads(work, [np.ascontiguousarray(everything[i::threads]) for i in range(threads)])
    return _Conditions(cost, ok7, ok8, ok9, min_k, None if max_slip is None else ok_slip, forces_done=True,
                       load_ok=None if min_link_load is None else ok_link_load,
                       friction_ok=None if max_use is None else ok_friction, use=most_use if with_use else None)


def select_mode(
    geom: ChainGeometry,
    reference: Reference,
    modes: ModeSet,
    t_k: float,
    w: FloatArray,
    phi: FloatArray,
    previous_mask: FloatArray,
    previous_mode: int,
    settings: SelectionSettings,
) -> SelectionResult:
    """One decision of eq. (11) over every mode of ``modes`` (pruned or full search, same choice)."""
    search = _full_search if settings.exhaustive else _pruned_search
    found = search(geom, reference, modes, t_k, w, phi, previous_mask, settings)
    cost, cond7, cond8, cond9, min_k, slip_ok = found.cost, found.cond7, found.cond8, found.cond9, found.min_k, \
        found.slip_ok
    admissible = cond7 & cond8 & cond9
    if slip_ok is not None:
        admissible = admissible & slip_ok
    physical = settings.physical
    load_ok, friction_ok, use = found.load_ok, found.friction_ok, found.use
    lifted_ok = None
    ranking = cost
    if physical is not None and physical.needs_forces:
        if not found.forces_done:
            load_ok, friction_ok, use = _forces_check(geom, reference, modes, t_k, w, phi, admissible, settings,
                                                      physical)
        for flags in (load_ok, friction_ok):
            if flags is not None:
                admissible = admissible & flags
        if physical.constraint_force_weight > 0 and use is not None:
            ranking = cost + physical.constraint_force_weight * np.minimum(use, 1e6)
    chosen, kept = previous_mode, True
    if physical is not None and physical.lift:
        lifted_ok = np.ones(len(modes), dtype=np.bool_)
        can_lift = _lift_test(geom, np.concatenate([w, phi]), physical, compiled=not settings.exhaustive)
        while admissible.any():  # the cheapest admissible mode first; the next when it cannot lift
            candidate = _least_cost_mode(modes, ranking, admissible, previous_mode)
            index = modes.index_of(candidate)
            if can_lift(modes.by_number(candidate).grounded):
                chosen, kept = candidate, False
                break
            lifted_ok[index] = False
            admissible[index] = False  # this function's own array (every step above made a new one)
    elif admissible.any():
        chosen, kept = _least_cost_mode(modes, ranking, admissible, previous_mode), False
    return SelectionResult(
        t=t_k,
        chosen=chosen,
        previous=previous_mode,
        kept_because_none_admissible=kept,
        predicted_cost=cost,
        cog_before_after_ok=cond7,
        cog_in_polygon_ok=cond8,
        nonsingular_ok=cond9,
        min_predicted_k=min_k,
        lifted_slip_ok=slip_ok,
        load_ok=load_ok,
        friction_ok=friction_ok,
        lift_ok=lifted_ok,
        friction_use=use,
    )


def _lift_test(geom: ChainGeometry, q_now: FloatArray, physical: PhysicalSettings,
               compiled: bool) -> Callable[[tuple[int, ...]], bool]:
    """The lift condition at posture ``q_now`` for a grounded set: the compiled one
    (:mod:`snake_hil.control.lift_kernel`) for the pruned search, the numpy reference
    (``physical_selection.lift_ok``) for the full search and wherever the compiled one did not settle."""
    if not compiled:
        return lambda grounded: lift_ok(geom, q_now, grounded, physical)
    from snake_hil.control import lift_kernel

    lift_kernel.compile_lift_kernel()
    theta = np.cumsum(q_now[2:])
    c, s = np.cos(theta), np.sin(theta)
    x, y = float(q_now[0]), float(q_now[1])
    geometric = physical.pitch_pattern == "geometric"

    def test(grounded: tuple[int, ...]) -> bool:
        flags = np.zeros(geom.n - 1, dtype=np.bool_)
        flags[[link - 2 for link in grounded]] = True
        clearance, torque, solved = lift_kernel.lift_check(
            x, y, c, s, flags, float(geom.link_length), float(geom.l_f), float(geom.l_g), float(geom.l_w),
            float(physical.epsilon), geometric, float(physical.pitch_tolerance), float(physical.link_mass))
        if not solved:
            return lift_ok(geom, q_now, grounded, physical)
        return bool(clearance >= physical.min_lift_height and torque <= physical.max_lift_torque)

    return test


def _forces_check(geom: ChainGeometry, reference: Reference, modes: ModeSet, t_k: float, w: FloatArray,
                  phi: FloatArray, admissible: NDArray[np.bool_], settings: SelectionSettings,
                  physical: PhysicalSettings,
                  ) -> tuple[NDArray[np.bool_] | None, NDArray[np.bool_] | None, FloatArray]:
    """Load and friction of the modes that passed the other conditions, from their numpy predictions
    (the full search's reference): (load ok, friction ok -- None for a condition that is off --,
    friction use, NaN where not evaluated), each over every mode."""
    count = len(modes)
    load_ok = np.ones(count, dtype=np.bool_)
    friction_ok = np.ones(count, dtype=np.bool_)
    use = np.full(count, np.nan)
    admitted = np.flatnonzero(admissible)
    for start in range(0, len(admitted), FORCE_CHECK_CHUNK):  # in chunks: memory O(chunk), not O(modes)
        todo = admitted[start : start + FORCE_CHECK_CHUNK]
        masks = modes.masks[todo]
        _, q_hat, _, _, _ = predict_modes(geom, reference, masks, t_k, w, phi, settings)
        motion, _ = node_motion(geom, reference, masks, t_k, w, q_hat, settings)
        least_load, most_use = loads_and_friction(geom, motion, physical)
        use[todo] = most_use
        if physical.min_link_load is not None:
            load_ok[todo] = least_load >= physical.min_link_load
        if physical.max_friction_use is not None:
            friction_ok[todo] = most_use <= physical.max_friction_use
    return (load_ok if physical.min_link_load is not None else None,
            friction_ok if physical.max_friction_use is not None else None, use)


#: modes whose load and friction one batch evaluates
FORCE_CHECK_CHUNK = 512
