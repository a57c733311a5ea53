"""The CANopen device side (:mod:`snake_hil.emulator.devices`): the wiring's CiA 402 drives on a
python-can virtual bus of their own with the controller's end beside it (in process, the drives'
time on the caller's clock), or on a loopback udp_multicast group at a free UDP port (another
process, the drives' own thread on the wall clock)."""

from __future__ import annotations

import logging
import uuid
from collections.abc import Mapping
from typing import Any

from snake_hil.clock import Clock
from snake_hil.emulator.canopen.chain import CanDriveChain
from snake_hil.emulator.canopen.drive import DriveConfig
from snake_hil.emulator.devices import EmulatedDevices

log = logging.getLogger(__name__)


class CanopenDevices(EmulatedDevices):
    """``backends`` by joint name, as the plant's handles are."""

    bus = "canopen"
    faults_outside_physics_lock = True

    def __init__(self, wiring: Any, backends: Mapping[str, Any], transport: str, clock: Clock | None = None,
                 **options: Any) -> None:
        import can

        from snake_hil.ports import CAN_MULTICAST_GROUP, can_url, free_udp_port, open_can_bus

        super().__init__(wiring, backends, transport, clock)
        self._buses: list[Any] = []
        self.drives: CanDriveChain | None = None
        configs = [DriveConfig.of(d) for d in wiring.servos]
        handles = {d.id: backends[d.joint] for d in wiring.servos}
        try:
            if transport == "in_process":
                channel = f"snake_hil-lockstep-{uuid.uuid4().hex[:12]}"
                device_bus = can.Bus(interface="virtual", channel=channel)
                self._buses.append(device_bus)
                self.controller_transport = can.Bus(interface="virtual", channel=channel)
                self._buses.append(self.controller_transport)
                self.drives = CanDriveChain(device_bus, configs, handles, clock, tick_in_thread=False).start()
            elif transport == "local":
                channel = f"snake_hil-test-{uuid.uuid4().hex[:10]}"
                device_bus = can.Bus(interface="virtual", channel=channel)
                self._buses.append(device_bus)
                self.drives = CanDriveChain(device_bus, configs, handles).start()
                self.url = can_url("virtual", channel)
            else:
                udp_port = free_udp_port()
                device_bus = open_can_bus("udp_multicast", CAN_MULTICAST_GROUP, wiring.bitrate, udp_port)
                self._buses.append(device_bus)
                self.drives = CanDriveChain(device_bus, configs, handles, bitrate=wiring.bitrate).start()
                self.url = can_url("udp_multicast", CAN_MULTICAST_GROUP, udp_port)
        except BaseException:
            self.stop()
            raise

    def injector_targets(self) -> dict[str, Any]:
        return {"drives": self.drives}

    def settle(self) -> bool:
        assert self.drives is not None
        return self.drives.settle()

    def tick(self, t: float) -> None:
        assert self.drives is not None
        self.drives.tick(t)

    def answers(self, servo_id: int) -> bool:
        """An SDO expedited upload of the device type (0x1000:00) over the bus; the answer on 0x580 + node."""
        import time

        import can

        from snake_hil.ports import open_can_bus, parse_can_url

        interface, channel, udp_port = parse_can_url(self.url)
        bus = open_can_bus(interface, channel, self.wiring.bitrate, udp_port)
        try:
            bus.send(can.Message(arbitration_id=0x600 + servo_id, data=[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0],
                                 is_extended_id=False))
            deadline = time.monotonic() + 0.5
            while (left := deadline - time.monotonic()) > 0:
                message = bus.recv(left)
                if (message is not None and message.arbitration_id == 0x580 + servo_id and len(message.data) == 8
                        and message.data[0] & 0xE0 == 0x40 and bytes(message.data[1:4]) == b"\x00\x10\x00"):
                    return True
            return False
        finally:
            bus.shutdown()

    def stop(self) -> None:
        if self.drives is not None:
            try:
                self.drives.stop()
            except Exception:
                log.exception("canopen devices: error stopping the drives")
            self.drives = None
        for bus in self._buses:
            try:
                bus.shutdown()
            except Exception:
                log.exception("canopen devices: error closing a bus")
        self._buses.clear()
