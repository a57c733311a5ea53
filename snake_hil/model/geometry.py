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
    _weights: FloatArray = field(init=False, repr=False, compare=False)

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
        masses = np.ones(self.n) if self.link_masses is None else np.asarray(self.link_masses, dtype=float)
        weights = masses / masses.sum()
        weights.setflags(write=False)
        object.__setattr__(self, "_weights", weights)

    @property
    def link_length(self) -> float:
        """L = l_f + l_b, the distance between consecutive joints."""
        return self.l_f + self.l_b

    @property
    def mass_weights(self) -> FloatArray:
        """Link masses normalised to sum to one, shape (n,) (read-only)."""
        return self._weights

    def check_q(self, q: FloatArray) -> FloatArray:
        """Return ``q`` as a float array, checking its last dimension is n + 2."""
        q = np.asarray(q, dtype=float)
        if q.shape[-1] != self.n + 2:
            raise ValueError(f"q must have last dimension n + 2 = {self.n + 2}, got shape {q.shape}")
        return q


def headings(q: FloatArray) -> FloatArray:
    """Absolute link headings theta_1..theta_n, shape (..., n)."""
    q = np.asarray(q, dtype=float)
    theta: FloatArray = q[..., 2:].cumsum(axis=-1)  # theta_h, theta_h + phi_1, ...
    return theta


def unit_vectors(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(e_i, n_i) for headings ``theta`` (..., n): each of shape (..., n, 2)."""
    c, s = np.cos(theta), np.sin(theta)
    e = np.empty((*theta.shape, 2))
    e[..., 0] = c
    e[..., 1] = s
    nrm = np.empty_like(e)
    nrm[..., 0] = -s
    nrm[..., 1] = c
    return e, nrm


class ChainPose:
    """Every point of the chain for configurations ``q`` (..., n + 2), computed once.

    Attributes (all arrays with the leading shape of ``q``): ``theta`` (n) link headings;
    ``e``, ``normals`` (n, 2) unit vectors along the links (towards the head) and their left
    normals; ``anterior`` (n, 2) anterior end of every link, p_h, J_1 .. J_{n-1}, which are also
    the paper's n tracked points; ``joints`` (n, 2) posterior ends J_1 .. J_n (J_n the tail tip);
    ``axles`` (n, 2) axle midpoints P_1 .. P_n (P_1 is virtual, the head has no wheels); ``cogs``
    (n, 2) link centres of gravity; ``body_cog`` (2) the mass-weighted CoG; ``contacts``
    (n - 1, 2, 2) wheel contacts P_i -/+ l_w n_i of links 2..n as (right, left).
    """

    __slots__ = ("anterior", "axles", "body_cog", "cogs", "contacts", "e", "geom", "joints", "normals", "q", "theta")

    def __init__(self, geom: ChainGeometry, q: FloatArray) -> None:
        self.geom = geom
        self.q = geom.check_q(q)
        self.theta = headings(self.q)
        self.e, self.normals = unit_vectors(self.theta)
        length = geom.link_length
        anterior = np.empty(self.e.shape)
        anterior[..., 0, :] = self.q[..., 0:2]
        anterior[..., 1:, :] = self.q[..., None, 0:2] - length * self.e[..., :-1, :].cumsum(axis=-2)
        self.anterior = anterior
        self.joints = anterior - length * self.e
        self.axles = anterior - geom.l_f * self.e
        self.cogs = self.axles if geom.l_g == geom.l_f else anterior - geom.l_g * self.e
        self.body_cog: FloatArray = geom.mass_weights @ self.cogs
        side = geom.l_w * self.normals[..., 1:, :]
        axles = self.axles[..., 1:, :]
        contacts = np.empty((*axles.shape[:-1], 2, 2))
        contacts[..., 0, :] = axles - side
        contacts[..., 1, :] = axles + side
        self.contacts = contacts


def tracked_points(geom: ChainGeometry, q: FloatArray) -> FloatArray:
    """The n tracked points p_1 = p_h, p_{i+1} = J_i, shape (..., n, 2)."""
    return ChainPose(geom, q).anterior
