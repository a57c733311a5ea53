"""Desired posture on a path: head pose w_d and joint angles phi_d with every joint on the path.

Given the head's arc length s_1 on the path, the joints are placed behind it on chord length:
s_{i+1} < s_i is the nearest arc length with |c(s_i) - c(s_{i+1})| = L, bracketed outwards and
then solved by Newton's method safeguarded by bisection. Points
1..n are the tracked points (head tip, yaw joints J_1..J_{n-1}); point n + 1 is the tail tip
J_n, placed too so that the last link (and so phi_{n-1}) lies on the path.

Time derivatives follow from differentiating the chord constraints: with d = c_i - c_{i+1},
``s_{i+1}_dot = s_i_dot (d . t_i) / (d . t_{i+1})``. The paper precomputes these values offline
as a look-up table at every sampling time; :class:`ReferenceTable` does the same and
interpolates between samples (cubic Hermite with the exact derivatives).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from snake_hil.model.geometry import FloatArray
from snake_hil.reference.paths import ArcLengthPath, PlacementError

__all__ = [
    "DesiredPosture", "PlacementError", "Reference", "ReferenceSample", "ReferenceTable", "desired_posture",
    "minimum_head_arc",
    "next_point", "place_on_path", "posture_from_arcs", "reference_table",
]

_BRACKET_FIRST_STEP = 1.0 / 64  # first outward bracket step, in units of L (doubles each time)
_BRACKET_MAX = 6.0  # give up beyond this many L of arc per link
_BISECTION_TOLERANCE = 1e-13  # [m] last correction of the arc length at convergence
_MAX_CHORD_ITERATIONS = 200  # safeguarded Newton; bisection alone would need ~40 steps


def place_on_path(path: ArcLengthPath, s_head: FloatArray, n: int, link_length: float) -> FloatArray:
    """Arc lengths of the n + 1 body points behind heads at ``s_head`` (shape (T,)) -> (T, n + 1)."""
    s_head = np.atleast_1d(np.asarray(s_head, dtype=float))
    out = np.empty((len(s_head), n + 1))
    out[:, 0] = s_head
    for i in range(n):
        out[:, i + 1] = next_point(path, out[:, i], link_length, i + 2)
    return out


def minimum_head_arc(path: ArcLengthPath, n: int, link_length: float) -> float:
    """The least head arc length at which the whole body (n links) fits on the path behind it."""
    s = np.array([path.s_min])
    for i in range(n):
        s = next_point(path, s, link_length, i + 2, direction=1.0)
    return float(s[0]) + 1e-9


def _chord(
    path: ArcLengthPath, s_from: FloatArray, anchor: FloatArray, delta: FloatArray, direction: float
) -> FloatArray:
    out: FloatArray = np.linalg.norm(path.position(s_from + direction * delta) - anchor, axis=-1)
    return out


def next_point(
    path: ArcLengthPath, s_from: FloatArray, length: float, point_number: int, direction: float = -1.0
) -> FloatArray:
    """Nearest arc length behind (direction -1) or ahead (+1) of ``s_from`` at chord ``length``."""
    anchor = path.position(s_from)
    available = (s_from - path.s_min) if direction < 0 else (path.s_max - s_from)
    if np.any(available < length):
        _off_path(path, s_from + direction * length, direction)
    lo = np.full_like(s_from, length)  # chord <= arc length, so chord(L) <= L
    hi = np.full_like(s_from, np.nan)
    # the chord falls short of the arc by ~L^3 kappa^2 / 24: bracket outwards with a doubling step
    step = _BRACKET_FIRST_STEP * length
    while np.isnan(hi).any():
        delta = length + step
        if delta > _BRACKET_MAX * length:
            raise PlacementError(
                f"no chord of length {length} m from point {point_number - 1} along the path "
                f"within {_BRACKET_MAX} link lengths of arc (the path is too tightly curved)"
            )
        open_ = np.flatnonzero(np.isnan(hi))
        step_to = np.minimum(delta, available[open_])
        reached = _chord(path, s_from[open_], anchor[open_], step_to, direction) >= length
        exhausted = ~reached & (step_to >= available[open_])
        if exhausted.any():
            _off_path(path, s_from[open_][exhausted] + direction * delta, direction)
        hi[open_[reached]] = step_to[reached]
        lo[open_[~reached]] = step_to[~reached]
        step *= 2.0
    return s_from + direction * _solve_chord(path, s_from, anchor, lo, hi, length, direction)


def _solve_chord(path: ArcLengthPath, s_from: FloatArray, anchor: FloatArray, lo: FloatArray, hi: FloatArray,
                 length: float, direction: float) -> FloatArray:
    """The arc offset in [lo, hi] at which the chord from ``anchor`` equals ``length``.

    The chord is below ``length`` at ``lo`` and not below it at ``hi``. Newton's method on the
    interpolant, safeguarded: a step that leaves the current bracket is replaced by bisection, and
    every evaluation narrows the bracket, so it converges wherever bisection would -- in a handful
    of iterations instead of the ~40 that bisection to ``_BISECTION_TOLERANCE`` takes.
    """
    delta = 0.5 * (lo + hi)
    for _ in range(_MAX_CHORD_ITERATIONS):
        position, derivative = path.position_and_derivative(s_from + direction * delta)
        offset = position - anchor
        chord = np.hypot(offset[..., 0], offset[..., 1])
        longer = chord >= length
        hi = np.where(longer, delta, hi)
        lo = np.where(longer, lo, delta)
        slope = direction * (offset * derivative).sum(axis=-1) / chord  # d chord / d delta
        with np.errstate(divide="ignore", invalid="ignore"):
            newton = delta - (chord - length) / slope
        inside = (newton >= lo) & (newton <= hi)
        step = np.where(inside, newton, 0.5 * (lo + hi)) - delta
        delta = delta + step
        if float(np.max(np.abs(step))) <= _BISECTION_TOLERANCE:
            break
    else:
        raise PlacementError(f"chord of length {length} m did not converge within {_MAX_CHORD_ITERATIONS} iterations")
    return delta


def _off_path(path: ArcLengthPath, needed: FloatArray, direction: float) -> None:
    if direction < 0:
        raise PlacementError(
            f"the body runs off the start of the path (needs arc length below {float(np.min(needed)):.4f} m, "
            f"path starts at {path.s_min:.4f} m); extend the path behind the head"
        )
    raise PlacementError(
        f"the body does not fit on the path (needs arc length beyond {float(np.max(needed)):.4f} m, "
        f"path ends at {path.s_max:.4f} m)"
    )


@dataclass(frozen=True)
class DesiredPosture:
    """Desired state at given times; arrays have leading shape (T,)."""

    t: FloatArray
    w_d: FloatArray  # (T, 3) x_hd, y_hd, theta_hd
    w_d_dot: FloatArray  # (T, 3)
    phi_d: FloatArray  # (T, n - 1)
    phi_d_dot: FloatArray  # (T, n - 1)
    points_d: FloatArray  # (T, n, 2) desired tracked points p_id (on the path)
    points_d_dot: FloatArray  # (T, n, 2)
    arc: FloatArray  # (T, n + 1) arc lengths of head, joints and tail tip

    @property
    def q_d(self) -> FloatArray:
        """Desired generalised coordinates [w_d, phi_d], shape (T, n + 2)."""
        return np.concatenate([self.w_d, self.phi_d], axis=-1)


def desired_posture(
    path: ArcLengthPath, t: FloatArray, s_head: FloatArray, s_head_dot: FloatArray, n: int, link_length: float
) -> DesiredPosture:
    """theta_hd, phi_d and their derivatives with every body point on the path (bisection)."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    return posture_from_arcs(path, t, place_on_path(path, s_head, n, link_length), s_head_dot, n, link_length)


def posture_from_arcs(
    path: ArcLengthPath, t: FloatArray, arc: FloatArray, s_head_dot: FloatArray, n: int, link_length: float
) -> DesiredPosture:
    """The desired posture from the body points' arc lengths ``arc`` (T, n + 1) on ``path`` (headings
    unwrapped along the T rows)."""
    pts = path.position(arc)  # (T, n+1, 2)
    tan = path.tangent(arc)
    arc_dot = np.empty_like(arc)
    arc_dot[:, 0] = np.broadcast_to(s_head_dot, t.shape)
    for i in range(n):
        d = pts[:, i] - pts[:, i + 1]
        num = np.einsum("tj,tj->t", d, tan[:, i])
        den = np.einsum("tj,tj->t", d, tan[:, i + 1])
        arc_dot[:, i + 1] = arc_dot[:, i] * num / den
    velocity = tan * arc_dot[..., None]
    e = (pts[:, :-1] - pts[:, 1:]) / link_length
    e_dot = (velocity[:, :-1] - velocity[:, 1:]) / link_length
    theta = np.unwrap(np.arctan2(e[..., 1], e[..., 0]), axis=0)
    theta_dot = e[..., 0] * e_dot[..., 1] - e[..., 1] * e_dot[..., 0]
    phi = np.diff(theta, axis=-1)
    phi = (phi + np.pi) % (2 * np.pi) - np.pi
    w_d = np.concatenate([pts[:, 0], theta[:, :1]], axis=-1)
    w_d_dot = np.concatenate([velocity[:, 0], theta_dot[:, :1]], axis=-1)
    return DesiredPosture(
        t, w_d, w_d_dot, phi, np.diff(theta_dot, axis=-1), pts[:, :n], velocity[:, :n], arc
    )


@dataclass(frozen=True)
class ReferenceSample:
    """The reference at one or more times (leading shape of ``t``)."""

    w_d: FloatArray
    w_d_dot: FloatArray
    phi_d: FloatArray
    phi_d_dot: FloatArray
    points_d: FloatArray  # (..., n, 2) desired tracked points

    @property
    def q_d(self) -> FloatArray:
        return np.concatenate([self.w_d, self.phi_d], axis=-1)


class Reference(Protocol):
    """What the controller reads of a reference: :class:`ReferenceTable` (offline) or
    :class:`~snake_hil.reference.online.OnlineReference`."""

    #: the last time the reference covers (a mode prediction's horizon is cut there) [s]
    t_end: float

    @property
    def n_joints(self) -> int: ...

    @property
    def start_arcs(self) -> FloatArray: ...

    def sample(self, t: float | FloatArray) -> ReferenceSample: ...


class ReferenceTable:
    """Look-up table of the desired posture at every sampling time, interpolated in between.

    Built once before a run (the paper's offline bisection). ``sample(t)`` returns the stored
    row at a sampling time and a cubic Hermite interpolation (with the stored derivatives)
    between them; times outside the table raise, so a run never silently extrapolates.
    """

    def __init__(self, posture: DesiredPosture) -> None:
        if len(posture.t) < 2 or np.any(np.diff(posture.t) <= 0):
            raise ValueError("a reference table needs at least two increasing times")
        self.posture = posture
        self.t0 = float(posture.t[0])
        self.t_end = float(posture.t[-1])
        count = len(posture.t)
        self._n = posture.points_d.shape[1]
        self._values = np.concatenate(
            [posture.w_d, posture.phi_d, posture.points_d.reshape(count, -1)], axis=-1
        )
        self._rates = np.concatenate(
            [posture.w_d_dot, posture.phi_d_dot, posture.points_d_dot.reshape(count, -1)], axis=-1
        )
        steps = np.diff(posture.t)
        uniform = np.allclose(steps, steps[0], rtol=1e-9, atol=0.0)
        self._uniform_dt: float | None = float(steps[0]) if uniform else None

    @property
    def n_joints(self) -> int:
        return int(self.posture.phi_d.shape[-1])

    @property
    def start_arcs(self) -> FloatArray:
        """Arc lengths of head, joints and tail tip at the first row (t = 0)."""
        out: FloatArray = self.posture.arc[0]
        return out

    def _split(self, value: FloatArray, rate: FloatArray) -> ReferenceSample:
        n = self._n
        lead = value.shape[:-1]
        return ReferenceSample(
            value[..., :3], rate[..., :3], value[..., 3 : n + 2], rate[..., 3 : n + 2],
            value[..., n + 2 :].reshape((*lead, n, 2)),
        )

    def sample(self, t: float | FloatArray) -> ReferenceSample:
        times = self.posture.t
        t_arr = np.asarray(t, dtype=float)
        if t_arr.ndim == 0 and self._uniform_dt is not None:
            node = (float(t_arr) - self.t0) / self._uniform_dt
            index = round(node)
            if abs(node - index) < 1e-9 and 0 <= index < len(times):
                return self._split(self._values[index], self._rates[index])
        if np.any(t_arr < self.t0 - 1e-9) or np.any(t_arr > self.t_end + 1e-9):
            raise ValueError(f"time {t} s is outside the reference table [{self.t0}, {self.t_end}] s")
        k = np.clip(np.searchsorted(times, t_arr, side="right") - 1, 0, len(times) - 2)
        h = times[k + 1] - times[k]
        u = ((t_arr - times[k]) / h)[..., None]
        hh = h[..., None]
        y0, y1 = self._values[k], self._values[k + 1]
        m0, m1 = self._rates[k], self._rates[k + 1]
        u2, u3 = u * u, u * u * u
        value = (
            (2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * hh * m0 + (-2 * u3 + 3 * u2) * y1 + (u3 - u2) * hh * m1
        )
        rate = (1 - u) * m0 + u * m1
        return self._split(value, rate)


def reference_table(
    path: ArcLengthPath, n: int, link_length: float, s_start: float, speed: float, t_end: float, dt: float
) -> ReferenceTable:
    """Table for a head moving along ``path`` at constant ``speed`` from arc length ``s_start``."""
    if not dt > 0 or not t_end > 0:
        raise ValueError(f"reference table needs dt > 0 and t_end > 0, got dt={dt}, t_end={t_end}")
    count = int(np.ceil(t_end / dt - 1e-9))
    t = dt * np.arange(count + 1, dtype=np.float64)
    s_head = np.asarray(s_start + speed * t, dtype=np.float64)
    if s_start > path.s_max:
        raise PlacementError(
            f"the head starts beyond the end of the path: head arc length {s_start:.4f} m at t = 0, "
            f"the path ends at {path.s_max:.4f} m; give a smaller head start or a longer path"
        )
    if s_head[-1] > path.s_max:
        raise PlacementError(
            f"the head leaves the end of the path at t = {(path.s_max - s_start) / speed:.2f} s, before the "
            f"reference ends at t = {float(t[-1]):.2f} s (path ends at arc length {path.s_max:.4f} m); "
            "shorten the run, start the head earlier on the path or make the path longer"
        )
    return ReferenceTable(desired_posture(path, t, s_head, np.full_like(t, speed), n, link_length))
