"""The Dynamixel device side (:mod:`snake_hil.emulator.devices`): the wiring's emulated chain behind
an in-process port (lockstep) or a pty (another process)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from snake_hil.clock import Clock, VirtualClock
from snake_hil.emulator.devices import EmulatedDevices
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.ports import in_process_url


class DynamixelDevices(EmulatedDevices):
    """``options``: ``symlink`` (served: a stable path to the pty), ``name`` (in process: the port's
    name), ``timing`` (a :class:`~snake_hil.emulator.dynamixel.chain.TimingModel`: the bus's timing),
    ``serving_lock`` (served: the plant's re-entrant physics lock, held while a request is answered),
    ``latency_timer`` (the USB adapter's [s], :mod:`~snake_hil.emulator.dynamixel.usb`), ``on_write``
    (in process: called with the time before each packet is taken, see
    :class:`~snake_hil.emulator.dynamixel.link.InProcessPort`)."""

    bus = "dynamixel"

    def __init__(self, wiring: Any, backends: Mapping[str, Any], transport: str, clock: Clock | None = None,
                 **options: Any) -> None:
        super().__init__(wiring, backends, transport, clock)
        self.emulated = EmulatedBus(wiring, backends=backends or None, timing=options.get("timing"))
        if transport == "in_process":
            assert isinstance(clock, VirtualClock), "an in-process chain runs on the caller's virtual clock"
            self.url = in_process_url(self.emulated.chain, clock, wiring.baud, options.get("name", "lockstep"),
                                      latency_timer=options.get("latency_timer", 0.0), on_write=options.get("on_write"))
        else:
            self.url = self.emulated.start(symlink=options.get("symlink"), hold=options.get("serving_lock"),
                                           latency_timer=options.get("latency_timer", 0.0))

    def injector_targets(self) -> dict[str, Any]:
        return {"bus": self.emulated}

    def tick(self, t: float) -> None:
        self.emulated.chain.tick(t)

    def answers(self, servo_id: int) -> bool:
        """A PING on the pty, through the SDK."""
        from dynamixel_sdk import COMM_SUCCESS, PacketHandler

        from snake_hil.ports import open_port

        handler = open_port(self.url, self.wiring.baud)
        try:
            return bool(PacketHandler(float(self.wiring.protocol)).ping(handler, servo_id)[1] == COMM_SUCCESS)
        finally:
            handler.closePort()

    def stop(self) -> None:
        self.emulated.stop()
