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
The position loop is a PID on the output's error e = Goal Position - position (the encoder is on
the output shaft) that commands a velocity v = ``KPP e + KPI integral(e dt) - KPD w``, with ROBOTIS'
register scalings (e-Manual, X and MX(2.0) series: KPP = Position P Gain / 128, KPI = Position I
Gain / 65536, KPD = Position D Gain / 16), each times ``position_gain_scale`` -- the mapping from
the registers' loop to a velocity command is not published: a documented approximation, fitted
from a recording. The integral runs over the physics step, is cleared when the torque goes off or
the mode changes, and is bounded so that its term never exceeds the top speed (anti-windup). The D
term is on the joint's rate w (derivative on measurement), taken at the step's end: the joint motor
reaches its commanded rate within the step, so w = v and v = (P + I terms) / (1 + KPD) -- the
rate of the step before would make a loop that alternates and diverges once KPD >= 1 (D >= 4 at
the default scale). The defaults are the MX-64(2.0) control table's (P 850, I 0, D 0): a
proportional loop. The inner current loop is taken as ideal (the torque follows at once).

Gear backlash (``backlash`` > 0, the output's total free play b): the gearbox couples the motor side
m (output-referred) and the output y only at the ends of its gap, |y - m| = b/2, and a tooth flank
only pushes. In contact the joint motor drives the output at the motor's commanded velocity with
the torque line (as without backlash); a flank lets go when the motor would have to pull the output
(its torque turns against the flank). Inside the gap the output is free -- its joint motor gets no
torque at all (the output bearing's friction is not modelled) -- and the motor side, unloaded, turns
at its commanded velocity. When the gap closes within a step (the output coasting, the motor side
at its command), that step's velocity target lands the output on the flank at the step's end: an
inelastic impact without penetration. A flank let go of at the step before is not closed so, only
once a step shows the output back at it (no chattering on a flank a load pulls the output away
from); an output pushed into a flank by a force drags the motor side with it. With the torque off
the motor side stands still and the gearbox's friction acts only at a flank. Vectorised and
deterministic; backlash 0 skips all of this (the model without it). A plant that places its joints
calls :meth:`ServoBank.reset_internal_state`, which centres every gap.
Not modelled: heating, the motor's inductance, the per-mode gains a write of Operating Mode sets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from snake_hil.config import ConfigError, require_positive
from snake_hil.model.actuator import ActuatorMode
from snake_hil.model.geometry import FloatArray
from snake_hil.wire.dynamixel.control_table import MX64_P2

__all__ = ["ActuatorMode", "Mx64Params", "ServoBank", "ServoHandle"]

#: ROBOTIS' scalings of the Position P / I / D Gain registers (e-Manual, X and MX(2.0) series):
#: KPP = P / 128, KPI = I / 65536, KPD = D / 16
POSITION_P_DIVISOR = 128.0
POSITION_I_DIVISOR = 65536.0
POSITION_D_DIVISOR = 16.0
#: the servo's own control period as the D term's time base (unpublished; the e-Manual says the
#: gains include the sampling time): KPD x this is the loop's derivative gain. Without it the
#: XL430-W250's factory D = 4000 would make its loop a thousand times slower than its P alone
POSITION_LOOP_PERIOD = 1e-3
#: a flank lets go when the motor pulls with more than this share of its stall torque (less is
#: the solver's round-off on a joint at constant speed)
RELEASE_TORQUE_SHARE = 1e-6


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
    #: Position P Gain register value at boot (the Protocol 2.0 control table's): KPP = P / 128
    position_p_gain: int = MX64_P2.register("Position P Gain").default
    #: Position I Gain register value at boot: KPI = I / 65536
    position_i_gain: int = MX64_P2.register("Position I Gain").default
    #: Position D Gain register value at boot: KPD = D / 16
    position_d_gain: int = MX64_P2.register("Position D Gain").default
    #: position loop: velocity command per rad of error = KPP x this [1/s] (KPI and KPD alike)
    position_gain_scale: float = 4.0
    #: torque the unpowered 200:1 gearbox resists with when torque is disabled [N m] (estimate)
    holding_friction: float = 1.0
    #: gear backlash: the output's total free play (0: none) [rad]
    backlash: float = 0.0

    def __post_init__(self) -> None:
        require_positive(self, "stall_torque", "no_load_speed", "stall_current", "rated_voltage", "velocity_unit",
                         "ticks_per_turn", "position_gain_scale")
        for name in ("position_p_gain", "position_i_gain", "position_d_gain", "holding_friction", "backlash"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < math.inf:
                raise ConfigError(name, value, "must be a finite number >= 0")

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
        # the position loop: velocity command per rad of error, per rad s of its integral, per rad/s of rate
        self.position_gain = np.zeros(k)  # [1/s]
        self.position_integral_gain = np.zeros(k)  # [1/s^2]
        self.position_derivative_gain = np.zeros(k)  # [1]
        self.set_position_gains(slice(None), p.position_p_gain, p.position_i_gain, p.position_d_gain)
        self._error_integral = np.zeros(k)  # [rad s]
        self._setpoint_velocity = np.zeros(k)  # after the acceleration profile
        # the gearbox (backlash > 0): its motor side, output-referred [rad], and which flank is in
        # contact: +1 the one that pushes the output the positive way (y - m = -b/2), -1 the other, 0 none
        self._half_backlash = p.backlash / 2.0
        self.motor_side = np.zeros(k)
        self.gear_contact = np.zeros(k, dtype=np.int8)
        self._released = np.zeros(k, dtype=np.int8)  # the flank let go of at the last step, if any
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
        self._error_integral[index] = 0.0

    def set_torque(self, index: int | slice | FloatArray, enabled: bool) -> None:
        self.torque_enabled[index] = enabled
        if not enabled:
            self._setpoint_velocity[index] = 0.0
            self._error_integral[index] = 0.0

    def set_position_gains(self, index: int | slice | FloatArray, p: FloatArray | float, i: FloatArray | float,
                           d: FloatArray | float) -> None:
        """Position P, I and D Gain as register values: the loop's gains are KPP = P / 128, KPI =
        I / 65536 and KPD = D / 16 (times :data:`POSITION_LOOP_PERIOD`), each times
        ``position_gain_scale``."""
        registers = [np.asarray(value, dtype=float) for value in (p, i, d)]
        if not all(np.all(np.isfinite(value) & (value >= 0)) for value in registers):
            raise ValueError(f"position gains P {p!r}, I {i!r}, D {d!r} must be finite register values >= 0")
        scale = self.params.position_gain_scale
        self.position_gain[index] = registers[0] / POSITION_P_DIVISOR * scale
        self.position_integral_gain[index] = registers[1] / POSITION_I_DIVISOR * scale
        self.position_derivative_gain[index] = registers[2] / POSITION_D_DIVISOR * POSITION_LOOP_PERIOD * scale

    def reset_internal_state(self) -> None:
        """Forget what the servos' insides keep of earlier motion: each gearbox's motor side centred on
        its output, out of contact, and the position loops' error integrals cleared. A plant calls
        it when it places the joints (a reset); the registers' state (torque, mode, goals, gains) stays."""
        self.motor_side = self.position.copy()
        self.gear_contact[:] = 0
        self._released[:] = 0
        self._error_integral[:] = 0.0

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
        error = self.goal_position - self.position
        loop = self.position_gain * error
        if self.position_integral_gain.any() or self.position_derivative_gain.any():
            # the D term on the joint's rate at the step's end, which is the command itself
            integral = self._integral_term(error, dt, position_mode, fastest)
            loop = (loop + integral) / (1.0 + self.position_derivative_gain)
        wanted = np.where(position_mode, loop, self.goal_velocity)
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
        if self._half_backlash > 0:
            target, force = self._through_gearbox(target, force, dt)
        return target, force

    def _integral_term(self, error: FloatArray, dt: float, position_mode: NDArray[np.bool_],
                       fastest: FloatArray) -> FloatArray:
        """KPI x the error's integral over the steps so far, this one's included; bounded so that
        the term stays within the top speed ``fastest`` (anti-windup); 0 outside the position modes."""
        gain = self.position_integral_gain
        integrating = position_mode & self.torque_enabled & (gain > 0)
        integral = np.where(integrating, self._error_integral + error * dt, 0.0)
        bound = np.divide(fastest, gain, out=np.zeros_like(gain), where=gain > 0)
        self._error_integral = np.clip(integral, -bound, bound)
        out: FloatArray = gain * self._error_integral
        return out

    def _through_gearbox(self, motor_velocity: FloatArray, force: FloatArray,
                         dt: float) -> tuple[FloatArray, FloatArray]:
        """The joint motors' targets and torque limits through the gearbox's gap (see the module
        docstring): in contact as the motor commands; in the gap no torque, the motor side turning
        at ``motor_velocity``; closing within this step, the target that lands the output on the flank."""
        h = self._half_backlash
        free = self.gear_contact == 0
        if not free.any():
            return motor_velocity, force
        motor_next = self.motor_side + motor_velocity * dt
        closing = _flank(self.position + self.velocity * dt - motor_next, h)  # at the step's end, the output coasting
        # a flank let go of at the last step closes again only once a step shows the output back at it
        closing[~free | (closing == self._released)] = 0
        coasting = free & (closing == 0)
        self.motor_side = np.where(free, motor_next, self.motor_side)
        self.gear_contact = self.gear_contact + closing
        landing = (motor_next - closing * h - self.position) / dt  # reaches y = m - contact b/2 at the end
        target = np.where(free, landing, motor_velocity)
        target[coasting] = 0.0
        return target, np.where(coasting, 0.0, force)

    def _settle_gearbox(self) -> None:
        """After a step: an engaged motor side rides with its output; a flank the motor pulled on lets
        go; a coasting output that reached (or was pushed past) a flank engages it, dragging the
        motor side to the flank."""
        h = self._half_backlash
        y = self.position
        contact = self.gear_contact
        engaged = contact != 0
        motor = np.where(engaged, y + contact * h, self.motor_side)
        pulled = contact * self.torque < -RELEASE_TORQUE_SHARE * self.stall_torque
        self._released = contact * pulled
        contact = np.where(engaged, contact * ~pulled, _flank(y - motor, h))
        self.motor_side = np.where(contact != 0, y + contact * h, motor)
        self.gear_contact = contact

    def observe(self, position: FloatArray, velocity: FloatArray, torque: FloatArray) -> None:
        """Store the joint state after a physics step (true values) and what the encoders read."""
        self.position[:] = position
        self.velocity[:] = velocity
        self.torque[:] = torque
        if self._half_backlash > 0:
            self._settle_gearbox()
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


def _flank(gap: FloatArray, half_backlash: float) -> NDArray[np.int8]:
    """The flank a gap y - m reaches: +1 at -b/2 or below (the one that pushes the output the positive
    way), -1 at +b/2 or above, 0 inside."""
    out: NDArray[np.int8] = (gap <= -half_backlash).view(np.int8) - (gap >= half_backlash).view(np.int8)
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

    def set_position_gains(self, p: int, i: int, d: int) -> None:
        """Position P, I and D Gain register values (X / MX(2.0) scaling, see :meth:`ServoBank.set_position_gains`)."""
        self.bank.set_position_gains(self.index, p, i, d)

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
