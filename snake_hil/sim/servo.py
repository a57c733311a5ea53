"""Dynamixel servo model for the PyBullet plant, in SI units, vectorised over all servos.

Per physics step :meth:`ServoBank.motor_commands` turns each servo's state (torque enable,
operating mode, goals, profiles, supply) into a velocity target and a torque limit for PyBullet's
joint motor; :meth:`ServoBank.observe` stores what the servo's sensors read back.

The motor is a DC motor behind its gearbox, per servo (each model's envelope, set by the emulated
device from its model file; the MX-64's at 12 V by default): at a duty d of the supply V the output
torque is ``stall_torque * (d V / V_rated - w / no_load_speed)`` -- the linear torque-speed line,
which also bounds every mode (|Goal PWM| is the duty limit, and a low supply lowers both the torque
and the top speed).

Modelled operating modes (Operating Mode values): current (0: the torque of Goal Current, within the
line), velocity (1), position (3) and extended position (4), current-based position (5: the position
loop with its torque capped at Goal Current), PWM (16: the duty of Goal PWM, the line itself).
Goal Velocity is quantised to 0.229 rpm and Goal Position to 4096 ticks per turn (the MX and X
registers' resolution); Present Position to 4096 ticks per turn (after the encoder noise, if any)
and Present Velocity to 0.229 rpm; Profile Acceleration (velocity ramp) and Profile Velocity
(position mode speed cap); torque disable (the gearbox then holds with ``holding_friction`` only);
current from torque (stall current at stall torque); the duty (Present PWM) from torque and speed.
The position loop is a proportional velocity command with gain ``position_gain`` = Position P
Gain / 128 x ``position_gain_scale`` [1/s] -- ROBOTIS does not publish the real PID, so this is a
documented approximation; the inner current loop is taken as ideal (the torque follows at once).
Not modelled: backlash, heating, the motor's inductance, the PID gains' registers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from snake_hil.config import require_positive
from snake_hil.model.actuator import ActuatorMode
from snake_hil.model.geometry import FloatArray
from snake_hil.wire.dynamixel.control_table import MX64_P2

__all__ = ["ActuatorMode", "Mx64Params", "ServoBank", "ServoHandle"]

@dataclass(frozen=True)
class Mx64Params:
    """Electrical and mechanical constants of one MX-64 (12 V unless changed); the defaults are the
    control table's (model 311): its motor envelope and the resolution of its registers."""

    stall_torque: float = MX64_P2.stall_torque  # N m
    no_load_speed: float = MX64_P2.no_load_speed  # rad/s
    stall_current: float = MX64_P2.stall_current  # A
    rated_voltage: float = MX64_P2.rated_voltage  # V, where the three figures above hold
    velocity_unit: float = MX64_P2.scale("Goal Velocity")  # rad/s per Goal/Present Velocity unit
    ticks_per_turn: int = round(2.0 * math.pi / MX64_P2.scale("Present Position"))
    #: default Position P Gain register value (Protocol 2.0)
    position_p_gain: int = 850
    #: position loop: velocity command per rad of error = P / 128 * this [1/s]
    position_gain_scale: float = 4.0
    #: torque the unpowered 200:1 gearbox resists with when torque is disabled [N m] (estimate)
    holding_friction: float = 1.0

    def __post_init__(self) -> None:
        require_positive(self, "stall_torque", "no_load_speed", "stall_current", "rated_voltage", "velocity_unit",
                         "ticks_per_turn", "position_gain_scale")

    @property
    def position_unit(self) -> float:
        return 2.0 * math.pi / self.ticks_per_turn


class ServoBank:
    """State of every servo of the robot; index j is the j-th actuated joint of the plant."""

    def __init__(self, names: list[str], params: Mx64Params | None = None) -> None:
        self.names = list(names)
        self.params = params or Mx64Params()
        p = self.params
        k = len(self.names)
        # the motor of each servo (its model's envelope at the rated voltage) and its supply
        self.stall_torque = np.full(k, p.stall_torque)  # [N m]
        self.no_load_speed = np.full(k, p.no_load_speed)  # [rad/s]
        self.stall_current = np.full(k, p.stall_current)  # [A]
        self.rated_voltage = np.full(k, p.rated_voltage)  # [V]
        self.supply_voltage = np.full(k, p.rated_voltage)  # [V]
        self.goal_current = np.full(k, math.inf)  # [A], signed; inf: no current limit
        self.goal_pwm = np.ones(k)  # duty in [-1, 1]: the command in PWM mode, its limit otherwise
        self.torque_enabled = np.zeros(k, dtype=bool)
        self.mode = np.full(k, int(ActuatorMode.POSITION))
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

    def set_mode(self, index: int | slice | FloatArray, mode: ActuatorMode) -> None:
        self.mode[index] = int(mode)
        self._setpoint_velocity[index] = 0.0

    def set_torque(self, index: int | slice | FloatArray, enabled: bool) -> None:
        self.torque_enabled[index] = enabled
        if not enabled:
            self._setpoint_velocity[index] = 0.0

    def set_goal_current(self, index: int | slice | FloatArray, current: FloatArray | float) -> None:
        """Goal Current [A]: the current (torque) in current mode, the cap in current-based position."""
        self.goal_current[index] = current

    def set_goal_pwm(self, index: int | slice | FloatArray, duty: FloatArray | float) -> None:
        """Goal PWM as a duty in [-1, 1]: the command in PWM mode, the duty limit in the others."""
        self.goal_pwm[index] = np.clip(duty, -1.0, 1.0)

    def set_supply(self, index: int | slice | FloatArray, voltage: FloatArray | float) -> None:
        """The supply at the servo [V]: the torque-speed line scales with it (0 V: no torque at all)."""
        volts = np.asarray(voltage, dtype=float)
        if not (np.all(np.isfinite(volts)) and np.all(volts >= 0)):
            raise ValueError(f"supply voltage {voltage!r} V must be finite and >= 0")
        self.supply_voltage[index] = volts

    def set_motor(self, index: int | slice | FloatArray, stall_torque: float, no_load_speed: float,
                  stall_current: float, rated_voltage: float) -> None:
        """The motor envelope of the servo's model at its rated voltage (the supply starts there)."""
        if min(stall_torque, no_load_speed, stall_current, rated_voltage) <= 0:
            raise ValueError(f"motor envelope must be positive: stall torque {stall_torque} N m, no-load speed "
                             f"{no_load_speed} rad/s, stall current {stall_current} A, rated {rated_voltage} V")
        self.stall_torque[index] = stall_torque
        self.no_load_speed[index] = no_load_speed
        self.stall_current[index] = stall_current
        self.rated_voltage[index] = rated_voltage
        self.supply_voltage[index] = rated_voltage

    # --- physics interface ---------------------------------------------------------------
    def motor_commands(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """Velocity targets and torque limits for the joint motors for the next step of ``dt``."""
        p = self.params
        stall, top = self.stall_torque, self.no_load_speed
        mode = self.mode
        # the voltage the duty limit leaves, as a fraction of the rated voltage
        headroom = np.abs(self.goal_pwm) * self.supply_voltage / self.rated_voltage
        fastest = headroom * top
        position_mode = ((mode == int(ActuatorMode.POSITION)) | (mode == int(ActuatorMode.EXTENDED_POSITION))
                         | (mode == int(ActuatorMode.CURRENT_BASED_POSITION)))
        wanted = np.where(position_mode, self.position_gain * (self.goal_position - self.position), self.goal_velocity)
        cap = np.where(position_mode & (self.profile_velocity > 0), self.profile_velocity, fastest)
        wanted = np.clip(wanted, -cap, cap)
        ramp = self.profile_acceleration > 0
        if ramp.any():
            step = self.profile_acceleration * dt
            change = np.clip(wanted - self._setpoint_velocity, -step, step)
            wanted = np.where(ramp, self._setpoint_velocity + change, wanted)
        self._setpoint_velocity = np.where(self.torque_enabled, wanted, 0.0)
        speed = np.abs(self.velocity)
        driving = (self._setpoint_velocity - self.velocity) * self.velocity >= 0  # pushing along the motion
        line = stall * np.maximum(0.0, headroom - speed / top)
        target = self._setpoint_velocity
        limit = np.where(driving, line, stall)
        per_amp = stall / self.stall_current
        current_based = mode == int(ActuatorMode.CURRENT_BASED_POSITION)
        if current_based.any():
            limit = np.where(current_based, np.minimum(limit, np.abs(self.goal_current) * per_amp), limit)
        current = mode == int(ActuatorMode.CURRENT)
        if current.any():  # the torque of Goal Current, as far as the line allows, towards the top speed
            torque = np.where(np.isfinite(self.goal_current), self.goal_current * per_amp, stall)
            sign = np.sign(torque)
            available = stall * np.maximum(0.0, headroom - sign * self.velocity / top)
            target = np.where(current, sign * fastest, target)
            limit = np.where(current, np.minimum(np.abs(torque), available), limit)
        pwm = mode == int(ActuatorMode.PWM)
        if pwm.any():  # the line at the commanded duty: towards its no-load speed, with its torque
            drive = self.goal_pwm * self.supply_voltage / self.rated_voltage
            target = np.where(pwm, drive * top, target)
            limit = np.where(pwm, stall * np.abs(drive - self.velocity / top), limit)
        target = np.where(self.torque_enabled, target, 0.0)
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
        amps_per_nm = self.stall_current / self.stall_torque
        out: FloatArray = np.where(self.torque_enabled, self.torque * amps_per_nm, 0.0)
        return out

    @property
    def present_pwm(self) -> FloatArray:
        """The duty the driver applies, in [-1, 1]: Goal PWM in PWM mode; otherwise the voltage the
        torque and speed take on the motor's line, within the duty limit (0 with the torque off)."""
        volts = (self.torque / self.stall_torque + self.velocity / self.no_load_speed) * self.rated_voltage
        supply = self.supply_voltage
        ratio = np.divide(volts, supply, out=np.zeros_like(volts), where=supply > 0)  # no supply: no duty
        duty = np.clip(ratio, -np.abs(self.goal_pwm), np.abs(self.goal_pwm))
        duty = np.where(self.mode == int(ActuatorMode.PWM), self.goal_pwm, duty)
        out: FloatArray = np.where(self.torque_enabled, duty, 0.0)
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

    def set_mode(self, mode: ActuatorMode) -> None:
        self.bank.set_mode(self.index, mode)

    def set_goal_velocity(self, velocity: float) -> None:
        self.bank.set_goal_velocity(self.index, velocity)

    def set_goal_position(self, position: float) -> None:
        self.bank.set_goal_position(self.index, position)

    def set_profile(self, acceleration: float, velocity: float) -> None:
        """Profile Acceleration [rad/s^2] and Profile Velocity [rad/s]; 0 means unlimited."""
        self.bank.profile_acceleration[self.index] = acceleration
        self.bank.profile_velocity[self.index] = velocity

    def set_goal_current(self, current: float) -> None:
        self.bank.set_goal_current(self.index, current)

    def set_goal_pwm(self, duty: float) -> None:
        self.bank.set_goal_pwm(self.index, duty)

    def set_supply(self, voltage: float) -> None:
        self.bank.set_supply(self.index, voltage)

    def set_motor(self, stall_torque: float, no_load_speed: float, stall_current: float, rated_voltage: float) -> None:
        self.bank.set_motor(self.index, stall_torque, no_load_speed, stall_current, rated_voltage)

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
        bank, j = self.bank, self.index
        if not bank.torque_enabled[j]:
            return 0.0
        return float(bank.torque[j] * (bank.stall_current[j] / bank.stall_torque[j]))

    @property
    def present_pwm(self) -> float:
        bank, j = self.bank, self.index
        if not bank.torque_enabled[j]:
            return 0.0
        limit = abs(float(bank.goal_pwm[j]))
        if bank.mode[j] == int(ActuatorMode.PWM):
            return float(bank.goal_pwm[j])
        supply = bank.supply_voltage[j]
        if supply <= 0:
            return 0.0
        line = bank.torque[j] / bank.stall_torque[j] + bank.velocity[j] / bank.no_load_speed[j]
        return float(min(limit, max(-limit, line * bank.rated_voltage[j] / supply)))

    @property
    def moving(self) -> bool:
        bank = self.bank
        return bool(np.abs(bank.velocity[self.index]) > 10 * bank.params.velocity_unit)
