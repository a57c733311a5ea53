"""Planar geometry of the n-link wheeled snake (conventions of DESIGN.md).

Generalised coordinates ``q = [x_h, y_h, theta_h, phi_1 .. phi_{n-1}]`` with the head point
``p_h = (x_h, y_h)`` at the anterior tip of link 1. All functions are pure and accept any
leading batch shape: ``q`` has shape ``(..., n + 2)``.

Link ``i`` (1-based) has heading ``theta_i``, unit vectors ``e_i`` (along the link, pointing to
the head) and ``n_i`` (its left normal). Its anterior end is ``p_h`` for link 1 and ``J_{i-1}``
otherwise; its axle midpoint is ``P_i`` at ``l_f`` behind the anterior end; its posterior end
(joint ``J_i``) is ``l_b`` behind the axle. Pitch angles are not modelled (``psi ~ 0``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from snake_hil.config import ConfigError, require_positive

FloatArray = NDArray[np.float64]

#: Paper geometry (Sec. IV): distances in metres.
PAPER_L_F = 0.088
PAPER_L_B = 0.088
PAPER_L_G = 0.088
PAPER_L_W = 0.043


@dataclass(frozen=True)
class ChainGeometry:
    """Dimensions and mass distribution of an n-link wheeled snake.

    Does not model: pitch-joint offsets, wheel radius, link width beyond ``l_w``.
    """

    #: number of links (link 1 is the head and has no wheels)
    n: int
    #: anterior end of a link to its wheel axle [m]
    l_f: float = PAPER_L_F
    #: wheel axle to the posterior end of a link [m]
    l_b: float = PAPER_L_B
    #: anterior end of a link to its centre of gravity [m]
    l_g: float = PAPER_L_G
    #: link centre line to the wheel contact point [m]
    l_w: float = PAPER_L_W
    #: mass of every link [kg]; ``None`` means equal masses (only the ratios matter here)
    link_masses: tuple[float, ...] | None = field(default=None)

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 4:
            raise ConfigError("n", self.n, "must be an integer >= 4")
        require_positive(self, "l_f", "l_b", "l_w")
        if not 0 <= self.l_g <= self.l_f + self.l_b:
            raise ConfigError("l_g", self.l_g, f"must lie on the link (0 .. l_f + l_b = {self.l_f + self.l_b})")
        if self.link_masses is not None:
            if len(self.link_masses) != self.n:
                raise ConfigError("link_masses", self.link_masses, f"needs one value per link ({self.n})")
            if any(not m > 0 for m in self.link_masses):
                raise ConfigError("link_masses", self.link_masses, "must all be > 0")

    @property
    def link_length(self) -> float:
        """L = l_f + l_b, the distance between consecutive joints."""
        return self.l_f + self.l_b

    @property
    def mass_weights(self) -> FloatArray:
        """Link masses normalised to sum to one, shape (n,)."""
        if self.link_masses is None:
            return np.full(self.n, 1.0 / self.n)
        masses = np.asarray(self.link_masses, dtype=float)
        return masses / masses.sum()

    def check_q(self, q: FloatArray) -> FloatArray:
        """Return ``q`` as a float array, checking its last dimension is n + 2."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.n + 2:
            raise ValueError(f"q must have last dimension n + 2 = {self.n + 2}, got shape {q.shape}")
        return q


def headings(q: FloatArray) -> FloatArray:
    """Absolute link headings theta_1..theta_n, shape (..., n)."""
    q = np.asarray(q, dtype=float)
    theta = np.cumsum(q[..., 2:], axis=-1)  # theta_h, theta_h + phi_1, ...
    return theta


def unit_vectors(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(e_i, n_i) for headings ``theta`` (..., n): each of shape (..., n, 2)."""
    c, s = np.cos(theta), np.sin(theta)
    e = np.stack([c, s], axis=-1)
    nrm = np.stack([-s, c], axis=-1)
    return e, nrm


class ChainPose:
    """Every point of the chain for configurations ``q`` (..., n + 2), each computed once on use."""

    def __init__(self, geom: ChainGeometry, q: FloatArray) -> None:
        self.geom = geom
        self.q = geom.check_q(q)

    @cached_property
    def theta(self) -> FloatArray:
        """Link headings theta_1..theta_n, (..., n)."""
        return headings(self.q)

    @cached_property
    def _frames(self) -> tuple[FloatArray, FloatArray]:
        return unit_vectors(self.theta)

    @property
    def e(self) -> FloatArray:
        """Unit vectors along the links (towards the head), (..., n, 2)."""
        return self._frames[0]

    @property
    def normals(self) -> FloatArray:
        """Left normals n_i of the links, (..., n, 2)."""
        return self._frames[1]

    @cached_property
    def anterior(self) -> FloatArray:
        """Anterior end of every link: p_h, J_1, .., J_{n-1}, (..., n, 2).

        These are also the paper's n tracked points ("joints") p_1..p_n.
        """
        head = self.q[..., None, 0:2]
        steps = self.geom.link_length * np.cumsum(self.e[..., :-1, :], axis=-2)
        return np.concatenate([head, head - steps], axis=-2)

    @cached_property
    def joints(self) -> FloatArray:
        """Posterior ends J_1..J_n (J_n is the tail tip), (..., n, 2)."""
        return self.anterior - self.geom.link_length * self.e

    @cached_property
    def axles(self) -> FloatArray:
        """Axle midpoints P_1..P_n, (..., n, 2) (P_1 is virtual: the head has no wheels)."""
        return self.anterior - self.geom.l_f * self.e

    @cached_property
    def cogs(self) -> FloatArray:
        """Centre of gravity of every link, l_g behind its anterior end, (..., n, 2)."""
        return self.anterior - self.geom.l_g * self.e

    @cached_property
    def body_cog(self) -> FloatArray:
        """Mass-weighted centre of gravity of the whole body, (..., 2)."""
        out: FloatArray = self.geom.mass_weights @ self.cogs
        return out

    @cached_property
    def contacts(self) -> FloatArray:
        """Wheel contacts P_i -/+ l_w n_i of links 2..n, (..., n - 1, 2, 2): (right, left) wheel."""
        axles = self.axles[..., 1:, :]
        side = self.geom.l_w * self.normals[..., 1:, :]
        return np.stack([axles - side, axles + side], axis=-2)


def tracked_points(geom: ChainGeometry, q: FloatArray) -> FloatArray:
    """The n tracked points p_1 = p_h, p_{i+1} = J_i, shape (..., n, 2)."""
    return ChainPose(geom, q).anterior


def joint_points(geom: ChainGeometry, q: FloatArray) -> FloatArray:
    """Posterior ends J_1..J_n (J_n is the tail tip), shape (..., n, 2)."""
    return ChainPose(geom, q).joints


def axle_points(geom: ChainGeometry, q: FloatArray) -> FloatArray:
    """Axle midpoints P_1..P_n, shape (..., n, 2)."""
    return ChainPose(geom, q).axles


def link_cogs(geom: ChainGeometry, q: FloatArray) -> FloatArray:
    """Centre of gravity of every link, shape (..., n, 2)."""
    return ChainPose(geom, q).cogs


def body_cog(geom: ChainGeometry, q: FloatArray) -> FloatArray:
    """Mass-weighted centre of gravity of the whole body, shape (..., 2)."""
    return ChainPose(geom, q).body_cog


def wheel_contacts(geom: ChainGeometry, q: FloatArray) -> FloatArray:
    """Wheel contact points of links 2..n, shape (..., n - 1, 2, 2) (right, left)."""
    return ChainPose(geom, q).contacts
