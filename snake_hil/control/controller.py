"""The paper's path-tracking controller: joint input (3)+(6) and mode selection (11).

The controller is a pure function of time and measurements plus its switching state: each call
to :meth:`PathTrackingController.step` takes ``t`` and the measured ``(w, phi)`` and returns the
joint velocity command u, the mode sigma and diagnostics. It does not integrate any plant and
never reads a clock.

When a decision is computed (``[controller] decision``):

- at the switching time (the paper, and every virtual-clock run): at t_k, from the state
  measured at t_k; the step returns when the decision is made.
- ahead (real time): at the tick ``decision_lead`` before t_k the controller predicts the state
  at t_k with the kinematic model -- the model mode selection predicts with, under the mode in
  force and this control law, tick by tick as the loop will command it -- and hands the decision
  for t_k to a worker thread. The step at t_k applies its result. The paper's timing is kept:
  the mode still changes at t_k, chosen by eq. (11) from a state at t_k over [t_k, t_k + Delta T];
  only the last ``decision_lead`` seconds before t_k are predicted instead of measured. The
  event records the state measured at t_k - lead, the predicted and the measured state at t_k.
  A decision not finished by t_k is applied at the first tick after it finishes (``late_ticks``);
  the loop never waits. The one at t_0 = 0 has no past: :meth:`begin` makes it from the state
  measured before the clock starts (the robot is at rest), else the first step makes it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from snake_hil.config import ConfigError
from snake_hil.control.joint_input import head_command, redundancy_velocity
from snake_hil.control.mode_selection import SelectionResult, SelectionSettings, compile_selection_kernel, select_mode
from snake_hil.model.geometry import ChainGeometry, FloatArray
from snake_hil.model.kernels import TickKernels
from snake_hil.model.modes import ModeSet, grounded_mask
from snake_hil.reference.placement import Reference, ReferenceSample
from snake_hil.scenario.sections import ControllerConfig, PitchConfig

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """What one controller step returns."""

    u: FloatArray  # yaw joint velocity command (n - 1,) [rad/s]
    sigma: int  # mode number in force
    grounded: tuple[int, ...]
    mask: FloatArray  # grounded mask over links 2..n (n - 1,)
    w_d: FloatArray
    phi_d: FloatArray
    f: FloatArray  # positional error of each tracked point (n,) [m]
    d: float  # CoG margin in the current support polygon [m]
    k: float  # det(A_sigma^T A_sigma)
    selection: SelectionResult | None = field(default=None)
    #: how a decision made "ahead" was made (None for decisions at the switching time)
    decision: AheadDecision | None = field(default=None)


@dataclass(frozen=True)
class AheadDecision:
    """Where a decision computed ahead of its switching time came from (for the event log)."""

    t_k: float  # the switching time it is for
    started_t: float  # the tick whose measured state it was predicted from
    w_measured: FloatArray  # the state measured at started_t
    phi_measured: FloatArray
    w_predicted: FloatArray  # ... predicted to t_k by the kinematic model
    phi_predicted: FloatArray
    compute_s: float  # the worker's wall time for the decision
    #: ticks after t_k at which it was applied (0: on time)
    late_ticks: int = 0
    #: what ``decide_ahead``'s ``prepare`` made of the result in the worker (None without one)
    prepared: Any = None
    w_at_t_k: FloatArray | None = None  # the state measured at the tick it was applied
    phi_at_t_k: FloatArray | None = None

    def record(self) -> dict[str, Any]:
        """The event fields: the states, the prediction error at t_k and the timing."""
        def rounded(values: FloatArray) -> list[float]:
            return [round(float(v), 9) for v in values]

        out: dict[str, Any] = {
            "decided": "ahead",
            "started_t": round(self.started_t, 9),
            "compute_ms": round(self.compute_s * 1e3, 3),
            "late_ticks": self.late_ticks,
            "w_measured": rounded(self.w_measured),
            "phi_measured": rounded(self.phi_measured),
            "w_predicted": rounded(self.w_predicted),
            "phi_predicted": rounded(self.phi_predicted),
        }
        if self.w_at_t_k is not None and self.phi_at_t_k is not None:
            out["prediction_error"] = {
                "head_m": round(float(np.hypot(*(self.w_at_t_k[:2] - self.w_predicted[:2]))), 9),
                "theta_h_rad": round(float(abs(self.w_at_t_k[2] - self.w_predicted[2])), 9),
                "phi_max_rad": round(float(np.abs(self.phi_at_t_k - self.phi_predicted).max()), 9),
            }
        return out


@dataclass
class _Pending:
    t_k: float
    future: Future[tuple[SelectionResult, float, Any]]
    started_t: float
    w: FloatArray
    phi: FloatArray
    w_predicted: FloatArray
    phi_predicted: FloatArray


#: the decision worker's nice increment: the loop, and a plant process on the same machine, go first
DECISION_NICENESS = 10
#: ``decision_lead = "auto"``: decisions timed before the clock starts, the lead's multiple of the
#: slowest, the periods added and the least lead [s]; on a virtual clock the lead is fixed [s]
AUTO_LEAD_PROBES = 3
AUTO_LEAD_MARGIN = 2.5
AUTO_LEAD_PERIODS = 2
AUTO_LEAD_FLOOR = 0.1
VIRTUAL_CLOCK_LEAD = 0.2


def _yield_to_the_loop() -> None:
    """Lower the calling thread's CPU priority (Linux: threads have their own nice value)."""
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), DECISION_NICENESS)
    except (AttributeError, OSError):  # another OS, or not allowed: the worker runs at the loop's priority
        log.debug("could not lower the decision worker's priority")


class PathTrackingController:
    """Joint input and mode switching for one run against a fixed reference table."""

    def __init__(self, geom: ChainGeometry, config: ControllerConfig, reference: Reference,
                 pitch: PitchConfig | None = None) -> None:
        """``pitch``: the run's pitch settings, whose set-point pattern the physical selection's lift
        condition checks (default: Table I)."""
        if reference.n_joints != geom.n - 1:
            raise ValueError(f"reference has {reference.n_joints} joints, robot has {geom.n - 1}")
        self.geom = geom
        self.config = config
        self.reference = reference
        self.modes = ModeSet.for_robot(geom.n, config.lift_limit)
        full = ModeSet.for_robot(geom.n)
        for label, number in (("fixed_mode", config.fixed_mode), ("initial_mode", config.initial_mode)):
            try:
                full.by_number(number)
            except KeyError:
                raise ConfigError(label, number, f"no such mode for n={geom.n} (modes 1..{len(full)})") from None
        self._all_modes = full
        self._kernels = TickKernels(geom)
        start = config.start_mode
        self._selection = SelectionSettings.from_config(config, pitch)
        self._next_switch = 0.0
        self._lead_ticks = 0  # 0: decisions at the switching time
        #: ``decision_lead = "auto"`` on the wall clock: the slowest probe decision [s] (else None)
        self.lead_probe_s: float | None = None
        #: decisions handed out so far (ahead of time); with :attr:`deciding` it says which ticks
        #: a decision overlapped
        self.decisions_submitted = 0
        self._dt = 0.0
        self._worker: ThreadPoolExecutor | None = None
        self._pending: _Pending | None = None
        self._prepare: Callable[[SelectionResult], Any] | None = None
        #: degrade on faults: while True, switching times pass without a new selection
        self.hold_mode = False
        #: make_before_break: when the union of a switch's old and new grounded sets gives way to
        #: the new mode (-inf: no transition under way)
        self._union_until = -math.inf
        self._set_mode(start)

    def _set_mode(self, number: int) -> None:
        """Make mode ``number`` the chosen mode and the one in force."""
        self.sigma = number
        self._put_in_force(number)

    def _put_in_force(self, number: int) -> None:
        """The mode whose contacts are commanded and whose constraints the joint input keeps (the
        chosen mode, or the union of a make-before-break transition)."""
        self.in_force = number
        self.grounded: tuple[int, ...] = self._all_modes.by_number(number).grounded
        self._mask = grounded_mask(self.geom.n, self.grounded)

    def _switch_to(self, t: float, number: int) -> None:
        """Apply a decision at ``t``: instantly, or through the union of the old and the new
        grounded sets for ``make_time`` when the new mode grounds a link the old one lifts."""
        union = tuple(sorted(set(self.grounded) | set(self._all_modes.by_number(number).grounded)))
        self.sigma = number
        if self.config.transition == "make_before_break" and union != self.grounded:  # it lowers a link
            self._put_in_force(self._all_modes.number_of(union))
            self._union_until = t + self.config.make_time
        else:
            self._put_in_force(number)
            self._union_until = -math.inf

    @property
    def _transition_time(self) -> float:
        """How long after a switching time a transition keeps the union in force [s] (0: instant)."""
        return self.config.make_time if self.config.transition == "make_before_break" else 0.0

    def _end_transition(self, t: float) -> None:
        """The union's time is up at ``t``: the chosen mode comes into force (its lifted links rise)."""
        if t >= self._union_until - 1e-9:
            self._union_until = -math.inf
            self._put_in_force(self.sigma)

    @property
    def decides_ahead(self) -> bool:
        return self._lead_ticks > 0

    @property
    def decision_lead_s(self) -> float | None:
        """How long before each switching time its decision starts [s] (None: at the switching time)."""
        return round(self._lead_ticks * self._dt, 9) if self._lead_ticks else None

    def decide_ahead(self, control_period: float, in_worker: bool = True,
                     prepare: Callable[[SelectionResult], Any] | None = None) -> None:
        """From now on, start each decision ``decision_lead`` ahead of its switching time (see the
        module docstring): in a worker thread (the wall clock), or computed on the spot
        (``in_worker=False``: a virtual clock, which waits, so the run stays deterministic).
        ``prepare`` runs on each result in the worker too (the run loop encodes the event there,
        which takes ~100 ms at n = 16). A no-op in Case 1. :meth:`close` stops the worker."""
        if self.config.case != 2 or self._lead_ticks:
            return
        self._dt = control_period
        self._prepare = prepare
        if in_worker:
            self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="mode-decision",
                                              initializer=_yield_to_the_loop)
            # one core stays with the loop and its I/O (and a plant process on the same machine):
            # a search on every core delayed the sync reads while it ran
            self._selection = dataclasses.replace(self._selection, threads=max(1, (os.cpu_count() or 1) - 1))
            # load the compiled kernels now, not in the first tick or decision that needs them
            self._kernels.warm_up()
            if not self._selection.exhaustive:
                compile_selection_kernel()
        lead = self.config.decision_lead
        if lead == "auto":
            lead = self._measured_lead(control_period) if in_worker else VIRTUAL_CLOCK_LEAD
        assert isinstance(lead, float | int)
        self._lead_ticks = max(1, math.ceil(lead / control_period - 1e-9))

    def _measured_lead(self, control_period: float) -> float:
        """The lead of ``decision_lead = "auto"``: ``AUTO_LEAD_PROBES`` decisions made and prepared
        as the worker will (its threads), at the first switching times on the reference, each from
        every wheel grounded (condition (7) then refuses the fewest modes: the slowest decisions);
        the slowest times ``AUTO_LEAD_MARGIN`` plus ``AUTO_LEAD_PERIODS`` periods, at least
        ``AUTO_LEAD_FLOOR`` and at most two periods short of the switching period (logged when it
        had to be cut)."""
        all_grounded = np.ones(self.geom.n - 1)
        slowest = 0.0
        for probe in range(AUTO_LEAD_PROBES):
            t_k = min(probe * self.config.switch_period, self.reference.t_end)
            q = self.reference.sample(t_k).q_d
            start = time.perf_counter()
            result = select_mode(self.geom, self.reference, self.modes, t_k, q[:3], q[3:], all_grounded, 1,
                                 self._selection)
            if self._prepare is not None:
                self._prepare(result)
            slowest = max(slowest, time.perf_counter() - start)
        self.lead_probe_s = slowest
        wanted = max(AUTO_LEAD_FLOOR, AUTO_LEAD_MARGIN * slowest + AUTO_LEAD_PERIODS * control_period)
        # the next decision starts after a make-before-break transition has ended
        longest = self.config.switch_period - 2 * control_period - self._transition_time
        if wanted > longest:
            log.warning("a mode decision takes %.3f s here: the lead it needs (%.3f s) is cut to %.3f s, two "
                        "periods short of switch_period (less make_time); decisions may be applied late", slowest,
                        wanted, longest)
            return longest
        log.info("decision lead %.3f s (auto: the slowest of %d probe decisions took %.3f s)", wanted,
                 AUTO_LEAD_PROBES, slowest)
        return wanted

    @property
    def deciding(self) -> bool:
        """A decision is being computed in the worker right now."""
        return self._pending is not None and not self._pending.future.done()

    def begin(self, w: FloatArray, phi: FloatArray) -> None:
        """Make the decision for t_0 = 0 now, from a state measured before the clock starts."""
        if self.decides_ahead and self._pending is None and self._next_switch == 0.0:
            self._submit(0.0, 0.0, w, phi, w, phi, inline=True)

    def close(self) -> None:
        """Stop the decision worker (waits for a decision in progress); idempotent."""
        if self._worker is not None:
            self._worker.shutdown(wait=True, cancel_futures=True)
            self._worker = None

    def _decide(self, t_k: float, w: FloatArray, phi: FloatArray, mask: FloatArray,
                sigma: int) -> tuple[SelectionResult, float, Any]:
        start = time.perf_counter()
        result = select_mode(self.geom, self.reference, self.modes, t_k, w, phi, mask, sigma, self._selection)
        compute_s = time.perf_counter() - start
        return result, compute_s, self._prepare(result) if self._prepare is not None else None

    def _submit(self, t_k: float, started_t: float, w: FloatArray, phi: FloatArray, w_predicted: FloatArray,
                phi_predicted: FloatArray, inline: bool = False) -> None:
        w_predicted, phi_predicted = w_predicted.copy(), phi_predicted.copy()
        self.decisions_submitted += 1
        if inline or self._worker is None:
            future: Future[tuple[SelectionResult, float, Any]] = Future()
            future.set_result(self._decide(t_k, w_predicted, phi_predicted, self._mask, self.sigma))
        else:
            future = self._worker.submit(self._decide, t_k, w_predicted, phi_predicted, self._mask, self.sigma)
        self._pending = _Pending(t_k, future, started_t, w.copy(), phi.copy(), w_predicted, phi_predicted)

    def _predict(self, t: float, w: FloatArray, phi: FloatArray, u: FloatArray, steps: int) -> FloatArray:
        """The state ``steps`` control periods after ``t`` under the mode in force and this control
        law (u held over each period, as the loop commands it), by the kinematic model."""
        q = np.empty(self.geom.n + 2)
        q[:3] = w
        q[3:] = phi
        for step in range(steps):
            if step:
                u = self._outputs(t + step * self._dt, q[:3], q[3:])[0]
            q = self._kernels.step_zoh(q, u, self._mask, self._dt)
        return q

    def _take_ahead(self, t: float, w: FloatArray, phi: FloatArray) -> tuple[SelectionResult | None,
                                                                             AheadDecision | None]:
        """At or after a switching time: the decision for it if it is ready (else None: keep going)."""
        pending = self._pending
        if pending is None:  # nothing started for this switching time: t = 0 without begin()
            if t == 0.0:
                self._submit(t, t, w, phi, w, phi, inline=True)
            else:
                self._submit(t, t, w, phi, w, phi)
            pending = self._pending
            assert pending is not None
        if not pending.future.done():
            return None, None
        self._pending = None
        result, compute_s, prepared = pending.future.result()
        late = round((t - pending.t_k) / self._dt) if self._dt else 0
        return result, AheadDecision(pending.t_k, pending.started_t, pending.w, pending.phi, pending.w_predicted,
                                     pending.phi_predicted, compute_s, late, prepared, w.copy(), phi.copy())

    def _advance_switch(self, t: float) -> None:
        while self._next_switch <= t + 1e-9:
            self._next_switch += self.config.switch_period

    def _outputs(self, t: float, w: FloatArray, phi: FloatArray) -> tuple[FloatArray, FloatArray, float, float,
                                                                          ReferenceSample]:
        """(u, f, d, k) of eq. (3) in the mode in force, and the reference sample at ``t``."""
        ref = self.reference.sample(t)
        q = np.empty(self.geom.n + 2)
        q[:3] = w
        q[3:] = phi
        v = head_command(w, ref.w_d, ref.w_d_dot, self.config.k)
        phi_r_dot = redundancy_velocity(phi, ref.phi_d, ref.phi_d_dot, self.config.k_r)
        u, f, d, k = self._kernels.controller_outputs(q, self._mask, v, phi_r_dot, ref.points_d)
        return u, f, d, k, ref

    def step(self, t: float, w: FloatArray, phi: FloatArray) -> ControlOutput:
        """Control input at time ``t`` for the measured head pose ``w`` and joint angles ``phi``."""
        selection = None
        decision = None
        if self._union_until > -math.inf:
            self._end_transition(t)
        if self.config.case == 2 and t >= self._next_switch - 1e-9:
            if self.hold_mode:  # degraded: the switching time passes without a new selection
                self._pending = None
                self._advance_switch(t)
            elif self.decides_ahead:
                selection, decision = self._take_ahead(t, w, phi)
            else:
                selection = select_mode(
                    self.geom, self.reference, self.modes, t, w, phi, self._mask, self.sigma, self._selection
                )
            if selection is not None:
                if selection.kept_because_none_admissible:
                    log.info("t=%.3f s: no admissible mode, keeping mode %d (%s)", t, self.sigma,
                             selection.rejection_counts())
                if selection.chosen != self.sigma:
                    self._switch_to(t, selection.chosen)
                self._advance_switch(t)
        u, f, d, k, ref = self._outputs(t, w, phi)
        if self.decides_ahead and self._pending is None and self.config.case == 2:
            ticks_to_switch = round((self._next_switch - t) / self._dt)
            if ticks_to_switch <= self._lead_ticks:
                predicted = self._predict(t, w, phi, u, ticks_to_switch)
                self._submit(self._next_switch, t, w, phi, predicted[:3], predicted[3:])
        return ControlOutput(
            u=u,
            sigma=self.in_force,
            grounded=self.grounded,
            mask=self._mask,
            w_d=ref.w_d,
            phi_d=ref.phi_d,
            f=f,
            d=d,
            k=k,
            selection=selection,
            decision=decision,
        )
