"""MX-64 servo model at 12 V for the PyBullet plant, in SI units, vectorised over all servos.

Per physics step :meth:`ServoBank.motor_commands` turns each servo's state (torque enable,
operating mode, goals, profiles) into a velocity target and a torque limit for PyBullet's joint
motor; :meth:`ServoBank.observe` stores what the servo's sensors read back.

Modelled: velocity mode and (extended) position mode; stall torque 6.0 N m and no-load speed
63 rpm with a linear torque-speed line while driving (full stall torque while braking); Goal
Velocity quantised to 0.229 rpm and Goal Position to 4096 ticks per turn (the registers'
resolution); Present Position quantised to 4096 ticks per turn (after the encoder noise, if any)
and Present Velocity to 0.229 rpm; Profile Acceleration (velocity ramp) and Profile Velocity
(position mode speed cap); torque disable (the gearbox then holds with ``holding_friction`` only); current from
torque (4.1 A at stall). The position loop is a proportional velocity command with gain
``position_gain`` = Position P Gain / 128 x ``position_gain_scale`` [1/s] -- ROBOTIS does not
publish the real PID, so this is a documented approximation. Not modelled: backlash (20'),
temperature, voltage sag, the inner current loop, PWM mode.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from snake_hil.config import require_positive
from snake_hil.model.geometry import FloatArray
from snake_hil.wire.dynamixel.control_table import MX64_P2, OperatingMode

__all__ = ["Mx64Params", "OperatingMode", "ServoBank", "ServoHandle"]

@dataclass(frozen=True)
class Mx64Params:
    """Electrical and mechanical constants of one MX-64 (12 V unless changed); the defaults are the
    control table's (model 311): its motor envelope and the resolution of its registers."""

    stall_torque: float = MX64_P2.stall_torque  # N m
    no_load_speed: float = MX64_P2.no_load_speed  # rad/s
    stall_current: float = MX64_P2.stall_current  # A
    velocity_unit: float = MX64_P2.scale("Goal Velocity")  # rad/s per Goal/Present Velocity unit
    ticks_per_turn: int = round(2.0 * math.pi / MX64_P2.scale("Present Position"))
    #: default Position P Gain register value (Protocol 2.0)
    position_p_gain: int = 850
    #: position loop: velocity command per rad of error = P / 128 * this [1/s]
    position_gain_scale: float = 4.0
    #: torque the unpowered 200:1 gearbox resists with when torque is disabled [N m] (estimate)
    holding_friction: float = 1.0

    def __post_init__(self) -> None:
        require_positive(self, "stall_torque", "no_load_speed", "stall_current", "velocity_unit",
                         "ticks_per_turn", "position_gain_scale")

    @property
    def position_unit(self) -> float:
        return 2.0 * math.pi / self.ticks_per_turn


class ServoBank:
    """State of every servo of the robot; index j is the j-th actuated joint of the plant."""

    def __init__(self, names: list[str], params: Mx64Params | None = None) -> None:
        self.names = list(names)
        self.params = params or Mx64Params()
        k = len(self.names)
        self.torque_enabled = np.zeros(k, dtype=bool)
        self.mode = np.full(k, int(OperatingMode.POSITION))
        self.goal_velocity = np.zeros(k)  # quantised [rad/s]
        self.goal_position = np.zeros(k)  # [rad]
        self.profile_acceleration = np.zeros(k)  # [rad/s^2], 0 = unlimited
        self.profile_velocity = np.zeros(k)  # [rad/s], 0 = unlimited
        self.position_gain = np.full(k, self.params.position_p_gain / 128.0 * self.params.position_gain_scale)
        self._setpoint_velocity = np.zeros(k)  # after the acceleration profile
        self.position = np.zeros(k)  # true joint angle [rad]
        self.velocity = np.zeros(k)  # true joint rate [rad/s]
        self.torque = np.zeros(k)  # applied motor torque [N m]
        self._encoder_noise = 0.0
        self._encoder_rng: np.random.Generator | None = None
        self._measured = np.zeros(k)  # what the encoders read: noise, then the tick quantisation

    def set_encoder_noise(self, sigma: float, seed: int) -> None:
        """Gaussian noise [rad] on every encoder reading (drawn once per physics step), seeded."""
        self._encoder_noise = float(sigma)
        self._encoder_rng = np.random.default_rng(seed) if sigma > 0 else None
        self._measure()

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no servo named {name!r} (servos: {', '.join(self.names)})") from None

    def handle(self, name: str) -> ServoHandle:
        return ServoHandle(self, self.index(name))

    # --- commands (SI units) -------------------------------------------------------------
    def quantise_velocity(self, velocity: FloatArray | float) -> FloatArray:
        unit = self.params.velocity_unit
        out: FloatArray = np.round(np.asarray(velocity, dtype=float) / unit) * unit
        return out

    def set_goal_velocity(self, index: int | slice | FloatArray, velocity: FloatArray | float) -> None:
        self.goal_velocity[index] = self.quantise_velocity(velocity)

    def set_goal_position(self, index: int | slice | FloatArray, position: FloatArray | float) -> None:
        """Goal Position is a register of whole encoder ticks (4096 per turn), as on the wire."""
        unit = self.params.position_unit
        self.goal_position[index] = np.round(np.asarray(position, dtype=float) / unit) * unit

    def set_mode(self, index: int | slice | FloatArray, mode: OperatingMode) -> None:
        self.mode[index] = int(mode)
        self._setpoint_velocity[index] = 0.0

    def set_torque(self, index: int | slice | FloatArray, enabled: bool) -> None:
        self.torque_enabled[index] = enabled
        if not enabled:
            self._setpoint_velocity[index] = 0.0

    # --- physics interface ---------------------------------------------------------------
    def motor_commands(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """Velocity targets and torque limits for the joint motors for the next step of ``dt``."""
        p = self.params
        position_mode = self.mode != int(OperatingMode.VELOCITY)
        wanted = np.where(position_mode, self.position_gain * (self.goal_position - self.position), self.goal_velocity)
        cap = np.where(position_mode & (self.profile_velocity > 0), self.profile_velocity, p.no_load_speed)
        wanted = np.clip(wanted, -cap, cap)
        ramp = self.profile_acceleration > 0
        if ramp.any():
            step = self.profile_acceleration * dt
            change = np.clip(wanted - self._setpoint_velocity, -step, step)
            wanted = np.where(ramp, self._setpoint_velocity + change, wanted)
        self._setpoint_velocity = np.where(self.torque_enabled, wanted, 0.0)
        speed = np.abs(self.velocity)
        driving = (self._setpoint_velocity - self.velocity) * self.velocity >= 0  # pushing along the motion
        line = p.stall_torque * np.maximum(0.0, 1.0 - speed / p.no_load_speed)
        limit = np.where(driving, line, p.stall_torque)
        target = np.where(self.torque_enabled, self._setpoint_velocity, 0.0)
        force = np.where(self.torque_enabled, limit, p.holding_friction)
        return target, force

    def observe(self, position: FloatArray, velocity: FloatArray, torque: FloatArray) -> None:
        """Store the joint state after a physics step (true values) and what the encoders read."""
        self.position[:] = position
        self.velocity[:] = velocity
        self.torque[:] = torque
        self._measure()

    def _measure(self) -> None:
        reading = self.position
        if self._encoder_rng is not None:
            reading = reading + self._encoder_rng.normal(0.0, self._encoder_noise, len(reading))
        unit = self.params.position_unit
        self._measured = np.round(reading / unit) * unit

    # --- sensors ---------------------------------------------------------------------------
    @property
    def present_position(self) -> FloatArray:
        """Encoder readings: 4096 ticks per turn, with the configured noise."""
        out: FloatArray = self._measured.copy()
        return out

    @property
    def present_velocity(self) -> FloatArray:
        return self.quantise_velocity(self.velocity)

    @property
    def present_current(self) -> FloatArray:
        amps_per_nm = self.params.stall_current / self.params.stall_torque
        out: FloatArray = np.where(self.torque_enabled, self.torque * amps_per_nm, 0.0)
        return out

    @property
    def moving(self) -> NDArray[np.bool_]:
        """Moving flag: |velocity| above the default Moving Threshold (10 x 0.229 rpm)."""
        out: NDArray[np.bool_] = np.abs(self.velocity) > 10 * self.params.velocity_unit
        return out


@dataclass(frozen=True)
class ServoHandle:
    """One servo of a :class:`ServoBank`: the interface the Dynamixel emulator drives (SI units)."""

    bank: ServoBank
    index: int

    @property
    def name(self) -> str:
        return self.bank.names[self.index]

    def set_torque(self, enabled: bool) -> None:
        self.bank.set_torque(self.index, enabled)

    def set_mode(self, mode: OperatingMode) -> None:
        self.bank.set_mode(self.index, mode)

    def set_goal_velocity(self, velocity: float) -> None:
        self.bank.set_goal_velocity(self.index, velocity)

    def set_goal_position(self, position: float) -> None:
        self.bank.set_goal_position(self.index, position)

    def set_profile(self, acceleration: float, velocity: float) -> None:
        """Profile Acceleration [rad/s^2] and Profile Velocity [rad/s]; 0 means unlimited."""
        self.bank.profile_acceleration[self.index] = acceleration
        self.bank.profile_velocity[self.index] = velocity

    @property
    def torque_enabled(self) -> bool:
        return bool(self.bank.torque_enabled[self.index])

    # the bank's sensor arrays element by element, with the same float64 arithmetic (the emulator
    # asks once per servo and register: the whole arrays each time would cost k times more)
    @property
    def present_position(self) -> float:
        return float(self.bank._measured[self.index])

    @property
    def present_velocity(self) -> float:
        unit = self.bank.params.velocity_unit
        return float(np.round(self.bank.velocity[self.index] / unit) * unit)

    @property
    def present_torque(self) -> float:
        return float(self.bank.torque[self.index]) if self.torque_enabled else 0.0

    @property
    def present_current(self) -> float:
        bank = self.bank
        if not bank.torque_enabled[self.index]:
            return 0.0
        return float(bank.torque[self.index] * (bank.params.stall_current / bank.params.stall_torque))

    @property
    def moving(self) -> bool:
        bank = self.bank
        return bool(np.abs(bank.velocity[self.index]) > 10 * bank.params.velocity_unit)
