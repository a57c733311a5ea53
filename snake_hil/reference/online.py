"""The reference computed while running: the desired posture from the head path known so far.

The paper builds phi_d offline as a look-up table and notes that this "is not applicable" when the
head's trajectory changes during the run. Here the same placement rule (every tracked point on the
path at chord distance L behind the one before, :mod:`snake_hil.reference.placement`) is applied
each tick to the path as it is known at that tick:

- :class:`GrowingPath` is a path whose end grows: nodes (s, point, unit tangent) appended in
  increasing s, the same cubic Hermite interpolation between nodes as
  :class:`~snake_hil.reference.paths.ArcLengthPath` (so a path given node by node online is the
  same curve as the table's). Points streamed live become nodes at chord-length spacing, with
  tangents from their neighbours; only the last interval changes when a point arrives.
- :class:`IncrementalPlacement` places the body behind the head tick by tick, each chord solved by
  Newton's method from the previous tick's solution (the joints move a fraction of a millimetre per
  tick), falling back to the offline bracketing solver when Newton does not converge. It follows
  the same root as the offline solver as long as that root moves continuously.
- :class:`OnlineReference` has the :class:`~snake_hil.reference.placement.ReferenceTable`
  interface the controller uses (``sample``, ``t_end``, ``n_joints``). Where the head will be is a
  :class:`HeadSchedule`: at constant speed on a path known in advance, or through timed points.

What the mode selection's prediction over Delta T uses online (Case 1 needs none): the path as
announced so far, and where the head would run past its end within the horizon, the path continued
straight along its last tangent with the head at the schedule's last speed
(:meth:`HeadSchedule.predicted`). Nothing of the future is assumed beyond that extrapolation.
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from snake_hil.model.geometry import FloatArray
from snake_hil.reference.paths import ArcLengthPath, HermiteEvaluation, PlacementError, check_arc_range
from snake_hil.reference.placement import (
    DesiredPosture,
    ReferenceSample,
    next_point,
    place_on_path,
    posture_from_arcs,
)

#: Newton iterations of one incremental chord before the bracketing solver takes over
_NEWTON_ITERATIONS = 12
#: how much further than the head's predicted arc the straight continuation reaches [m]
_EXTENSION_MARGIN = 1e-3
#: last Newton correction at convergence [m] (the offline solver's tolerance)
_NEWTON_TOLERANCE = 1e-13


class HeadSchedule(Protocol):
    """Where the head is on the path at time t: arc length and its rate."""

    def at(self, t: float) -> tuple[float, float]:
        """(s, ds/dt) at ``t`` as the run uses it (the head waits at the end of what is known)."""
        ...

    def predicted(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(s, ds/dt) at future times, extrapolated at the last speed beyond what is known."""
        ...


@dataclass(frozen=True)
class ConstantSpeed:
    """The head at s_start + speed t: the paper's schedule (a path known in advance)."""

    s_start: float
    speed: float

    def at(self, t: float) -> tuple[float, float]:
        return self.s_start + self.speed * t, self.speed

    def predicted(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t, dtype=float)
        return self.s_start + self.speed * t, np.full_like(t, self.speed)


class TimedPoints:
    """The head through knots (t_j, s_j), linearly in time between them; before the first knot it
    waits at the first, after the last at the last (:meth:`at`); :meth:`predicted` goes on at the
    last interval's speed instead, unless the head is already waiting when the prediction starts."""

    def __init__(self, t0: float, s0: float) -> None:
        self.times = [t0]
        self.arcs = [s0]
        #: held while a knot is added and while :meth:`predicted` copies the knots (it runs in the
        #: mode decision's worker thread while the loop thread adds knots)
        self.lock = threading.Lock()

    def add(self, t: float, s: float) -> None:
        with self.lock:
            if t <= self.times[-1] or s < self.arcs[-1]:
                raise ValueError(f"knots must increase: ({t}, {s}) after ({self.times[-1]}, {self.arcs[-1]})")
            self.times.append(t)
            self.arcs.append(s)

    def at(self, t: float) -> tuple[float, float]:
        times = self.times
        if t <= times[0]:
            return self.arcs[0], 0.0
        if t >= times[-1]:
            return self.arcs[-1], 0.0
        k = bisect.bisect_right(times, t) - 1
        rate = (self.arcs[k + 1] - self.arcs[k]) / (times[k + 1] - times[k])
        return self.arcs[k] + rate * (t - times[k]), rate

    def predicted(self, t: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = np.asarray(t, dtype=float)
        with self.lock:  # one consistent copy of the knots
            times, arcs = np.array(self.times), np.array(self.arcs)
        s = np.interp(t, times, arcs)
        if len(times) > 1:
            rates = np.diff(arcs) / np.diff(times)
            k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(rates) - 1)
            rate = np.where(t < times[0], 0.0, rates[k])
            last = float(rates[-1])
        else:
            rate, last = np.zeros_like(t), 0.0
        # from the last knot on, the head goes on at its last speed -- unless it is already
        # waiting there when the prediction starts
        if not (t.size and float(np.min(t)) < times[-1]):
            last = 0.0
        beyond = t >= times[-1]
        s = np.where(beyond, arcs[-1] + last * (t - times[-1]), s)
        rate = np.where(beyond, last, rate)
        return s, rate


class GrowingPath(HermiteEvaluation):
    """A planar path whose end grows, evaluated like :class:`ArcLengthPath` (cubic Hermite between
    nodes with their unit tangents, the same evaluation methods, so the offline placement works on
    it), plus a scalar evaluation for the per-tick placement."""

    def __init__(self, s: FloatArray, points: FloatArray, tangents: FloatArray) -> None:
        s = np.asarray(s, dtype=float)
        if s.ndim != 1 or len(s) < 2 or np.any(np.diff(s) <= 0):
            raise ValueError("a path needs at least two nodes in increasing arc length")
        capacity = max(64, 2 * len(s))
        self._s = np.empty(capacity)
        self._points = np.empty((capacity, 2))
        self._tangents = np.empty((capacity, 2))
        self._coefficients = np.empty((capacity - 1, 4, 2))
        self._count = 0
        #: per interval (s_k, h_k, 8 coefficients): the scalar evaluation's copy
        self._scalar: list[tuple[float, ...]] = []
        self._s_list: list[float] = []
        #: held while the path grows and while :meth:`extended` copies it (a mode decision computed
        #: in a worker thread copies the path the loop thread extends; the schedule has its own)
        self.lock = threading.Lock()
        for node in range(len(s)):
            self.append(float(s[node]), points[node], tangents[node])

    @classmethod
    def from_path(cls, path: ArcLengthPath, s_to: float | None = None) -> GrowingPath:
        """The nodes of ``path`` up to arc length ``s_to`` (all of them by default)."""
        last = len(path.s_nodes) if s_to is None else int(np.searchsorted(path.s_nodes, s_to, side="right"))
        last = max(last, 2)
        return cls(path.s_nodes[:last], path.points[:last], path.tangents[:last])

    def __len__(self) -> int:
        return self._count

    @property
    def s_min(self) -> float:
        return float(self._s[0])

    @property
    def s_max(self) -> float:
        return float(self._s[self._count - 1])

    @property
    def s_nodes(self) -> FloatArray:
        return self._s[: self._count]

    @property
    def points(self) -> FloatArray:
        return self._points[: self._count]

    @property
    def tangents(self) -> FloatArray:
        return self._tangents[: self._count]

    def _grow(self) -> None:
        capacity = 2 * len(self._s)
        for name in ("_s", "_points", "_tangents"):
            old = getattr(self, name)
            new = np.empty((capacity, *old.shape[1:]))
            new[: self._count] = old[: self._count]
            setattr(self, name, new)
        coefficients = np.empty((capacity - 1, 4, 2))
        coefficients[: max(self._count - 1, 0)] = self._coefficients[: max(self._count - 1, 0)]
        self._coefficients = coefficients

    def append(self, s: float, point: FloatArray, tangent: FloatArray) -> None:
        """A node at arc length ``s`` (beyond the last) with its unit tangent."""
        if self._count and not s > self.s_max:
            raise ValueError(f"nodes must increase in arc length: {s} after {self.s_max}")
        with self.lock:
            self._append(s, point, tangent)

    def _append(self, s: float, point: FloatArray, tangent: FloatArray) -> None:
        if self._count == len(self._s):
            self._grow()
        k = self._count
        self._s[k] = s
        self._points[k] = point
        self._tangents[k] = tangent
        self._count += 1
        self._s_list.append(float(s))
        if k:
            self._set_interval(k - 1)

    def set_last_tangent(self, tangent: FloatArray) -> None:
        """Revise the last node's unit tangent (a streamed point's, once the next point is known)."""
        with self.lock:
            k = self._count - 1
            self._tangents[k] = tangent
            if k:
                self._set_interval(k - 1)

    def _set_interval(self, k: int) -> None:
        h = self._s[k + 1] - self._s[k]
        p0, p1 = self._points[k], self._points[k + 1]
        m0, m1 = self._tangents[k] * h, self._tangents[k + 1] * h
        c = self._coefficients[k]
        c[0], c[1], c[2], c[3] = p0, m0, 3 * (p1 - p0) - 2 * m0 - m1, 2 * (p0 - p1) + m0 + m1
        row = (float(self._s[k]), float(h), *(float(v) for v in c.ravel()))
        if k < len(self._scalar):
            self._scalar[k] = row
        else:
            self._scalar.append(row)

    # --- vectorised evaluation: HermiteEvaluation's, on the intervals so far -----------------
    def _locate(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        s = np.asarray(s, dtype=float)
        check_arc_range(s, self.s_min, self.s_max)
        nodes = self.s_nodes
        k = np.clip(np.searchsorted(nodes, s, side="right") - 1, 0, self._count - 2)
        h = nodes[k + 1] - nodes[k]
        return k, (s - nodes[k]) / h, h

    # --- scalar evaluation (the per-tick placement) -------------------------------------------
    def point_and_derivative(self, s: float) -> tuple[float, float, float, float]:
        """(x, y, dx/ds, dy/ds) at one arc length, in plain floats (no array overhead)."""
        nodes = self._s_list
        if s < nodes[0] - 1e-9 or s > nodes[-1] + 1e-9:
            raise ValueError(f"arc length {s:.6f} m is outside the path [{nodes[0]:.6f}, {nodes[-1]:.6f}] m")
        k = min(max(bisect.bisect_right(nodes, s) - 1, 0), self._count - 2)
        s_k, h, x0, y0, x1, y1, x2, y2, x3, y3 = self._scalar[k]
        u = (s - s_k) / h
        x = ((x3 * u + x2) * u + x1) * u + x0
        y = ((y3 * u + y2) * u + y1) * u + y0
        dx = ((3.0 * x3 * u + 2.0 * x2) * u + x1) / h
        dy = ((3.0 * y3 * u + 2.0 * y2) * u + y1) / h
        return x, y, dx, dy

    def extended(self, s_from: float, length: float) -> ArcLengthPath:
        """This path from ``s_from`` on, continued straight along its last tangent for ``length``
        (one more node: the Hermite interval to it is a straight segment). A copy: the path may go on
        growing while it is used."""
        with self.lock:
            count = self._count
            first = max(0, int(np.searchsorted(self._s[:count], s_from, side="right")) - 1)
            s_nodes, points, tangents = (self._s[first:count].copy(), self._points[first:count].copy(),
                                         self._tangents[first:count].copy())
        if length > 0:
            s_nodes = np.append(s_nodes, s_nodes[-1] + length)
            points = np.vstack([points, points[-1] + length * tangents[-1]])
            tangents = np.vstack([tangents, tangents[-1]])
        if len(s_nodes) < 2:
            raise PlacementError("the known path is too short to extend")
        return ArcLengthPath(s_nodes, points, tangents)


class IncrementalPlacement:
    """The body placed behind the head tick by tick, each chord warm-started from the last tick."""

    def __init__(self, n: int, link_length: float) -> None:
        self.n = n
        self.link_length = link_length
        self._offsets: list[float] | None = None
        #: chords that fell back to the bracketing solver (diagnostics)
        self.fallbacks = 0

    def place(self, path: GrowingPath, s_head: float) -> list[float]:
        """Arc lengths of the n + 1 body points (head, joints, tail tip) for the head at ``s_head``."""
        length = self.link_length
        arcs = [s_head]
        offsets = self._offsets
        solved: list[float] = []
        s_from = s_head
        for i in range(self.n):
            delta = self._newton(path, s_from, offsets[i]) if offsets is not None else None
            if delta is None:
                self.fallbacks += offsets is not None
                s_next = float(next_point(path, np.array([s_from]), length, i + 2)[0])  # type: ignore[arg-type]
                delta = s_from - s_next
            solved.append(delta)
            s_from -= delta
            arcs.append(s_from)
        self._offsets = solved
        return arcs

    def _newton(self, path: GrowingPath, s_from: float, delta: float) -> float | None:
        """The arc offset behind ``s_from`` at chord L, by Newton from ``delta``; None if it does not
        converge within a few iterations or leaves the range the offline solver searches."""
        length = self.link_length
        available = s_from - path.s_min
        if available < length:
            return None
        ax, ay, _, _ = path.point_and_derivative(s_from)
        low, high = length, min(6.0 * length, available)
        for _ in range(_NEWTON_ITERATIONS):
            if not low <= delta <= high:
                return None
            x, y, dx, dy = path.point_and_derivative(s_from - delta)
            ox, oy = x - ax, y - ay
            chord = math.hypot(ox, oy)
            slope = -(ox * dx + oy * dy) / chord  # d chord / d delta
            if slope <= 0.0:
                return None
            step = (chord - length) / slope
            delta -= step
            if abs(step) <= _NEWTON_TOLERANCE:
                return delta
        return None


def scalar_posture(path: GrowingPath, t: float, arcs: list[float], rate: float, link_length: float) -> DesiredPosture:
    """:func:`~snake_hil.reference.placement.posture_from_arcs` for one time, in plain floats (the
    same formulas; at n = 16 a tenth of the array version's cost)."""
    count = len(arcs)
    xs, ys, tx, ty = [0.0] * count, [0.0] * count, [0.0] * count, [0.0] * count
    for k, s in enumerate(arcs):
        x, y, dx, dy = path.point_and_derivative(s)
        norm = math.hypot(dx, dy)
        xs[k], ys[k], tx[k], ty[k] = x, y, dx / norm, dy / norm
    arc_dot = [rate] + [0.0] * (count - 1)
    for i in range(count - 1):
        ddx, ddy = xs[i] - xs[i + 1], ys[i] - ys[i + 1]
        arc_dot[i + 1] = arc_dot[i] * (ddx * tx[i] + ddy * ty[i]) / (ddx * tx[i + 1] + ddy * ty[i + 1])
    vx = [tx[k] * arc_dot[k] for k in range(count)]
    vy = [ty[k] * arc_dot[k] for k in range(count)]
    theta, theta_dot = [0.0] * (count - 1), [0.0] * (count - 1)
    for i in range(count - 1):
        ex, ey = (xs[i] - xs[i + 1]) / link_length, (ys[i] - ys[i + 1]) / link_length
        edx, edy = (vx[i] - vx[i + 1]) / link_length, (vy[i] - vy[i + 1]) / link_length
        theta[i] = math.atan2(ey, ex)
        theta_dot[i] = ex * edy - ey * edx
    phi = [(theta[i + 1] - theta[i] + math.pi) % (2 * math.pi) - math.pi for i in range(count - 2)]
    phi_dot = [theta_dot[i + 1] - theta_dot[i] for i in range(count - 2)]
    n = count - 1
    points = np.array([xs[:n], ys[:n]]).T
    velocities = np.array([vx[:n], vy[:n]]).T
    return DesiredPosture(
        np.array([t]), np.array([[xs[0], ys[0], theta[0]]]), np.array([[vx[0], vy[0], theta_dot[0]]]),
        np.array([phi]), np.array([phi_dot]), points[None], velocities[None], np.array([arcs]),
    )


class OnlineReference:
    """The :class:`~snake_hil.reference.placement.ReferenceTable` interface, computed online.

    ``sample(t)`` at one time places the body incrementally on the path known now, with the head
    where the schedule says (:meth:`HeadSchedule.at`); at several times (the mode selection's
    horizon) it places them all on the known path continued straight beyond its end, with the head
    where the schedule predicts (:meth:`HeadSchedule.predicted`). ``t_end`` bounds the horizon
    like the table's last row.
    """

    def __init__(self, path: GrowingPath, schedule: HeadSchedule, n: int, link_length: float,
                 t_end: float) -> None:
        self.path = path
        self.schedule = schedule
        self.n = n
        self.link_length = link_length
        self.t_end = t_end
        self._placement = IncrementalPlacement(n, link_length)
        #: the last scalar sample: (t, the path's node count then, the sample)
        self._last: tuple[float, int, ReferenceSample] | None = None
        self.start_posture = self._posture_at(0.0)
        self._start = self._sample_of(self.start_posture)
        self._last = (0.0, len(path), self._start)

    @property
    def n_joints(self) -> int:
        return self.n - 1

    @property
    def start_arcs(self) -> FloatArray:
        """Arc lengths of head, joints and tail tip at t = 0."""
        out: FloatArray = self.start_posture.arc[0]
        return out

    @property
    def fallbacks(self) -> int:
        return self._placement.fallbacks

    def _posture_at(self, t: float) -> DesiredPosture:
        s_head, rate = self.schedule.at(t)
        s_head = min(s_head, self.path.s_max)
        arcs = self._placement.place(self.path, s_head)
        return scalar_posture(self.path, t, arcs, rate, self.link_length)

    def sample(self, t: float | FloatArray) -> ReferenceSample:
        t_arr = np.asarray(t, dtype=float)
        if t_arr.ndim == 0:
            key = float(t_arr)
            if key == 0.0:  # the start posture, whenever it is asked for
                return self._start
            nodes = len(self.path)  # a path that grew since: the cached sample is stale
            if self._last is not None and self._last[0] == key and self._last[1] == nodes:
                return self._last[2]
            sample = self._sample_of(self._posture_at(key))
            self._last = (key, nodes, sample)
            return sample
        return self._sample_ahead(t_arr)

    def _sample_of(self, posture: DesiredPosture) -> ReferenceSample:
        w_d = posture.w_d[0].copy()
        w_d[2] = self._continued(float(w_d[2]))
        return ReferenceSample(w_d, posture.w_d_dot[0], posture.phi_d[0], posture.phi_d_dot[0], posture.points_d[0])

    def _continued(self, theta: float) -> float:
        """``theta`` plus the whole turns that keep the head's desired heading continuous with the
        last sample (the offline table unwraps it along the run the same way)."""
        if self._last is None:
            return theta
        previous = float(self._last[2].w_d[2])
        return theta + 2 * math.pi * round((previous - theta) / (2 * math.pi))

    def _sample_ahead(self, times: FloatArray) -> ReferenceSample:
        s_head, rate = self.schedule.predicted(times)
        beyond = float(np.max(s_head)) - self.path.s_max
        tail = float(np.min(s_head)) - (self.n + 1) * 6.0 * self.link_length
        # a copy of the part the body can reach, continued straight where the head runs past the end
        path = self.path.extended(tail, beyond + _EXTENSION_MARGIN if beyond > 0 else 0.0)
        flat = times.ravel()
        arcs = place_on_path(path, s_head.ravel(), self.n, self.link_length)
        posture = posture_from_arcs(path, flat, arcs, rate.ravel(), self.n, self.link_length)
        lead = times.shape
        n = self.n
        w_d = posture.w_d.copy()
        w_d[:, 2] += self._continued(float(w_d[0, 2])) - w_d[0, 2]
        return ReferenceSample(w_d.reshape(*lead, 3), posture.w_d_dot.reshape(*lead, 3),
                               posture.phi_d.reshape(*lead, n - 1), posture.phi_d_dot.reshape(*lead, n - 1),
                               posture.points_d.reshape(*lead, n, 2))


@dataclass(frozen=True)
class LiveLimits:
    """What a live head path accepts (``[reference] live_*``)."""

    #: consecutive path nodes at least this far apart [m]; closer points only keep the stream alive
    spacing: float = 0.01
    #: a target further from the last one than this speed allows is a jump, and rejected [m/s]
    max_speed: float = 0.5
    #: an unstamped target is where the head should be this long after it arrived [s]
    delay: float = 1.0
    #: a stamp further ahead of now than this is refused [s]
    max_lead: float = 600.0


#: a live target's coordinates are within this of the origin [m] (the scenario's coordinate bound)
MAX_TARGET_COORDINATE = 1000.0
#: the most a live path may turn at a new node from its direction at the last one [rad]
MAX_TURN = math.pi / 2


@dataclass(frozen=True)
class Rejection:
    """A target the live path refused, and why (for the event log)."""

    t: float
    #: "garbage" (the source could not read it), "not_finite", "out_of_range", "late",
    #: "too_far_ahead", "out_of_order", "jump" or "too_sharp"
    reason: str
    target: tuple[float, float, float]
    detail: str


class LivePath:
    """A head path and schedule built from timed targets as they arrive (pure: time passed in).

    Starts with a given path behind the head's start (the body is put down on it). A target
    ``(t, x, y)`` says where the head should be at run time ``t``; an unstamped one (``t`` None) at
    its arrival time plus ``delay``. Each accepted target at least ``spacing`` from the last node
    becomes a node (chord-length arc parameter, tangents from the neighbouring nodes; the previous
    last node's tangent is revised then) and a knot of the head's :class:`TimedPoints` schedule;
    closer ones are accepted and change nothing. Refused, with a :class:`Rejection`: non-finite
    values, coordinates beyond ``MAX_TARGET_COORDINATE``, stamps not after now or more than
    ``max_lead`` ahead, stamps not after the last target that made a node, targets further from it
    than ``max_speed`` allows in the time the head has to get there (from that target's time, or
    from now if the head is already waiting), and turns of more than ``MAX_TURN`` from the path's
    direction at its end (a hairpin within one node spacing, which no body can follow).
    """

    def __init__(self, initial: GrowingPath, limits: LiveLimits | None = None) -> None:
        """``initial``: the path behind the head's start (the body is put down on it), ending where
        the head starts at t = 0 -- it must not be straight there: with every wheel on one line the
        grounded constraints are singular (k = 0)."""
        self.limits = limits or LiveLimits()
        self.path = initial
        self.schedule = TimedPoints(0.0, initial.s_max)
        end = initial.points[-1]
        self._last_target = (0.0, float(end[0]), float(end[1]))
        #: targets accepted (as nodes or merged into the last node), and refused
        self.accepted = 0
        self.rejected = 0
        #: nodes added so far (what a cached reference sample was computed from)
        self.version = 0

    @property
    def start_heading(self) -> float:
        """The path's heading where the head starts."""
        tangent = self.path.tangents[-1]
        return math.atan2(float(tangent[1]), float(tangent[0]))

    def add(self, now: float, t: float | None, x: float, y: float) -> Rejection | None:
        """One target received at run time ``now``; None if accepted, else why not."""
        limits = self.limits
        when = now + limits.delay if t is None else t
        target = (when, x, y)
        if not all(math.isfinite(v) for v in target):
            return self._refuse(now, "not_finite", target, "t, x and y must be finite numbers")
        if abs(x) > MAX_TARGET_COORDINATE or abs(y) > MAX_TARGET_COORDINATE:
            return self._refuse(now, "out_of_range", target,
                                f"x and y must be within +/- {MAX_TARGET_COORDINATE:g} m")
        last_t, last_x, last_y = self._last_target
        if when <= now:
            return self._refuse(now, "late", target, f"t = {when:.3f} s is not after now ({now:.3f} s)")
        if when > now + limits.max_lead:
            return self._refuse(now, "too_far_ahead", target,
                                f"t = {when:.3f} s is more than {limits.max_lead:g} s ahead of now ({now:.3f} s)")
        if when <= last_t:
            return self._refuse(now, "out_of_order", target,
                                f"t = {when:.3f} s is not after the last target's t = {last_t:.3f} s")
        distance = math.hypot(x - last_x, y - last_y)
        setting_off = max(last_t, now)  # a waiting head sets off now, not when it arrived
        if distance > limits.max_speed * (when - setting_off) * (1.0 + 1e-9) + 1e-12:
            return self._refuse(now, "jump", target,
                                f"{distance:.3f} m from the last target in {when - setting_off:.3f} s is faster "
                                f"than live_max_speed = {limits.max_speed:g} m/s")
        path = self.path
        end = path.points[-1]
        chord = math.hypot(x - end[0], y - end[1])
        if chord < limits.spacing:
            self.accepted += 1
            return None  # too close to the last node to make one: the stream is alive, the path unchanged
        direction = np.array([x - end[0], y - end[1]]) / chord
        if float(direction @ path.tangents[-1]) < math.cos(MAX_TURN):
            return self._refuse(now, "too_sharp", target,
                                f"turns {math.degrees(math.acos(max(-1.0, float(direction @ path.tangents[-1])))):.0f} "
                                f"deg from the path's direction within {chord:.3f} m (at most "
                                f"{math.degrees(MAX_TURN):.0f} deg)")
        self.accepted += 1
        self._last_target = target
        if now > self.schedule.times[-1]:  # the head waits at the last knot: it sets off from there now
            self.schedule.add(now, self.schedule.arcs[-1])
        s = path.s_max + chord
        if len(path) >= 2:  # the last node's tangent from its two neighbours (a Catmull-Rom tangent)
            across = np.array([x, y]) - path.points[-2]
            norm = float(np.linalg.norm(across))
            path.set_last_tangent(across / norm if norm > 1e-12 else direction)
        path.append(s, np.array([x, y]), direction)
        self.schedule.add(when, s)
        self.version += 1
        return None

    def _refuse(self, now: float, reason: str, target: tuple[float, float, float], detail: str) -> Rejection:
        self.rejected += 1
        return Rejection(now, reason, target, detail)
