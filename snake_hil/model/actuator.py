"""What a servo motor can be told to hold, whatever bus commands it: the actuator modes.

The plant's servo model (:mod:`snake_hil.sim.servo`) and the emulated devices' backends
(:mod:`snake_hil.emulator.backend`) simulate these; each bus maps its own modes onto them (a
Dynamixel's Operating Mode register, a CiA 402 drive's modes of operation). The numbers are this
package's own, not any bus's register values.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["ActuatorMode"]


class ActuatorMode(IntEnum):
    """current (torque), velocity, position (one turn), extended (multi-turn) position, position with
    a current limit, and open-loop PWM (a duty)."""

    CURRENT = 1
    VELOCITY = 2
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 6


#: the modes that hold a goal position
POSITION_MODES = (ActuatorMode.POSITION, ActuatorMode.EXTENDED_POSITION, ActuatorMode.CURRENT_BASED_POSITION)
