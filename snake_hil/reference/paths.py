"""Planar paths parametrised by arc length, and the paper's serpenoid curve.

Every path is stored as nodes ``s_k`` with position and unit tangent and evaluated between
nodes by cubic Hermite interpolation, which is exact to O(h^4) for node spacing h (about
1e-12 m at the default 0.5 mm spacing). The serpenoid is integrated with Gauss-Legendre
quadrature on every node interval; a path given as points goes through a natural cubic spline
whose arc length is integrated the same way.

The node count of either path is known before it is built (:func:`serpenoid_node_count`,
:func:`points_node_count`), so a scenario can refuse a path too long to tabulate. Input that cannot
make a path raises :class:`PlacementError`, the same exception (also importable from
:mod:`snake_hil.reference.placement`) that placing the body raises: one type covers every way the
reference can fail on user input.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

from snake_hil.model.geometry import FloatArray

#: node spacing of the arc-length tables [m]
DEFAULT_NODE_SPACING = 5e-4
#: consecutive path points closer than this are the same point [m]
MIN_POINT_DISTANCE = 1e-12
#: arc length of the serpenoid kept behind its start, in body lengths n L (the body must fit on it)
SERPENOID_BACK_EXTENT_BODIES = 3.0


class PlacementError(ValueError):
    """The reference cannot be built from the given input: the path (repeated points, a cusp) or
    the body on it (runs off its start or end, no chord of length L)."""


def serpenoid_range(n: int, link_length: float, travel: float) -> tuple[float, float]:
    """Arc-length range [s_min, s_max] of a serpenoid for an n-link body whose head travels ``travel``
    from s = 0: ``SERPENOID_BACK_EXTENT_BODIES`` n L behind the start, ``travel + L`` ahead."""
    return -SERPENOID_BACK_EXTENT_BODIES * n * link_length, travel + link_length


def serpenoid_node_count(s_min: float, s_max: float, spacing: float = DEFAULT_NODE_SPACING) -> float:
    """Nodes :func:`serpenoid_path` would tabulate on [s_min, s_max] (a float: it may be huge)."""
    return float(np.ceil(-s_min / spacing) + np.ceil(s_max / spacing) + 1.0)


def points_node_count(points: FloatArray, spacing: float = DEFAULT_NODE_SPACING) -> float:
    """Nodes :func:`path_from_points` would tabulate for ``points`` (a float: it may be huge)."""
    pts = np.asarray(points, dtype=float)
    chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    return float(np.sum(np.maximum(1.0, np.ceil(chords / spacing)))) + 1.0


_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)


def check_arc_range(s: FloatArray, s_min: float, s_max: float) -> None:
    """ValueError naming the first arc length outside [s_min, s_max] (1 nm of slack)."""
    if np.any(s < s_min - 1e-9) or np.any(s > s_max + 1e-9):
        bad = s[(s < s_min - 1e-9) | (s > s_max + 1e-9)].ravel()[0]
        raise ValueError(f"arc length {bad:.6f} m is outside the path [{s_min:.6f}, {s_max:.6f}] m")


class HermiteEvaluation:
    """Evaluation of a path stored as cubic Hermite intervals: ``_coefficients[k]`` (4, 2) holds
    c0..c3 of c = c0 + c1 u + c2 u^2 + c3 u^3 in u = (s - s_k) / h_k; ``_locate`` finds (k, u, h)."""

    _coefficients: FloatArray

    def _locate(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        raise NotImplementedError

    def position(self, s: FloatArray) -> FloatArray:
        """c(s), shape (*s.shape, 2)."""
        k, u, _ = self._locate(s)
        c = self._coefficients[k]  # (..., 4, 2)
        uu = u[..., None]
        out: FloatArray = ((c[..., 3, :] * uu + c[..., 2, :]) * uu + c[..., 1, :]) * uu + c[..., 0, :]
        return out

    def position_and_derivative(self, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """c(s) and dc/ds of the interpolant (not normalised), each (*s.shape, 2), from one lookup."""
        k, u, h = self._locate(s)
        c = self._coefficients[k]
        uu = u[..., None]
        position: FloatArray = ((c[..., 3, :] * uu + c[..., 2, :]) * uu + c[..., 1, :]) * uu + c[..., 0, :]
        derivative: FloatArray = ((3.0 * c[..., 3, :] * uu + 2.0 * c[..., 2, :]) * uu + c[..., 1, :]) / h[..., None]
        return position, derivative

    def tangent(self, s: FloatArray) -> FloatArray:
        """Unit tangent dc/ds, shape (*s.shape, 2)."""
        k, u, _ = self._locate(s)
        c = self._coefficients[k]
        uu = u[..., None]
        d = (3.0 * c[..., 3, :] * uu + 2.0 * c[..., 2, :]) * uu + c[..., 1, :]
        out: FloatArray = d / np.linalg.norm(d, axis=-1, keepdims=True)
        return out


@dataclass(frozen=True)
class ArcLengthPath(HermiteEvaluation):
    """A planar curve c(s) tabulated at nodes s_k with unit tangents, evaluated by Hermite cubics."""

    s_nodes: FloatArray
    points: FloatArray
    tangents: FloatArray
    _uniform_spacing: float | None = field(init=False, repr=False, compare=False, default=None)
    _coefficients: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.s_nodes.ndim != 1 or len(self.s_nodes) < 2:
            raise ValueError("a path needs at least two nodes")
        steps = np.diff(self.s_nodes)
        if np.any(steps <= 0):
            raise ValueError("path nodes must be strictly increasing in arc length")
        uniform = bool(np.allclose(steps, steps[0], rtol=1e-6, atol=0.0))
        object.__setattr__(self, "_uniform_spacing", float(steps[0]) if uniform else None)
        # cubic Hermite on every interval as c0 + c1 u + c2 u^2 + c3 u^3 in u = (s - s_k) / h_k
        h = steps[:, None]
        p0, p1 = self.points[:-1], self.points[1:]
        m0, m1 = self.tangents[:-1] * h, self.tangents[1:] * h
        coefficients = np.stack([p0, m0, 3 * (p1 - p0) - 2 * m0 - m1, 2 * (p0 - p1) + m0 + m1], axis=1)
        coefficients.setflags(write=False)
        object.__setattr__(self, "_coefficients", coefficients)

    @property
    def s_min(self) -> float:
        return float(self.s_nodes[0])

    @property
    def s_max(self) -> float:
        return float(self.s_nodes[-1])

    def _locate(self, s: FloatArray) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        s = np.asarray(s, dtype=float)
        check_arc_range(s, self.s_min, self.s_max)
        last = len(self.s_nodes) - 2
        if self._uniform_spacing is not None:
            k = np.clip(((s - self.s_min) / self._uniform_spacing).astype(np.intp), 0, last)
        else:
            k = np.clip(np.searchsorted(self.s_nodes, s, side="right") - 1, 0, last)
        h = self.s_nodes[k + 1] - self.s_nodes[k]
        return k, (s - self.s_nodes[k]) / h, h


@dataclass(frozen=True)
class SerpenoidParams:
    """Serpenoid curve of paper eqs. (12)-(15): kappa(s) = -2 pi alpha T sin(2 pi T s)."""

    #: winding angle [rad]
    alpha: float = 1.0
    #: the paper's "period" T of the curve (spatial frequency) [1/m]
    period: float = 1.5
    #: start point x(0), y(0) [m]
    x0: float = 0.0
    y0: float = 0.0
    #: initial tangent angle nu(0) [rad]; None means nu(0) = alpha (the paper)
    nu0: float | None = None

    @property
    def nu_start(self) -> float:
        return self.alpha if self.nu0 is None else self.nu0

    def tangent_angle(self, s: FloatArray) -> FloatArray:
        """nu(s) = nu(0) + integral of kappa = nu(0) + alpha (cos(2 pi T s) - 1), closed form."""
        s = np.asarray(s, dtype=float)
        out: FloatArray = self.nu_start + self.alpha * (np.cos(2 * np.pi * self.period * s) - 1.0)
        return out


def _cumulative_gl(integrand: Callable[[FloatArray], FloatArray], nodes: FloatArray) -> FloatArray:
    """Cumulative integral of a vector integrand over consecutive node intervals (GL, 6 points)."""
    a, b = nodes[:-1], nodes[1:]
    half = 0.5 * (b - a)
    mid = 0.5 * (b + a)
    xs = mid[:, None] + half[:, None] * _GL_X[None, :]
    values = integrand(xs)  # shape (intervals, points, ...)
    weighted = (values * _GL_W.reshape((1, -1) + (1,) * (values.ndim - 2))).sum(axis=1)
    weighted = weighted * half.reshape((-1,) + (1,) * (weighted.ndim - 1))
    zero = np.zeros((1, *weighted.shape[1:]))
    out: FloatArray = np.concatenate([zero, np.cumsum(weighted, axis=0)], axis=0)
    return out


def serpenoid_path(
    params: SerpenoidParams, s_min: float, s_max: float, spacing: float = DEFAULT_NODE_SPACING
) -> ArcLengthPath:
    """The serpenoid tabulated on [s_min, s_max] (s_min < 0 extends it behind the start point)."""
    if not s_min < 0.0 < s_max:
        raise PlacementError(f"serpenoid range must contain s = 0, got [{s_min}, {s_max}]")
    count_back = int(np.ceil(-s_min / spacing))
    count_fwd = int(np.ceil(s_max / spacing))
    s_nodes = spacing * np.arange(-count_back, count_fwd + 1, dtype=float)

    def velocity(s: FloatArray) -> FloatArray:
        nu = params.tangent_angle(s)
        return np.stack([np.cos(nu), np.sin(nu)], axis=-1)

    cumulative = _cumulative_gl(velocity, s_nodes)
    origin = cumulative[count_back]
    points = cumulative - origin + np.array([params.x0, params.y0])
    return ArcLengthPath(s_nodes, points, velocity(s_nodes))


def path_from_points(points: FloatArray, spacing: float = DEFAULT_NODE_SPACING) -> ArcLengthPath:
    """Any planar path given as a polyline of points, smoothed by a natural cubic spline.

    Arc length starts at 0 at the first point. Raises :class:`PlacementError` if points repeat, are
    fewer than 3 or the spline through them has a cusp (the path folds back on itself).
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise PlacementError(f"a path needs at least 3 points of (x, y), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise PlacementError("path points must be finite")
    chords = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    repeated = np.flatnonzero(chords <= MIN_POINT_DISTANCE)
    if len(repeated):
        i = int(repeated[0]) + 1
        raise PlacementError(
            f"path points must be distinct consecutive points: point {i} {pts[i].tolist()} repeats point {i - 1}"
        )
    u_knots = np.concatenate([[0.0], np.cumsum(chords)])
    spline = CubicSpline(u_knots, pts, bc_type="natural")
    deriv = spline.derivative()
    subdivisions = np.maximum(1, np.ceil(chords / spacing).astype(int))
    u_nodes = np.concatenate(
        [np.linspace(u_knots[i], u_knots[i + 1], subdivisions[i], endpoint=False) for i in range(len(chords))]
        + [u_knots[-1:]]
    )

    def speed(u: FloatArray) -> FloatArray:
        out: FloatArray = np.linalg.norm(deriv(u), axis=-1)
        return out

    s_nodes = _cumulative_gl(speed, u_nodes)
    tangents = deriv(u_nodes)
    norms = np.linalg.norm(tangents, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        where = spline(u_nodes[int(np.argmin(norms[:, 0]))]).tolist()
        raise PlacementError(
            f"the spline through the path points has a cusp near ({where[0]:.4f}, {where[1]:.4f}) m "
            "(the path folds back on itself); give smoother points"
        )
    return ArcLengthPath(s_nodes, spline(u_nodes), tangents / norms)
