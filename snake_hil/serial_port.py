"""The Dynamixel SDK's serial port, with reads that wait for bytes instead of spinning.

``dynamixel_sdk.PortHandler`` opens the device with ``timeout=0`` and the SDK's receive loop polls
``readPort`` until a status packet is whole or its packet timeout passes: a busy loop for every
exchange (1-10 ms a tick, 34 ms for a silent servo). At ``SCHED_FIFO`` that loop would own a core;
on a loaded machine it competes with the very process that must answer. Here ``readPort`` waits
in ``select`` for the next byte, at most until the SDK's own packet timeout, then reads what has
come: the same bytes, the same timeouts, no spinning. Everything else is the SDK's.
"""

from __future__ import annotations

import select
from typing import Any

from dynamixel_sdk import PortHandler


class BlockingSerialPort(PortHandler):
    """A ``PortHandler`` whose reads block until data arrives or the packet timeout passes."""

    def readPort(self, length: int) -> Any:  # noqa: N802  (the SDK's name)
        data = self.ser.read(length)
        if data or not self.packet_timeout:
            return data
        remaining_ms = self.packet_timeout - self.getTimeSinceStart()
        if remaining_ms > 0:
            # one byte's arrival (or the timeout) wakes the SDK's loop, which asks again for the rest
            select.select([self.ser.fileno()], [], [], remaining_ms / 1000.0)
            data = self.ser.read(length)
        return data
