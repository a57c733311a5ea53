"""The actuation stage: the one place where the controller's output becomes joint commands.

Every run mode -- kinematic, direct, lockstep, real time, robot -- passes each tick's output
through :meth:`ActuationStage.command`, so every robot gets the same limited command:

1. the pitch schedule picks the set-points of the mode in force and the PI law (16) gives the
   pitch rates (:mod:`snake_hil.control.pitch`);
2. a hold (a fault present: :mod:`snake_hil.control.safety`) makes every rate zero;
3. the limits (:class:`~snake_hil.robot.chain.ChainLimits`): every rate clipped to the joint speed
   limit, and 0 for a joint at its angle limit pushing outwards (:func:`limited_rates`);
4. position-commanded yaw joints: the goals integrated from the limited rates, within the angle limit.

A bus client then only encodes the command (:class:`~snake_hil.robot.chain.JointChain`). What is
not modelled here: acceleration limits (the servos' own profiles), torque limits.
"""

from __future__ import annotations

import numpy as np

from snake_hil.control.controller import ControlOutput
from snake_hil.control.pitch import PitchController, PitchSchedule
from snake_hil.model.geometry import ChainGeometry, FloatArray
from snake_hil.robot.chain import ChainLimits, JointCommand
from snake_hil.scenario import Scenario

__all__ = ["ActuationStage", "chain_limits", "limited_rates"]


def limited_rates(rates: FloatArray, angles: FloatArray, limit: float, max_speed: float) -> FloatArray:
    """Joint rates clipped to +/-max_speed, and 0 for a joint at its angle limit pushing outwards."""
    rates = np.clip(np.asarray(rates, dtype=float), -max_speed, max_speed)
    pushing_out = ((angles >= limit) & (rates > 0)) | ((angles <= -limit) & (rates < 0))
    out: FloatArray = np.where(pushing_out, 0.0, rates)
    return out


def chain_limits(scenario: Scenario) -> ChainLimits:
    """The scenario's ``[safety]`` joint limits."""
    safety = scenario.safety
    return ChainLimits(safety.max_joint_speed, safety.yaw_limit, safety.pitch_limit)


class ActuationStage:
    """Limits, yaw-goal integration, pitch schedule and PI law, once per tick (module docstring).

    ``pitch_joints``: False for a plant without them (the kinematic model): the pitch rates are then
    zero and no schedule runs."""

    def __init__(self, scenario: Scenario, geom: ChainGeometry, pitch_joints: bool = True) -> None:
        self.limits = chain_limits(scenario)
        self.yaw_by_position = scenario.run.yaw_command == "position"
        self.pitch_joints = pitch_joints
        self.pitch = PitchController(geom.n, scenario.pitch)
        self.schedule = PitchSchedule(self.pitch, geom)
        self.yaw_goal: FloatArray = np.zeros(geom.n - 1)

    def restart_goals(self, phi: FloatArray) -> None:
        """Position-commanded yaw joints go on from ``phi`` (torque on, a re-armed watchdog)."""
        self.yaw_goal = np.array(phi, dtype=float)

    def command(self, t: float, dt: float, w: FloatArray, phi: FloatArray, psi: FloatArray, out: ControlOutput,
                holding: bool = False) -> JointCommand:
        """The limited command of the tick from ``t`` to ``t + dt``, at the measured (w, phi, psi)."""
        limits = self.limits
        if self.pitch_joints:
            psi_d = self.schedule.update(t, np.concatenate([w, phi]), out.grounded)
            pitch_rate = self.pitch.step(dt, psi, psi_d)
        else:
            pitch_rate = np.zeros_like(psi)
        yaw_rate = out.u
        if holding:  # do not act on stale or implausible data
            yaw_rate, pitch_rate = np.zeros_like(yaw_rate), np.zeros_like(pitch_rate)
        yaw_rate = limited_rates(yaw_rate, phi, limits.yaw_limit, limits.max_speed)
        pitch_rate = limited_rates(pitch_rate, psi, limits.pitch_limit, limits.max_speed)
        if self.yaw_by_position:
            self.yaw_goal = np.clip(self.yaw_goal + yaw_rate * dt, -limits.yaw_limit, limits.yaw_limit)
        return JointCommand(yaw_rate, pitch_rate, self.yaw_goal, dt)

    def sent(self, yaw_goal: FloatArray | None) -> None:
        """The yaw goals the bus actually sent (it may hold them nearer the joints): go on from them."""
        if self.yaw_by_position and yaw_goal is not None:
            self.yaw_goal = yaw_goal
