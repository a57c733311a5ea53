"""Mode selection of the paper, eq. (11) subject to conditions (7), (8) and (9).

At a switching time t_k every candidate mode is predicted over [t_k, t_k + Delta T]: the head
follows the solution of (5), ``w_hat(t) = w_d(t) + e(t_k) exp(-K (t - t_k))``, and the joints
integrate the input (3) of that mode (classical RK4 with step ``prediction_dt``). A mode is
admissible when

- (7) the CoG at t_k lies strictly inside the support polygon of the links grounded both before
  and after the switch,
- (8) the predicted CoG lies strictly inside the mode's polygon at every prediction sample in
  [t_k, t_k + Delta T), and
- (9) k = det(A^T A) > c_s at every such sample.

Among admissible modes the one with the least predicted V(t_k + Delta T) = |f| is chosen. Costs
within ``COST_TIE_TOLERANCE`` of the least are ties, so that round-off never decides: a tie
keeps the current mode if it is among them, else goes to the lowest mode number. All modes are
predicted at once as one batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from snake_hil.control.joint_input import head_command, joint_input_from_rows, redundancy_velocity
from snake_hil.model.constraints import constraint_rows_from_headings, masked_k
from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray
from snake_hil.model.modes import ModeSet
from snake_hil.model.support import inside_support_batch
from snake_hil.reference.placement import ReferenceTable


@dataclass(frozen=True)
class SelectionSettings:
    """Parameters of one mode-selection decision."""

    k: float
    k_r: float
    horizon: float
    prediction_dt: float
    c_s: float


@dataclass(frozen=True)
class SelectionResult:
    """Outcome of one decision; arrays are indexed like the mode set."""

    t: float
    chosen: int  # mode number
    previous: int  # mode number before the decision
    kept_because_none_admissible: bool
    predicted_cost: FloatArray  # V_hat(t_k + Delta T) per mode
    cog_before_after_ok: NDArray[np.bool_]  # condition (7)
    cog_in_polygon_ok: NDArray[np.bool_]  # condition (8)
    nonsingular_ok: NDArray[np.bool_]  # condition (9)
    min_predicted_k: FloatArray

    @property
    def admissible(self) -> NDArray[np.bool_]:
        out: NDArray[np.bool_] = self.cog_before_after_ok & self.cog_in_polygon_ok & self.nonsingular_ok
        return out

    def rejection_counts(self) -> dict[str, int]:
        """How many modes each condition rejected (a mode can fail several)."""
        return {
            "cond7_cog_common_polygon": int((~self.cog_before_after_ok).sum()),
            "cond8_cog_predicted_polygon": int((~self.cog_in_polygon_ok).sum()),
            "cond9_singular": int((~self.nonsingular_ok).sum()),
        }


def prediction_times(t_k: float, settings: SelectionSettings, t_limit: float) -> FloatArray:
    """Sample times t_k, t_k + h, .., t_k + Delta T (the horizon is cut at ``t_limit``)."""
    horizon = min(settings.horizon, t_limit - t_k)
    steps = max(1, int(round(horizon / settings.prediction_dt)))
    out: FloatArray = t_k + np.linspace(0.0, horizon, steps + 1)
    return out


def predict_modes(
    geom: ChainGeometry,
    reference: ReferenceTable,
    masks: FloatArray,
    t_k: float,
    w: FloatArray,
    phi: FloatArray,
    settings: SelectionSettings,
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_], FloatArray]:
    """Predict every mode of ``masks`` (M, n - 1) from (w, phi) at t_k.

    Returns ``(times, q_hat, k_hat, inside_hat, cost)`` with q_hat (S, M, n + 2) at the S sample
    times, k_hat and inside_hat (S, M), and cost (M,) = |f| at the last sample.
    """
    times = prediction_times(t_k, settings, reference.t_end)
    h = float(times[1] - times[0])
    mode_count = masks.shape[0]
    e_k = w - reference.sample(t_k).w_d
    half_times = times[:-1] + 0.5 * h
    ref_nodes = reference.sample(times)
    ref_half = reference.sample(half_times)

    decay = e_k * np.exp(-settings.k * (times - t_k))[:, None]
    decay_half = e_k * np.exp(-settings.k * (half_times - t_k))[:, None]
    w_hat_nodes = ref_nodes.w_d + decay
    w_hat_half = ref_half.w_d + decay_half

    def rate(w_now: FloatArray, ref_w_d: FloatArray, ref_w_d_dot: FloatArray, ref_phi_d: FloatArray,
             ref_phi_d_dot: FloatArray, phi_now: FloatArray) -> FloatArray:
        theta = w_now[2] + np.concatenate([np.zeros((mode_count, 1)), np.cumsum(phi_now, axis=-1)], axis=-1)
        a_full, b_full = constraint_rows_from_headings(geom, theta)
        v = head_command(w_now, ref_w_d, ref_w_d_dot, settings.k)
        phi_r_dot = redundancy_velocity(phi_now, ref_phi_d, ref_phi_d_dot, settings.k_r)
        return joint_input_from_rows(a_full, b_full, masks, np.broadcast_to(v, (mode_count, 3)), phi_r_dot)

    samples = len(times)
    q_hat = np.empty((samples, mode_count, geom.n + 2))
    phi_hat = np.broadcast_to(phi, (mode_count, geom.n - 1)).copy()
    for j in range(samples):
        w_now = w_hat_nodes[j]
        q_hat[j, :, :3] = w_now
        q_hat[j, :, 3:] = phi_hat
        if j == samples - 1:
            break
        w_mid = w_hat_half[j]
        w_next = w_hat_nodes[j + 1]
        node = (ref_nodes.w_d[j], ref_nodes.w_d_dot[j], ref_nodes.phi_d[j], ref_nodes.phi_d_dot[j])
        mid = (ref_half.w_d[j], ref_half.w_d_dot[j], ref_half.phi_d[j], ref_half.phi_d_dot[j])
        nxt = (ref_nodes.w_d[j + 1], ref_nodes.w_d_dot[j + 1], ref_nodes.phi_d[j + 1], ref_nodes.phi_d_dot[j + 1])
        k1 = rate(w_now, *node, phi_hat)
        k2 = rate(w_mid, *mid, phi_hat + 0.5 * h * k1)
        k3 = rate(w_mid, *mid, phi_hat + 0.5 * h * k2)
        k4 = rate(w_next, *nxt, phi_hat + h * k3)
        phi_hat = phi_hat + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)

    pose = ChainPose(geom, q_hat)
    a_all, _ = constraint_rows_from_headings(geom, pose.theta)
    sample_masks = np.broadcast_to(masks, a_all.shape[:-1])
    k_hat = masked_k(a_all, sample_masks)
    inside_hat = inside_support_batch(pose.body_cog, pose.contacts, sample_masks)
    errors = np.linalg.norm(pose.anterior[-1] - ref_nodes.points_d[-1], axis=-1)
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


def select_mode(
    geom: ChainGeometry,
    reference: ReferenceTable,
    modes: ModeSet,
    t_k: float,
    w: FloatArray,
    phi: FloatArray,
    previous_mask: FloatArray,
    previous_mode: int,
    settings: SelectionSettings,
) -> SelectionResult:
    """One decision of eq. (11) over every mode of ``modes``."""
    masks = modes.masks
    _, _, k_hat, inside_hat, cost = predict_modes(geom, reference, masks, t_k, w, phi, settings)
    pose_now = ChainPose(geom, np.concatenate([w, phi]))
    common = masks * previous_mask[None, :]
    cond7 = inside_support_batch(
        np.broadcast_to(pose_now.body_cog, (len(modes), 2)),
        np.broadcast_to(pose_now.contacts, (len(modes), geom.n - 1, 2, 2)),
        common,
    )
    cond8 = inside_hat[:-1].all(axis=0)
    cond9 = (k_hat[:-1] > settings.c_s).all(axis=0)
    admissible = cond7 & cond8 & cond9
    if admissible.any():
        chosen = _least_cost_mode(modes, cost, admissible, previous_mode)
        kept = False
    else:
        chosen = previous_mode
        kept = True
    return SelectionResult(
        t=t_k,
        chosen=chosen,
        previous=previous_mode,
        kept_because_none_admissible=kept,
        predicted_cost=cost,
        cog_before_after_ok=cond7,
        cog_in_polygon_ok=cond8,
        nonsingular_ok=cond9,
        min_predicted_k=k_hat[:-1].min(axis=0),
    )
