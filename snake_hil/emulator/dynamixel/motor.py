"""An emulated Dynamixel's binding to its backend: the present state filled from it (raw units, the
wiring's direction and zero offset), goals, modes and profiles applied to it, the supply and temperature."""

from __future__ import annotations

import math

from snake_hil.emulator.dynamixel.codes import HW_OVERHEAT, HW_VOLTAGE
from snake_hil.emulator.dynamixel.state import DeviceState, PositionGainBackend
from snake_hil.model.actuator import ActuatorMode
from snake_hil.wire.dynamixel.control_table import OperatingMode

#: Moving Status's In-Position: within this many pulses of Goal Position, at rest (a modelling choice)
IN_POSITION_PULSES = 2
#: Operating Mode register values -> what the backend simulates (the modes by their names)
_MODE_OF = {int(mode): ActuatorMode[mode.name] for mode in OperatingMode}
#: the position loop's gain registers (Protocol 2.0), in the order the backend takes them
_POSITION_GAINS = ("Position P Gain", "Position I Gain", "Position D Gain")


def _p1_signed(value: int) -> int:
    """Protocol 1.0 speed/load encoding: magnitude in bits 0-9, bit 10 set for CW (negative)."""
    magnitude = min(abs(value), 1023)
    return magnitude | (0x400 if value < 0 else 0)



class MotorBinding(DeviceState):
    """Registers <-> the joint in SI (a part of :class:`DynamixelDevice`)."""

    def refresh(self, address: int = 0, length: int | None = None) -> None:
        """Copy the backend's present state into the control table (raw units).

        With ``address`` and ``length``: only the present-state registers that overlap those bytes
        (what a read of them returns; the backend's other values are not even asked for).
        """
        span = (address, self.spec.size - address if length is None else length)
        fillers = self._refresh_plans.get(span)
        if fillers is None:
            end = address + span[1]
            wanted = {name for name, start, stop in self._present if start < end and address < stop}
            # in the order of the full refresh (position, velocity, torque, moving)
            fillers = tuple(self._fillers[name] for name, _, _ in self._present if name in wanted)
            if len(self._refresh_plans) < 64:
                self._refresh_plans[span] = fillers
        for fill in fillers:
            fill()

    def _fill_position(self) -> None:
        cfg = self.config
        raw = cfg.zero_offset + cfg.direction * round(self.backend.present_position / self._position_unit)
        if self._p2:
            self.memory.set("Present Position", raw - self._turn_offset)
        else:
            self.memory.set("Present Position", max(0, min(self._position_max, raw - self._turn_offset)))

    def _fill_velocity(self) -> None:
        velocity = self.config.direction * self.backend.present_velocity
        raw_velocity = round(velocity / self._velocity_unit)
        if self._p2:
            self.memory.set("Present Velocity", raw_velocity)
        else:
            self.memory.set("Present Speed", _p1_signed(raw_velocity))

    def _fill_torque(self) -> None:
        torque = self.config.direction * self.backend.present_torque if self.torque_on else 0.0
        spec = self.spec
        if self._p2 and self._current_sensing:  # the current that torque takes (linear to stall)
            reg = spec.register("Present Current")
            current = round(torque / spec.stall_torque * spec.stall_current / reg.scale)
            self.memory.set("Present Current", max(reg.minimum, min(reg.maximum, current)))
        elif self._p2:  # Present Load: 0.1 % of the stall torque, signed
            reg = spec.register("Present Load")
            load = round(torque / spec.stall_torque * 1000)
            self.memory.set("Present Load", max(reg.minimum, min(reg.maximum, load)))
        else:
            self.memory.set("Present Load", _p1_signed(round(torque / spec.stall_torque * 1023)))

    def _fill_moving(self) -> None:
        self.memory.set("Moving", 1 if self.backend.moving else 0)

    def _fill_moving_status(self) -> None:
        """Moving Status (2.0): the profile type (bits 4-5: none, rectangular, triangular or trapezoidal,
        from Profile Velocity / Acceleration and the distance still to go), Profile Ongoing (bit 1:
        the backend moving towards a Goal Position) and, in the position modes, In-Position (bit 0:
        not moving and within ``IN_POSITION_PULSES`` of the goal; the e-Manual gives no threshold,
        this is a modelling choice). Following Error (bit 3) is not modelled."""
        m = self.memory
        velocity, acceleration = m.get("Profile Velocity"), m.get("Profile Acceleration")
        self._fill_position()
        to_go = abs(m.get("Goal Position") - m.get("Present Position"))
        position_mode = m.data[self._mode_at] in (3, 4, 5)
        if velocity == 0:
            profile = 0x00
        elif acceleration == 0:
            profile = 0x10
        else:  # triangular when speeding up and slowing down would take more than the distance left
            v = velocity * self.spec.scale("Profile Velocity")
            a = acceleration * self.spec.scale("Profile Acceleration")
            profile = 0x20 if v * v / a > to_go * self._position_unit else 0x30
        moving = bool(self.backend.moving)
        status = profile | (0x02 if moving and position_mode else 0)
        if position_mode and not moving and to_go <= IN_POSITION_PULSES:
            status |= 0x01
        m.set("Moving Status", status)

    def _fill_pwm(self) -> None:
        """Present PWM: the backend's duty, full duty being PWM Limit's largest value (885 = 100 %)."""
        reg = self.spec.register("Present PWM")
        duty = self.config.direction * self.backend.present_pwm if self.torque_on else 0.0
        self.memory.set("Present PWM", max(reg.minimum, min(reg.maximum, round(duty * self._full_duty))))

    def _fill_voltage(self) -> None:
        name = "Present Input Voltage" if self._p2 else "Present Voltage"
        reg = self.spec.register(name)
        self.memory.set(name, max(reg.minimum, min(reg.maximum, round(self.input_voltage / reg.scale))))

    def _fill_temperature(self) -> None:
        reg = self.spec.register("Present Temperature")
        self.memory.set("Present Temperature", max(reg.minimum, min(reg.maximum, round(self.temperature))))

    def _fill_tick(self) -> None:
        """Realtime Tick: milliseconds of the bus clock at the last instruction, modulo 32768."""
        self.memory.set("Realtime Tick", int(self.last_contact * 1000.0) % 32768)

    @property
    def input_voltage(self) -> float:
        return self._input_voltage

    @property
    def temperature(self) -> float:
        return self._temperature

    def set_supply(self, voltage: float | None = None, temperature: float | None = None) -> None:
        """Change the supply voltage [V] or the internal temperature [C]. Outside the Min/Max Voltage
        Limit sets the Input Voltage error, above the Temperature Limit the Overheating error (what
        Shutdown lists among them turns the torque off until REBOOT, as for any hardware error)."""
        if voltage is not None:
            if not (math.isfinite(voltage) and voltage >= 0):
                raise ValueError(f"servo {self.id}: supply voltage {voltage!r} V must be a finite number >= 0")
            self._input_voltage = float(voltage)
        self.backend.set_supply(self._input_voltage)
        if temperature is not None:
            self._temperature = float(temperature)
        m, spec = self.memory, self.spec
        bad_voltage = False
        if spec.has("Min Voltage Limit") and spec.has("Max Voltage Limit"):
            scale = spec.scale("Min Voltage Limit")
            low, high = m.get("Min Voltage Limit") * scale, m.get("Max Voltage Limit") * scale
            bad_voltage = not low - 1e-9 <= self._input_voltage <= high + 1e-9
        too_hot = self._temperature > m.get("Temperature Limit")
        if not self._p2:  # 1.0 has no REBOOT: its error bits follow the conditions
            self._p1_hw_error &= ~(HW_VOLTAGE | HW_OVERHEAT)
        if bad_voltage:
            self.raise_hardware_error(HW_VOLTAGE)
        if too_hot:
            self.raise_hardware_error(HW_OVERHEAT)

    def _apply(self, name: str) -> None:
        m, cfg, backend = self.memory, self.config, self.backend
        if name == "Torque Enable":
            enabled = m.get("Torque Enable") == 1 and not self._shut_down()
            if not enabled:
                m.set("Torque Enable", 0)
            elif self.protocol == 2 and m.get("Operating Mode") == 3:
                self._single_turn()
            backend.set_torque(enabled)
        elif name in ("Operating Mode", "CW Angle Limit", "CCW Angle Limit"):
            self._apply_mode()
        elif name == "Goal Velocity":
            backend.set_goal_velocity(cfg.direction * m.get("Goal Velocity") * self._velocity_unit)
        elif name == "Goal Position":
            raw = m.get("Goal Position") + self._turn_offset
            backend.set_goal_position(cfg.direction * (raw - cfg.zero_offset) * self._position_unit)
        elif name in ("Goal Current", "Current Limit"):
            self._apply_goal_current()
        elif name in ("Goal PWM", "PWM Limit"):
            self._apply_goal_pwm()
        elif name in ("Profile Acceleration", "Profile Velocity"):
            accel = m.get("Profile Acceleration") * self.spec.scale("Profile Acceleration")
            backend.set_profile(accel, m.get("Profile Velocity") * self.spec.scale("Profile Velocity"))
        elif name == "Moving Speed":
            speed = m.get("Moving Speed")
            if self._wheel_mode():
                magnitude = (speed & 0x3FF) * self._velocity_unit
                sign = -1.0 if speed & 0x400 else 1.0
                backend.set_goal_velocity(cfg.direction * sign * magnitude)
            else:
                backend.set_profile(0.0, (speed & 0x3FF) * self._velocity_unit)
        elif name == "Bus Watchdog":
            self._clear_watchdog()
        elif name in _POSITION_GAINS:
            self._apply_position_gains()

    def _wheel_mode(self) -> bool:
        return self.protocol == 1 and self.memory.get("CW Angle Limit") == 0 and self.memory.get("CCW Angle Limit") == 0

    def _p1_joint_mode(self) -> bool:
        """Protocol 1.0 joint mode: neither wheel mode (both limits 0) nor multi-turn (both 4095)."""
        if self.protocol != 1:
            return False
        cw, ccw = self.memory.get("CW Angle Limit"), self.memory.get("CCW Angle Limit")
        return not (cw == ccw == 0 or cw == ccw == 4095)

    def _apply_mode(self) -> None:
        """A write of Operating Mode (or the 1.0 angle limits): the backend's mode; on 2.0, Profile
        Velocity / Acceleration to 0 and Goal PWM / Goal Current to PWM Limit / Current Limit."""
        m = self.memory
        kind = self._backend_mode()
        if self.protocol == 2:
            mode = m.get("Operating Mode")
            m.set("Profile Acceleration", 0)
            m.set("Profile Velocity", 0)
            self.backend.set_profile(0.0, 0.0)
            for goal, limit in (("Goal PWM", "PWM Limit"), ("Goal Current", "Current Limit")):
                if self.spec.has(goal) and self.spec.has(limit):
                    m.set(goal, m.get(limit))
            if mode == 3:
                self._single_turn()
        self.backend.set_mode(kind)
        self._apply_goal_current()
        self._apply_goal_pwm()

    def _boot_goals(self) -> None:
        """The RAM goals at boot (REBOOT, FACTORY_RESET), registers and backend alike: the mode from
        its register, no profile, Goal PWM / Current at their limits, Goal Velocity 0, Goal Position
        where the joint is (its register is not rewritten), Present Position within one turn, the
        position loop's gains from their registers."""
        self._apply_mode()
        self._apply_position_gains()
        self._single_turn()
        self.backend.set_goal_velocity(0.0)
        self.backend.set_goal_position(self.backend.present_position)

    def _apply_position_gains(self) -> None:
        """Position P / I / D Gain (2.0) to a backend whose position loop takes them, as register
        values. Protocol 1.0's P / I / D Gain stay in the table only: how their scaling (another
        loop, default P 32) maps onto the 2.0 loop's is not published, so the backend keeps its own."""
        backend = self.backend
        if self._p2 and isinstance(backend, PositionGainBackend) and all(map(self.spec.has, _POSITION_GAINS)):
            backend.set_position_gains(*(self.memory.get(name) for name in _POSITION_GAINS))

    def _backend_mode(self) -> ActuatorMode:
        """What the backend simulates for the Operating Mode register (1.0: wheel or joint mode)."""
        if self.protocol == 2:
            return _MODE_OF.get(self.memory.get("Operating Mode"), ActuatorMode.POSITION)
        return ActuatorMode.VELOCITY if self._wheel_mode() else ActuatorMode.POSITION

    def _apply_goal_current(self) -> None:
        """Goal Current (within Current Limit) to the backend in A; without one, no current limit."""
        m, spec = self.memory, self.spec
        if not (spec.has("Goal Current") and spec.has("Current Limit")):
            self.backend.set_goal_current(math.inf)
            return
        raw = max(-m.get("Current Limit"), min(m.get("Current Limit"), m.get("Goal Current")))
        self.backend.set_goal_current(self.config.direction * raw * spec.scale("Goal Current"))

    def _apply_goal_pwm(self) -> None:
        """Goal PWM (within PWM Limit) to the backend as a duty; without one, full duty."""
        m, spec = self.memory, self.spec
        if not (spec.has("Goal PWM") and spec.has("PWM Limit")):
            self.backend.set_goal_pwm(1.0)
            return
        raw = max(-m.get("PWM Limit"), min(m.get("PWM Limit"), m.get("Goal PWM")))
        self.backend.set_goal_pwm(self.config.direction * raw / self._full_duty)

    def _single_turn(self) -> None:
        """Present Position back within one turn (position mode, torque on, reboot)."""
        cfg = self.config
        raw = cfg.zero_offset + cfg.direction * round(self.backend.present_position / self._position_unit)
        self._turn_offset = (raw // 4096) * 4096
