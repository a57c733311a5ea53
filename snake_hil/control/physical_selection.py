"""Physical admissibility of a mode (issue 14): load, friction and lift beside (7)-(9).

``[controller] selection = "physical"`` adds these conditions to the paper's; each can be switched
off through ``physical_conditions``:

- **load**: at every prediction node before the last, every grounded link carries at least
  ``min_link_load`` of the weight on equally stiff tyres (the affine loads of
  ``model.support``): a link that rests without load cannot hold its no-sideslip constraint;
- **friction**: at the same nodes, the quasi-static lateral force each grounded link needs
  (``model.wheel_forces``: rolling resistance balanced on the head's coordinates) stays below
  ``max_friction_use`` of mu N (a margin to the edge of the friction cone);
- **lift**: at t_k, the set-points of the run's pitch pattern lift every lifted wheel at least
  ``min_lift_height`` above the grounded wheels' plane even when the pitch hinges miss their
  set-points by independent errors of RMS ``pitch_tolerance`` (one standard deviation), and the
  static torque that holds the cantilevered ends stays
  below ``max_lift_torque`` of the pitch servo's stall torque (``model.lift``);
- **lifted_slip**: the wheels a mode lifts would slide sideways slower than ``max_lifted_slip``
  were they to touch (evaluated in the search itself, see ``mode_selection``).

An optional cost term adds ``constraint_force_weight`` x (the largest friction use over the
prediction) to V, so that among admissible modes one needing less lateral force wins.

Load and friction are evaluated on the modes that passed the paper's conditions, from their
predictions; lift, which solves the pitch pattern, lazily in cost order (the cheapest admissible
mode first, the next when it fails), so the events list lift rejections only for modes that
would otherwise have been chosen. Does not model: inertia, tyre compliance, pitch-servo sag.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from snake_hil.control.pitch import geometric_setpoints, table1_setpoints
from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray
from snake_hil.model.lift import holding_torques, lift_clearance
from snake_hil.model.support import elastic_wheel_loads_batch
from snake_hil.model.wheel_forces import axle_velocities, forward_rows_from_headings, friction_use, lateral_forces
from snake_hil.scenario.sections import PAPER_EPSILON
from snake_hil.scenario.sections import PHYSICAL_CONDITION_NAMES as PHYSICAL_CONDITIONS

__all__ = ["PHYSICAL_CONDITIONS", "NodeMotion", "PhysicalSettings", "lift_ok", "loads_and_friction"]


@dataclass(frozen=True)
class PhysicalSettings:
    """Thresholds of the physical conditions; a condition that is off has None."""

    #: least share of the weight a grounded link carries (load)
    min_link_load: float | None = None
    #: largest |lambda| / (mu N) of a grounded link (friction)
    max_friction_use: float | None = None
    #: rolling resistance coefficient c_rr of the wheels and their friction coefficient mu
    rolling_resistance: float = 0.02
    wheel_friction: float = 1.0
    #: lift: on/off, the pitch pattern and epsilon it is checked with, the hinge tolerance [rad], the
    #: least clearance [m], the holding-torque limit [N m] and the link mass [kg] behind it
    lift: bool = False
    pitch_pattern: str = "table1"
    epsilon: float = PAPER_EPSILON
    pitch_tolerance: float = 0.005
    min_lift_height: float = 0.0
    max_lift_torque: float = 3.0
    link_mass: float = 0.35
    #: weight [m] of the largest friction use in the cost (0: V alone, as the paper)
    constraint_force_weight: float = 0.0

    @property
    def needs_forces(self) -> bool:
        return self.min_link_load is not None or self.max_friction_use is not None or self.constraint_force_weight > 0


@dataclass(frozen=True)
class NodeMotion:
    """A set of modes' predicted states at the prediction nodes but the last: (N, C, ...)."""

    q: FloatArray  # (N, C, n + 2)
    theta: FloatArray  # (N, C, n)
    a_rows: FloatArray  # (N, C, n - 1, 3), lateral-velocity rows' w-part
    v: FloatArray  # (N, C, 3) commanded head velocity
    u: FloatArray  # (N, C, n - 1) joint input of each mode
    mask: FloatArray  # (N, C, n - 1) grounded rows


def loads_and_friction(geom: ChainGeometry, motion: NodeMotion,
                       settings: PhysicalSettings) -> tuple[FloatArray, FloatArray]:
    """Per mode (C,): the least load share of a grounded link and the largest friction use over the nodes."""
    pose = ChainPose(geom, motion.q)
    wheel_loads = elastic_wheel_loads_batch(pose.body_cog, pose.contacts, motion.mask)  # (N, C, n - 1, 2)
    link_loads = np.maximum(wheel_loads.sum(axis=-1), 0.0) * motion.mask
    least_load = np.where(motion.mask > 0, link_loads, np.inf).min(axis=-1).min(axis=0)
    forward_speed, _ = axle_velocities(geom, motion.theta, motion.v, motion.u)
    lateral = lateral_forces(motion.a_rows, forward_rows_from_headings(geom, motion.theta), forward_speed, link_loads,
                             motion.mask, settings.rolling_resistance)
    use = friction_use(lateral, link_loads, motion.mask, settings.wheel_friction).max(axis=0)
    return least_load, use


def lift_ok(geom: ChainGeometry, q: FloatArray, grounded: tuple[int, ...], settings: PhysicalSettings) -> bool:
    """The lift condition for one mode at posture ``q`` (see the module docstring)."""
    if settings.pitch_pattern == "geometric":
        psi = geometric_setpoints(geom, q, grounded, settings.epsilon)[0]
    else:
        psi = table1_setpoints(geom.n, grounded, settings.epsilon)
    if lift_clearance(geom, q, grounded, psi, settings.pitch_tolerance) < settings.min_lift_height:
        return False
    return bool(holding_torques(geom, q, grounded, settings.link_mass).max() <= settings.max_lift_torque)
