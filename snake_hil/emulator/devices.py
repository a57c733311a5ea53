"""The emulated servos of one bus behind one transport: the device side's contract.

A bus's device side (:data:`DEVICE_SIDES`, ``"module:class"`` imported on use, keyed by the
wiring file's ``bus`` value) builds the wiring's emulated servos or drives on the backends it is
given -- the plant's joint handles, or ideal servos -- and serves them on a transport:

- ``in_process``: this process, on a virtual clock the caller advances (lockstep): the
  controller opens :attr:`EmulatedDevices.url` or runs on :attr:`EmulatedDevices.controller_transport`;
- ``served``: for another process, on the wall clock (the plant process): a pty (Dynamixel) or a
  loopback udp_multicast group of the run's own (CANopen), at :attr:`EmulatedDevices.url`;
- ``local``: for a client in this process, on the wall clock in the devices' own thread (the
  pytest plugin's fixtures): a pty (Dynamixel) or a python-can virtual channel of its own (CANopen).

The emulated robot (:mod:`snake_hil.emulator.robot`) and the pytest plugin build devices only here.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

from snake_hil.buses import BUS_TYPES, imported
from snake_hil.clock import Clock

__all__ = ["DEVICE_SIDES", "TRANSPORTS", "EmulatedDevices", "devices_for"]

#: the wiring file's ``bus`` value -> its device side (one line per bus in :data:`snake_hil.buses.BUS_TYPES`)
DEVICE_SIDES: dict[str, str] = {name: bus.devices for name, bus in BUS_TYPES.items()}
TRANSPORTS = ("in_process", "served", "local")


class EmulatedDevices(ABC):
    """The wiring's emulated servos on one transport (module docstring)."""

    bus: ClassVar[str] = ""
    #: fault injection ticks outside the physics lock (the devices' own thread takes it inside theirs)
    faults_outside_physics_lock: ClassVar[bool] = False

    def __init__(self, wiring: Any, backends: Mapping[str, Any], transport: str, clock: Clock | None = None,
                 **options: Any) -> None:
        if transport not in TRANSPORTS:
            raise ValueError(f"transport {transport!r}: one of {', '.join(TRANSPORTS)}")
        self.wiring = wiring
        self.transport = transport
        self.clock = clock
        #: what the controller opens (a port URL or ``interface:channel``; "" with a controller_transport)
        self.url = ""
        #: an open bus object for the controller's client, where the transport is one (in-process CAN)
        self.controller_transport: Any = None

    @abstractmethod
    def injector_targets(self) -> dict[str, Any]:
        """The keyword arguments of :class:`~snake_hil.emulator.faults.FaultInjector` for these devices."""

    def settle(self) -> bool:
        """In process: the tick's commands have been taken in before the physics steps."""
        return True

    def tick(self, t: float) -> None:  # noqa: B027 (a Dynamixel servo has no time of its own to advance)
        """In process: the devices' own time is ``t`` (watchdogs, heartbeats)."""

    @abstractmethod
    def answers(self, servo_id: int) -> bool:
        """Asked from outside the transport (a PING, an SDO upload), servo ``servo_id`` answered."""

    @abstractmethod
    def stop(self) -> None:
        """Stop serving; release the transport. Never raises."""


def devices_for(wiring: Any, backends: Mapping[str, Any], transport: str, clock: Clock | None = None,
                **options: Any) -> EmulatedDevices:
    """The emulated devices of ``wiring``'s bus (its device side imported now)."""
    target = DEVICE_SIDES.get(wiring.bus)
    if target is None:
        raise ValueError(f"no emulated devices for bus {wiring.bus!r} (known: {', '.join(DEVICE_SIDES)})")
    cls: type[EmulatedDevices] = imported(target)
    return cls(wiring, backends, transport, clock, **options)
