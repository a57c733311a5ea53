"""What an emulated servo or drive moves: one actuated joint in SI units (joint frame), shared by
every bus's devices.

The plant's :class:`snake_hil.sim.servo.ServoHandle` and :class:`IdealServo` both fit; the
Dynamixel device needs a little more (:class:`~snake_hil.emulator.dynamixel.device.ServoBackend`),
the CiA 402 drive this much. The actuator modes are the servo motor's (current, velocity,
position, PWM) are :class:`~snake_hil.model.actuator.ActuatorMode`'s, onto which each bus maps its own
(a Dynamixel's Operating Mode register, a CiA 402 drive's modes of operation).
"""

from __future__ import annotations

import math
from typing import Protocol

from snake_hil.model.actuator import POSITION_MODES, ActuatorMode
from snake_hil.wire.dynamixel.control_table import MX64_P2

__all__ = ["IdealServo", "JointBackend"]

#: an ideal servo counts as moving above ten Goal Velocity units of the MX-64 (0.229 rpm)
_MOVING_THRESHOLD = 10 * MX64_P2.scale("Goal Velocity")


class JointBackend(Protocol):
    """Torque, mode, goals and profile in; position, velocity and torque out."""

    def set_torque(self, enabled: bool) -> None: ...
    def set_mode(self, mode: ActuatorMode) -> None: ...
    def set_goal_velocity(self, velocity: float) -> None: ...
    def set_goal_position(self, position: float) -> None: ...
    def set_profile(self, acceleration: float, velocity: float) -> None: ...

    @property
    def present_position(self) -> float: ...
    @property
    def present_velocity(self) -> float: ...
    @property
    def present_torque(self) -> float: ...


class IdealServo:
    """A servo with no dynamics, for protocol work without physics.

    Position modes reach the goal at once (or at Profile Velocity); velocity mode integrates the
    goal velocity over the time given to :meth:`advance`; with no load, PWM mode turns at the
    no-load speed of its duty, and current mode (any current, no inertia) at the top speed the duty
    limit leaves, in the current's direction. Torque is always 0.
    """

    def __init__(self) -> None:
        self.torque_enabled = False
        self.mode = ActuatorMode.POSITION
        self.goal_velocity = 0.0
        self.goal_position = 0.0
        self.profile_velocity = 0.0
        self.goal_current = 0.0
        self.goal_pwm = 1.0
        self.no_load_speed = MX64_P2.no_load_speed
        self.rated_voltage = self.supply_voltage = MX64_P2.rated_voltage
        self._position = 0.0
        self._velocity = 0.0

    def set_goal_current(self, current: float) -> None:
        self.goal_current = current

    def set_goal_pwm(self, duty: float) -> None:
        self.goal_pwm = duty

    def set_supply(self, voltage: float) -> None:
        self.supply_voltage = voltage

    def set_motor(self, stall_torque: float, no_load_speed: float, stall_current: float,
                  rated_voltage: float) -> None:
        self.no_load_speed = no_load_speed
        self.rated_voltage = self.supply_voltage = rated_voltage

    def set_torque(self, enabled: bool) -> None:
        self.torque_enabled = enabled

    def set_mode(self, mode: ActuatorMode) -> None:
        self.mode = mode

    def set_goal_velocity(self, velocity: float) -> None:
        self.goal_velocity = velocity

    def set_goal_position(self, position: float) -> None:
        self.goal_position = position
        if self.torque_enabled and self.mode in POSITION_MODES and self.profile_velocity == 0:
            self._position = position

    def set_profile(self, acceleration: float, velocity: float) -> None:
        self.profile_velocity = velocity

    def advance(self, dt: float) -> None:
        if not self.torque_enabled:
            self._velocity = 0.0
            return
        if self.mode in (ActuatorMode.VELOCITY, ActuatorMode.PWM, ActuatorMode.CURRENT):
            self._velocity = self._free_speed()
            self._position += self._velocity * dt
        elif self.profile_velocity > 0:
            step = math.copysign(min(abs(self.goal_position - self._position), self.profile_velocity * dt),
                                 self.goal_position - self._position)
            self._velocity = step / dt if dt > 0 else 0.0
            self._position += step
        else:
            self._position = self.goal_position
            self._velocity = 0.0

    @property
    def present_position(self) -> float:
        return self._position

    @property
    def present_velocity(self) -> float:
        return self._velocity

    def _free_speed(self) -> float:
        if self.mode == ActuatorMode.VELOCITY:
            return self.goal_velocity
        top = self.supply_voltage / self.rated_voltage * self.no_load_speed
        if self.mode == ActuatorMode.PWM:
            return self.goal_pwm * top
        return math.copysign(abs(self.goal_pwm) * top, self.goal_current) if self.goal_current else 0.0

    @property
    def present_torque(self) -> float:
        return 0.0

    @property
    def present_pwm(self) -> float:
        return self.goal_pwm if self.torque_enabled and self.mode == ActuatorMode.PWM else 0.0

    @property
    def moving(self) -> bool:
        return abs(self._velocity) > _MOVING_THRESHOLD
