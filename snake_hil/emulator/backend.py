"""What an emulated servo or drive moves: one actuated joint in SI units (joint frame).

The plant's :class:`snake_hil.sim.servo.ServoHandle` and the ideal servo of
:mod:`snake_hil.emulator.dynamixel.device` both fit; the Dynamixel device needs a little more
(:class:`~snake_hil.emulator.dynamixel.device.ServoBackend`), the CiA 402 drive this much.
"""

from __future__ import annotations

from typing import Protocol

from snake_hil.wire.dynamixel.control_table import OperatingMode

__all__ = ["JointBackend"]


class JointBackend(Protocol):
    """Torque, mode, goals and profile in; position, velocity and torque out."""

    def set_torque(self, enabled: bool) -> None: ...
    def set_mode(self, mode: OperatingMode) -> None: ...
    def set_goal_velocity(self, velocity: float) -> None: ...
    def set_goal_position(self, position: float) -> None: ...
    def set_profile(self, acceleration: float, velocity: float) -> None: ...

    @property
    def present_position(self) -> float: ...
    @property
    def present_velocity(self) -> float: ...
    @property
    def present_torque(self) -> float: ...
