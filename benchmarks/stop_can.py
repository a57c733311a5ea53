"""How long the CANopen safe stop takes after each fault another node on the bus causes (issue 30),
at chain level: the n = 6 robot's ten drives on ideal servos and the client on an in-process
python-can bus, a third bus instance as the other node, 1 s allowed for the quick stop's ramp (an
ideal servo stops at once; a real drive adds its deceleration time).

Per fault: the reads until the client names it (wall time beside), then the safe stop's time and
whether every drive confirmed torque off. Median over ``--repeats``.

Usage: python benchmarks/stop_can.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.canopen.chain import CanDriveChain
from snake_hil.emulator.canopen.drive import DriveConfig
from snake_hil.robot.canopen_chain import CanopenChain
from snake_hil.wire.canopen.wiring import CanWiring
from snake_hil.wire.wiring import load_any_wiring

ROOT = Path(__file__).resolve().parents[1]


def _can_wiring(path: Path) -> CanWiring:
    wiring = load_any_wiring(path)
    if not isinstance(wiring, CanWiring):
        raise SystemExit(f"{path}: not a CANopen wiring")
    return wiring


WIRING = _can_wiring(ROOT / "bus" / "sim6_canopen.toml")


class _OnEverySync(can.Listener):
    """The other node: ``message`` after every SYNC."""

    def __init__(self, bus: can.BusABC, message: can.Message) -> None:
        self.bus, self.message = bus, message

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == 0x080:
            self.bus.send(self.message)


def _frame(cob_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


#: fault -> (the other node's frame, sent on every SYNC or once, what names it)
FAULTS: dict[str, tuple[can.Message, bool, Callable[[CanopenChain], Any]]] = {
    "forged TPDO1 of node 1": (_frame(0x181, bytes([0x37, 0x02, 0xE8, 0x03, 0, 0])), True,
                               lambda c: c.second_producers()),
    "node 2's heartbeat, again": (_frame(0x702, b"\x05"), True, lambda c: c.second_producers()),
    "SDO controlword 0 to node 3": (_frame(0x603, bytes([0x2B, 0x40, 0x60, 0, 0, 0, 0, 0])), False,
                                    lambda c: c.not_enabled()),
    "broadcast NMT Stop": (_frame(0x000, b"\x02\x00"), False, lambda c: c.not_operational()),
}


def measure(message: can.Message, every_sync: bool, named: Callable[[CanopenChain], Any]
            ) -> tuple[int, float, float, bool]:
    channel = f"stop-{uuid.uuid4().hex[:8]}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    drives = CanDriveChain(buses[0], [DriveConfig.of(d) for d in WIRING.servos],
                           {d.id: IdealServo() for d in WIRING.servos}).start()
    client = CanopenChain(WIRING, 6, bus=buses[1])
    notifier = None
    try:
        client.open()
        client.quick_stop_wait = 1.0
        client.start()
        client.read()
        if every_sync:
            notifier = can.Notifier(buses[2], [_OnEverySync(buses[2], message)], timeout=0.05)
        else:
            buses[2].send(message)
        began, reads = time.perf_counter(), 0
        while not named(client) and reads < 500:
            client.read()
            reads += 1
        detected = time.perf_counter() - began
        if notifier is not None:
            notifier.stop()
            notifier = None
        began = time.perf_counter()
        report = client.stop()
        return reads, detected, time.perf_counter() - began, report.complete
    finally:
        if notifier is not None:
            notifier.stop()
        client.close()
        drives.stop()
        for bus in buses:
            bus.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"{'fault':<30} {'reads to name it':>16} {'wall [s]':>9} {'safe stop [ms]':>15} complete")
    for name, (message, every_sync, named) in FAULTS.items():
        runs = [measure(message, every_sync, named) for _ in range(args.repeats)]
        reads, wall, stop = (statistics.median(r[k] for r in runs) for k in range(3))
        print(f"{name:<30} {reads:>16.0f} {wall:>9.3f} {1000 * stop:>15.1f} {sum(r[3] for r in runs)}/{len(runs)}")


if __name__ == "__main__":
    main()
