"""An emulated Dynamixel's protections: Hardware Error Status with Shutdown, and the Bus Watchdog."""

from __future__ import annotations

import math

from snake_hil.emulator.dynamixel.codes import HW_OVERLOAD, P1_OVERLOAD
from snake_hil.emulator.dynamixel.state import DeviceState
from snake_hil.model.actuator import ActuatorMode
from snake_hil.wire.dynamixel.control_table import OperatingMode


class ServoProtection(DeviceState):
    """Hardware errors and the Bus Watchdog (a part of :class:`DynamixelDevice`)."""

    def _shut_down(self) -> bool:
        if self.protocol == 2:
            return bool(self.memory.get("Hardware Error Status") & self.memory.get("Shutdown"))
        return bool(self._p1_hw_error & self.memory.get("Shutdown"))

    def raise_hardware_error(self, bits: int) -> None:
        """Set Hardware Error Status bits; an error in Shutdown turns torque off until REBOOT."""
        if self.protocol == 2:
            self.memory.set("Hardware Error Status", self.memory.get("Hardware Error Status") | bits)
        else:
            self._p1_hw_error |= P1_OVERLOAD if bits & HW_OVERLOAD else bits
        if self._shut_down():
            self.memory.set("Torque Enable", 0)
            self.backend.set_torque(False)

    def _clear_watchdog(self) -> None:
        """Bus Watchdog written: the error is cleared, and a current or PWM mode it stopped drives again."""
        if self.watchdog_expired and self._p2 and self.memory.data[self._mode_at] in (OperatingMode.CURRENT,
                                                                                     OperatingMode.PWM):
            self.backend.set_mode(self._backend_mode())
        self.watchdog_expired = False

    def touches_watchdog(self, address: int, length: int) -> bool:
        """Whether a write of these bytes covers what the Bus Watchdog depends on (its own register
        or Torque Enable)."""
        if not self._p2:
            return False
        if self._touches_indirect(address, length):  # its targets may be (conservatively: yes)
            return True
        end = address + length
        return address <= self._torque_at < end or address <= self._watchdog_at < end

    def watchdog_deadline(self) -> float:
        """When :meth:`check_watchdog` could first stop this servo, as things stand (inf: it cannot,
        until an instruction or a fault changes its Torque Enable, Bus Watchdog or last contact)."""
        if not self._p2 or self.watchdog_expired:
            return math.inf
        data = self.memory.data
        period = data[self._watchdog_at]
        if data[self._torque_at] != 1 or not 0 < period <= 127:
            return math.inf
        return self.last_contact + period * self._watchdog_unit

    def check_watchdog(self, now: float) -> None:
        """Stop the servo when the host has been silent longer than Bus Watchdog (2.0)."""
        if not self._p2 or self.watchdog_expired:
            return
        data = self.memory.data
        if data[self._torque_at] != 1:  # torque off
            return
        period = data[self._watchdog_at]
        if 0 < period <= 127 and now - self.last_contact > period * self._watchdog_unit:
            self.watchdog_expired = True
            self.memory.set("Bus Watchdog", 255)  # reads as -1
            self.memory.set("Goal Velocity", 0)
            self.backend.set_goal_velocity(0.0)
            self.backend.set_goal_position(self.backend.present_position)
            if data[self._mode_at] in (OperatingMode.CURRENT, OperatingMode.PWM):
                # "the DYNAMIXEL will stop": without a position or velocity goal, braked to rest (a
                # modelling choice; Goal Current / PWM keep their values, read-only until cleared)
                self.backend.set_mode(ActuatorMode.VELOCITY)
