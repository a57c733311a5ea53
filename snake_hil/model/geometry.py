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

from snake_hil.config import ConfigError, require_at_most, require_positive

FloatArray = NDArray[np.float64]

#: Paper geometry (Sec. IV): distances in metres.
PAPER_L_F = 0.088
PAPER_L_B = 0.088
PAPER_L_G = 0.088
PAPER_L_W = 0.043

#: Plausibility bounds (a check against typos such as a length in mm, not a design limit): every
#: link dimension is at most this [m] (the paper's are 0.088 m and 0.043 m) ...
MAX_LINK_DIMENSION = 1.0
#: ... and every link mass at most this [kg] (an MX-64R link weighs about 0.3 kg)
MAX_LINK_MASS = 100.0


@dataclass(frozen=True)
class ChainGeometry:
    """Dimensions and mass distribution of an n-link wheeled snake.

    Every length is in (0, ``MAX_LINK_DIMENSION`` = 1 m] and every mass in (0,
    ``MAX_LINK_MASS`` = 100 kg]: plausibility bounds that catch unit slips before anything is built.
    Scenarios also bound n (``snake_hil.scenario.MAX_LINKS``); this class only needs n >= 4.
    Does not model: pitch-joint offsets, wheel radius, link width beyond ``l_w``.
    """

    #: number of links (link 1 is the head and has no wheels); >= 4
    n: int
    #: anterior end of a link to its wheel axle [m], in (0, 1]
    l_f: float = PAPER_L_F
    #: wheel axle to the posterior end of a link [m], in (0, 1]
    l_b: float = PAPER_L_B
    #: anterior end of a link to its centre of gravity [m], in [0, min(l_f + l_b, 1)]
    l_g: float = PAPER_L_G
    #: link centre line to the wheel contact point [m], in (0, 1]
    l_w: float = PAPER_L_W
    #: mass of every link [kg], each in (0, 100]; unset means equal masses (only the ratios
    #: matter here)
    link_masses: tuple[float, ...] | None = field(default=None)
    _weights: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 4:
            raise ConfigError("n", self.n, "must be an integer >= 4")
        require_positive(self, "l_f", "l_b", "l_w")
        require_at_most(self, MAX_LINK_DIMENSION, "m", "l_f", "l_b", "l_w")
        if not 0 <= self.l_g <= self.l_f + self.l_b:
            raise ConfigError("l_g", self.l_g, f"must lie on the link (0 .. l_f + l_b = {self.l_f + self.l_b})")
        require_at_most(self, MAX_LINK_DIMENSION, "m", "l_g")
        if self.link_masses is not None:
            if len(self.link_masses) != self.n:
                raise ConfigError("link_masses", self.link_masses, f"needs one value per link ({self.n})")
            if any(not 0 < m <= MAX_LINK_MASS for m in self.link_masses):
                raise ConfigError("link_masses", self.link_masses, f"must all be in (0, {MAX_LINK_MASS}] kg")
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
