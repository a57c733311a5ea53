"""Build an emulated chain from a wiring file and serve it; the handle tests and tools use.

``EmulatedBus`` owns a :class:`ChainEmulator` and (when started) its :class:`PtyLink`. Each servo drives
a backend: the plant's servo handle for its joint, or an :class:`IdealServo` when no plant is
given, so protocol work needs no physics.
"""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from snake_hil.clock import Clock
from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.dynamixel.chain import ChainEmulator, ReplyFilter, TimingModel
from snake_hil.emulator.dynamixel.device import DeviceConfig, DynamixelDevice, ServoBackend
from snake_hil.emulator.dynamixel.link import PtyLink
from snake_hil.wire.dynamixel.control_table import MODELS
from snake_hil.wire.wiring import BusWiring


class EmulatedBus:
    """An emulated Dynamixel chain for a wiring (each servo its own model), with access to every device."""

    def __init__(self, wiring: BusWiring, backends: Mapping[str, ServoBackend] | None = None,
                 timing: TimingModel | None = None, clock: Clock | None = None,
                 fast_read: bool = False) -> None:
        self.wiring = wiring
        self.devices: list[DynamixelDevice] = []
        self.ideal: dict[int, IdealServo] = {}
        for servo in wiring.servos:
            backend: ServoBackend
            if backends is not None and servo.joint in backends:
                backend = backends[servo.joint]
            else:
                ideal = IdealServo()
                self.ideal[servo.id] = ideal
                backend = ideal
            config = DeviceConfig(direction=servo.direction, zero_offset=servo.zero_offset, fast_read=fast_read)
            self.devices.append(DynamixelDevice(MODELS[servo.model], backend, config, servo.id, wiring.baud))
        self.chain = ChainEmulator(self.devices, wiring.protocol, timing or TimingModel(), port_baud=wiring.baud)
        self._clock = clock
        self.link: PtyLink | None = None

    # --- serving -------------------------------------------------------------------------------
    def start(self, symlink: str | Path | None = None,
              hold: contextlib.AbstractContextManager[Any] | None = None, latency_timer: float = 0.0) -> str:
        """Serve on a new pty; returns the port path to give the client (``hold``, ``latency_timer``:
        see :class:`PtyLink`)."""
        if self.link is None:
            self.link = PtyLink(self.chain, symlink=symlink, clock=self._clock, hold=hold,
                                latency_timer=latency_timer).start()
        return self.link.path

    def stop(self) -> None:
        if self.link is not None:
            self.link.stop()
            self.link = None

    def __enter__(self) -> EmulatedBus:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def port(self) -> str:
        if self.link is None:
            raise RuntimeError("the bus is not being served; call start()")
        return self.link.path

    # --- inspection and faults -----------------------------------------------------------------
    def device(self, servo_id: int) -> DynamixelDevice:
        for device in self.devices:
            if device.id == servo_id:
                return device
        raise KeyError(f"no emulated servo with ID {servo_id} (IDs: {[d.id for d in self.devices]})")

    def read_register(self, servo_id: int, name: str) -> int:
        device = self.device(servo_id)
        device.refresh()
        return device.memory.get(name)

    def set_silent(self, servo_id: int, silent: bool = True) -> None:
        """Fault: the servo stops answering (and, in sync reads, silences the servos after it)."""
        self.device(servo_id).silent = silent

    def raise_hardware_error(self, servo_id: int, bits: int) -> None:
        self.device(servo_id).raise_hardware_error(bits)
        self.chain.servos_changed()

    def set_supply(self, servo_id: int, voltage: float | None = None, temperature: float | None = None) -> None:
        """The supply voltage [V] or internal temperature [C] of one servo (a brown-out, an overheating
        joint): Present Input Voltage / Temperature read it, and beyond the limits a hardware error."""
        self.device(servo_id).set_supply(voltage, temperature)
        self.chain.servos_changed()

    def set_reply_filter(self, reply_filter: ReplyFilter | None) -> None:
        """Fault hook on every status packet: return changed bytes, or None to drop it."""
        self.chain.reply_filter = reply_filter
