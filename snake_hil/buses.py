"""The bus types, by the wiring file's ``bus`` value: one line each, names only.

Each entry names, as ``"module:object"`` strings imported on use, the bus's wiring reader (wire
vocabulary, both sides), its chain client (the controller side:
:class:`~snake_hil.robot.chain.JointChain`) and its emulated devices (the device side:
:class:`~snake_hil.emulator.devices.EmulatedDevices`). This module imports nothing of either side,
so the controller reads it without loading an emulator. Adding a bus = its own folders plus one
line here.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

__all__ = ["BUS_TYPES", "BusType", "bus_type", "imported"]


@dataclass(frozen=True)
class BusType:
    """One kind of bus a robot's joints can hang on."""

    name: str
    #: one line for people
    summary: str
    #: ``reader(data, source, error)``: a parsed wiring file -> its wiring (raises ``error`` naming the key)
    wiring: str
    #: the controller's chain client (a JointChain subclass)
    client: str
    #: the emulated devices (an EmulatedDevices subclass)
    devices: str


BUS_TYPES: dict[str, BusType] = {bus.name: bus for bus in (
    BusType("dynamixel", "ROBOTIS Dynamixel servos on RS485 / TTL (Protocol 1.0 or 2.0), dynamixel-sdk",
            "snake_hil.wire.wiring:dynamixel_wiring", "snake_hil.robot.dynamixel:DynamixelChain",
            "snake_hil.emulator.dynamixel.devices:DynamixelDevices"),
    BusType("canopen", "CiA 402 drives on CAN (CANopen over python-can), canopen",
            "snake_hil.wire.canopen.wiring:can_wiring_from_dict", "snake_hil.robot.canopen_chain:CanopenChain",
            "snake_hil.emulator.canopen.devices:CanopenDevices"),
)}


def bus_type(name: str) -> BusType:
    """The bus type named ``name`` (KeyError listing the known ones)."""
    found = BUS_TYPES.get(name)
    if found is None:
        raise KeyError(f"bus = {name!r}: must be one of {', '.join(repr(b) for b in BUS_TYPES)}")
    return found


def imported(target: str) -> Any:
    """The object a ``"module:object"`` string names (its module imported now)."""
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)
