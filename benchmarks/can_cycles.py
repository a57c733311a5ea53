"""CANopen SYNC cycles per second (one SYNC, every drive's TPDO1, every drive's RPDO1, the
controller's heartbeat: what the CANopen chain client does per control tick) against the limit
the bitrate sets, for 10 and 14 drives.

The limit counts each frame's bits on the wire (:mod:`snake_hil.wire.canopen.timing`): a standard
(11-bit) data frame of n bytes is 47 + 8 n bits plus at worst floor((34 + 8 n - 1) / 4) stuff
bits; the frames actually sent have fewer stuff bits (the drives' meter counts them exactly, so
the exact limit is printed too). Measured, with the canopen client and the emulated drives both in
this process:

- ``virtual, unpaced``: the drives without a timing model -- what the software alone does;
- ``virtual, paced``: the drives model the wire (each frame leaves when the wire would have
  carried it), lockstep's accounting of bus time -- at most the exact limit;
- ``udp_multicast, paced``: the same on a loopback multicast group (the real-time HIL transport).

Target (issue 17): >= 80 % of the worst-case limit with the wire modelled.

Usage: python benchmarks/can_cycles.py [--seconds 3] [--bitrate 1000000]
"""

from __future__ import annotations

import argparse
import socket
import time
import uuid

import numpy as np

from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.canopen.chain import CanDriveChain
from snake_hil.emulator.canopen.drive import DriveConfig
from snake_hil.ports import CAN_MULTICAST_GROUP, can_url, open_can_bus
from snake_hil.robot.canopen_chain import CanopenChain
from snake_hil.robot.chain import JointCommand
from snake_hil.wire.canopen.timing import worst_case_bits
from snake_hil.wire.canopen.wiring import default_can_wiring


def frame_bits(data_bytes: int) -> int:
    """Bits of a CAN 2.0A data frame with ``data_bytes`` of data, worst-case stuffing included."""
    return worst_case_bits(data_bytes).nominal


def cycle_bits(drives: int) -> int:
    """SYNC (0 bytes) + a TPDO1 (6) and an RPDO1 (6) per drive + the heartbeat (1)."""
    return frame_bits(0) + drives * (frame_bits(6) + frame_bits(6)) + frame_bits(1)


def measure(drives: int, interface: str, seconds: float, bitrate: int | None) -> tuple[float, float]:
    """(SYNC cycles per second, the drives' exact wire bits per cycle) -- ``bitrate`` None: unpaced."""
    n = drives // 2 + 1
    if interface == "virtual":
        channel = f"bench-{uuid.uuid4().hex[:8]}"
        device_bus = open_can_bus("virtual", channel)
        client_bus = open_can_bus("virtual", channel)
        url = None
    else:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = int(probe.getsockname()[1])
        device_bus = open_can_bus("udp_multicast", CAN_MULTICAST_GROUP, port=port)
        client_bus = None
        url = can_url("udp_multicast", CAN_MULTICAST_GROUP, port)
    wiring = default_can_wiring(n)
    servos = {d.id: IdealServo() for d in wiring.servos}
    chain = CanDriveChain(device_bus, [DriveConfig(d.id) for d in wiring.servos], servos,
                          bitrate=bitrate or 1_000_000, paced=bitrate is not None).start()  # unpaced: accounted only
    client = CanopenChain(wiring, n, bus=client_bus, url=url, tpdo_timeout=0.5)
    try:
        client.open()
        client.start()
        yaw, pitch = np.full(n - 1, 0.1), np.zeros(n - 1)
        cycles = 0
        assert chain.meter is not None
        start, busy = time.perf_counter(), chain.meter.busy
        while time.perf_counter() - start < seconds:
            client.read()
            client.write(JointCommand(yaw, pitch, client.last_reading.phi))
            cycles += 1
        rate = cycles / (time.perf_counter() - start)
        bits = (chain.meter.busy - busy) * chain.meter.bitrate / cycles
        if client.read_failures:
            print(f"  ({client.read_failures} cycles missed a TPDO)")
        client.stop()
        return rate, bits
    finally:
        client.close()
        chain.stop()
        device_bus.shutdown()
        if client_bus is not None:
            client_bus.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--bitrate", type=int, default=1_000_000)
    args = parser.parse_args()
    for drives in (10, 14):
        limit = args.bitrate / cycle_bits(drives)
        print(f"{drives} drives: {cycle_bits(drives)} bits per cycle at worst -> wire limit {limit:.0f} cycles/s "
              f"at {args.bitrate / 1e6:g} Mbit/s")
        for interface, paced in (("virtual", False), ("virtual", True), ("udp_multicast", True)):
            rate, bits = measure(drives, interface, args.seconds, args.bitrate if paced else None)
            exact = args.bitrate / bits
            verdict = "met" if rate >= 0.8 * limit else "MISSED"
            label = f"{interface}, {'paced' if paced else 'unpaced'}"
            print(f"  {label:<21} {rate:6.0f} cycles/s -> {rate / limit:4.0%} of the limit (target >= 80 %: "
                  f"{verdict}); the frames sent: {bits:.0f} bits per cycle, exact limit {exact:.0f} cycles/s "
                  f"({rate / exact:4.0%} of it)")
        print(f"  lockstep accounting (virtual time = the frames' wire time): {exact:.0f} cycles/s -> "
              f"{exact / limit:4.0%} of the limit")


if __name__ == "__main__":
    main()
