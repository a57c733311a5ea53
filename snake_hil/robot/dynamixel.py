"""The controller's Dynamixel chain client on the unmodified dynamixel-sdk, from a wiring file.

Raw register units stay in here; the rest of the controller sees joint angles and rates in SI,
with each servo's direction sign and zero offset applied. Per control tick: one group read of
every Present Position (GroupSyncRead in 2.0; Protocol 1.0 has no sync read in the SDK, so one
read per servo) and one group write of every command, already limited by the actuation stage
(:mod:`snake_hil.robot.actuation`); this module only encodes it (a rate never rounded above the
speed limit).

How a dead controller leaves the robot, per protocol:

- **2.0**: yaw joints take Goal Position (or Goal Velocity), pitch joints Goal Velocity, in one
  GroupBulkWrite. The Bus Watchdog is armed at start: a servo that hears nothing for its period
  stops by itself (velocity 0, goals refused until re-armed).
- **1.0** has no Bus Watchdog. Every joint therefore runs in joint mode: its Goal Position is
  stepped each tick (never more than one tick at the speed limit ahead of where the joint is)
  with a bounded Moving Speed, so a controller that dies leaves each servo finishing at most one
  step and then holding still under torque; CW/CCW Angle Limits are written from the joint
  limits, so the servo itself refuses goals beyond them. Wheel mode (endless rotation) is never
  used for these range-limited joints. One GroupSyncWrite of (Goal Position, Moving Speed) per
  tick.

A port that raises (device unplugged, plant process gone) marks the chain :attr:`port_lost`;
every later exchange fails fast. The safe stop (:meth:`DynamixelChain.stop`) treats every servo
on its own, retries each, and reports the servos it could not confirm as stopped.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from snake_hil.model.geometry import FloatArray
from snake_hil.ports import PORT_FAILURES, open_port
from snake_hil.robot.chain import (
    ChainError,
    ChainLimits,
    JointChain,
    JointCommand,
    JointReading,
    RawReading,
    speed_cap,
)
from snake_hil.robot.startup import TransientMissError
from snake_hil.wire.dynamixel.control_table import MODELS, ModelSpec, OperatingMode
from snake_hil.wire.wiring import BusWiring, ServoWiring

log = logging.getLogger(__name__)

#: Moving Speed in 1.0 joint mode: 0..1023 (bit 10 is the direction only in wheel mode)
P1_MAX_SPEED_RAW = 1023
ALERT_BIT = 0x80  # status packet error byte (2.0): a hardware error is present
#: 1.0 status error bits that mean an instruction was refused (instruction, checksum, range)
P1_REFUSED = 0x40 | 0x10 | 0x08

#: what the client reads and writes, by the control table's register names
REGISTERS = {
    2: {"mode": "Operating Mode", "rdt": "Return Delay Time", "torque": "Torque Enable",
        "goal_velocity": "Goal Velocity", "goal_position": "Goal Position", "position": "Present Position",
        "watchdog": "Bus Watchdog", "hardware_error": "Hardware Error Status"},
    1: {"cw": "CW Angle Limit", "ccw": "CCW Angle Limit", "rdt": "Return Delay Time", "torque": "Torque Enable",
        "goal_position": "Goal Position", "speed": "Moving Speed", "position": "Present Position"},
}


def chain_table(wiring: BusWiring) -> ModelSpec:
    """The control table every servo of the chain shares (for the registers the client uses).

    One group read or write addresses all servos at once, so their addresses must agree."""
    specs = {servo.model: MODELS[servo.model] for servo in wiring.servos}
    table = next(iter(specs.values()))
    names = REGISTERS[wiring.protocol].values()
    for spec in specs.values():
        differing = [n for n in names if spec.register(n) != table.register(n)]
        if differing:
            raise ChainError(f"{wiring.source}: models {table.name} and {spec.name} place {differing[0]} "
                             "differently; one chain needs one layout")
    return table


class DynamixelChain(JointChain):
    """Yaw and pitch servos of one robot behind one port, opened by URL (see :mod:`snake_hil.ports`)."""

    bus = "dynamixel"
    fault_target = "bus"

    def __init__(self, wiring: BusWiring, url: str, n: int, yaw_command: str = "velocity",
                 limits: ChainLimits | None = None, return_delay_units: int = 0, dt: float = 0.02) -> None:
        from dynamixel_sdk import PacketHandler

        super().__init__(wiring, n, yaw_command, limits, dt)
        self.wiring: BusWiring = wiring
        self.url = url
        self.port: Any = None  # opened by open()
        self.handler = PacketHandler(float(wiring.protocol))
        self.table = chain_table(wiring)
        self.reg = {key: self.table.address(name) for key, name in REGISTERS[wiring.protocol].items()}
        self._position_unit = self.table.scale("Present Position")
        self._velocity_unit = self.table.scale("Goal Velocity" if wiring.protocol == 2 else "Moving Speed")
        self.return_delay_units = return_delay_units
        self._goal = np.zeros(2 * (n - 1))  # 1.0: every joint's goal (yaw, then pitch)
        self._opened = False
        self._untapped: tuple[Any, Any] = (None, None)  # the port's own writePort and readPort
        self._startup: list[tuple[str, bytes]] | None = None  # the bytes kept since open (keep_startup)
        self._reader: Any = None
        self._byte_readers: dict[str, Any] = {}
        self._wiring_arrays: dict[int, tuple[list[ServoWiring], FloatArray, FloatArray]] = {}
        self._watchdog_units = 0

    @classmethod
    def for_wiring(cls, wiring: Any, n: int, url: str = "", *, yaw_command: str = "velocity",
                   limits: ChainLimits | None = None, dt: float = 0.02, transport: Any = None) -> DynamixelChain:
        if transport is not None:
            raise ChainError("a Dynamixel chain opens its port by URL (snake_hil.ports), not on a given transport")
        return cls(wiring, url, n, yaw_command, limits=limits, dt=dt)

    @classmethod
    def url_in_wiring(cls, wiring: Any) -> str:
        """The wiring's ``port`` ("sim" or absent: none)."""
        return "" if wiring.port in ("", "sim") else str(wiring.port)

    @property
    def p2(self) -> bool:
        return self.wiring.protocol == 2

    @property
    def servo_models(self) -> dict[int, ModelSpec]:
        """Each wired servo's model by its ID (for the recording's register names)."""
        return {servo.id: MODELS[servo.model] for servo in self.wiring.servos if servo.model in MODELS}

    @property
    def protocol(self) -> int:
        return self.wiring.protocol

    # --- connection --------------------------------------------------------------------------
    def open(self, keep_startup: bool = False) -> None:
        """Open and lock the port (PortError / PortBusyError naming it). ``keep_startup``: keep the
        port's bytes from now on (up to :data:`STARTUP_PIECES` reads and writes) for a tap that
        comes later -- a run's recording opens after the chain's model check."""
        self.port = open_port(self.url, self.wiring.baud)
        self._opened = True
        self._untapped = (self.port.writePort, self.port.readPort)
        if keep_startup:
            self._startup = []
            self._wrap(self._keep)

    #: a start-up tap keeps at most this many pieces (a chain opened but never run stays small)
    STARTUP_PIECES = 20_000

    def _keep(self, piece: tuple[str, bytes]) -> None:
        if self._startup is not None and len(self._startup) < self.STARTUP_PIECES:
            self._startup.append(piece)

    def tap(self, sink: Callable[[tuple[str, bytes]], None] | None) -> None:
        """From now on hand every byte written to and read from the port to ``sink((direction,
        data))`` (``tx``/``rx``; a list's ``append`` will do: the run's recording takes them so),
        after the bytes kept since :meth:`open` (``keep_startup``). None: no tap, and those bytes
        are dropped. The port's own write and read are wrapped in place: a wrapper object would put
        a Python call in each of the SDK's many other port accesses (in lockstep that cost 10 % of
        the run), and the SDK reads a status packet in pieces (34 reads a tick on 14 servos)."""
        if self.port is None:
            if sink is None:  # nothing to take off
                self._startup = None
                return
            raise ChainError("open the chain before tapping its port")
        kept, self._startup = self._startup, None
        if sink is None:
            self.port.writePort, self.port.readPort = self._untapped
            return
        for piece in kept or ():
            sink(piece)
        self._wrap(sink)

    def _wrap(self, sink: Callable[[tuple[str, bytes]], None]) -> None:
        """The port's own write and read, each handing its bytes to ``sink`` as well."""
        write, read = self._untapped

        def write_tapped(packet: Any) -> int:
            sink(("tx", bytes(packet)))
            return int(write(packet))

        def read_tapped(length: int) -> Any:
            data = read(length)
            if data:
                sink(("rx", bytes(data)))
            return data

        self.port.writePort = write_tapped
        self.port.readPort = read_tapped

    def _guard(self, call: Any, *args: Any, even_if_lost: bool = False) -> Any:
        """Run one SDK exchange; a port that raises makes it a failed exchange (ChainError)."""
        if self.port_lost is not None and not even_if_lost:
            raise ChainError(f"port {self.url} is gone ({self.port_lost})")
        try:
            result = call(*args)
        except PORT_FAILURES as err:
            # the SDK marks the port in use for the length of an exchange and clears the mark in its
            # receive step; an exception in between would leave every later exchange "port busy"
            self.port.is_using = False
            self._port_errors += 1
            self.last_port_error = f"{type(err).__name__}: {err}"
            log.warning("chain: port %s raised: %s", self.url, self.last_port_error)
            raise ChainError(f"port {self.url} failed ({self.last_port_error})") from None
        except BaseException:
            # a signal (Ctrl-C, SIGTERM) raised inside an exchange: the same mark would make the
            # safe stop's every exchange "port busy"
            self.port.is_using = False
            raise
        self._port_errors = 0
        return result

    def check(self) -> dict[int, int]:
        """Ping every wired servo and compare model numbers; raises ChainError naming the first problem.

        A PING without answer is tried again (:attr:`startup`: 3 tries within 1 s): a servo just
        powered up, or an emulated one on a busy machine, may miss the first."""
        from dynamixel_sdk import COMM_SUCCESS

        models = {}
        for servo in self.servos:

            def ping(servo: ServoWiring = servo) -> int:
                model, result, _ = self._guard(self.handler.ping, self.port, servo.id)
                if result != COMM_SUCCESS:
                    raise TransientMissError(self.handler.getTxRxResult(result))
                return int(model)

            try:
                model = self.startup.run("ping", f"PING of servo ID {servo.id}", ping)
            except TransientMissError as miss:
                raise ChainError(f"{self.wiring.source}: servo ID {servo.id} ({servo.joint}) does not answer "
                                 f"({miss}; {self.startup.describe()})") from None
            if model != servo.model:
                raise ChainError(f"{self.wiring.source}: servo ID {servo.id} ({servo.joint}) is model {model}, "
                                 f"the wiring says {servo.model}")
            models[servo.id] = model
        return models

    def _write(self, servo: ServoWiring, address: int, value: int, size: int = 1, retried: bool = False) -> None:
        """One register write, confirmed by its status; ``retried``: a write of the start-up, tried
        again when its status does not come (:attr:`startup`). A refusal is never retried."""
        from dynamixel_sdk import COMM_SUCCESS

        call = self.handler.write1ByteTxRx if size == 1 else self.handler.write2ByteTxRx

        def write() -> tuple[int, int]:
            result, error = self._guard(call, self.port, servo.id, address, value)
            if result != COMM_SUCCESS and retried:
                raise TransientMissError(self.handler.getTxRxResult(result))
            return int(result), int(error)

        if not retried:
            result, error = write()
        else:
            try:
                result, error = self.startup.run("write", f"servo ID {servo.id}: writing {value} to address "
                                                 f"{address}", write)
            except TransientMissError as miss:
                raise ChainError(f"servo ID {servo.id} ({servo.joint}): writing {value} to address {address} failed "
                                 f"({miss}; {self.startup.describe()})") from None
        if result != COMM_SUCCESS or self._refused(error):
            raise ChainError(f"servo ID {servo.id} ({servo.joint}): writing {value} to address {address} failed "
                             f"({self.handler.getTxRxResult(result)}, error {error})")

    def _refused(self, error: int) -> bool:
        """Whether a status error byte says the instruction was not carried out."""
        return bool(error & ~ALERT_BIT) if self.p2 else bool(error & P1_REFUSED)

    def arm_watchdog(self, seconds: float) -> None:
        """Bus Watchdog (2.0): each servo stops by itself when the controller is silent this long.

        Protocol 1.0 has none (see the module docstring for what protects a 1.0 robot)."""
        if not self.p2:
            return
        self._watchdog_units = max(1, min(127, round(seconds / self.table.scale("Bus Watchdog"))))
        self._write_every("watchdog", self._watchdog_units, [servo.id for servo in self.servos], retried=True)

    def _write_every(self, name: str, value: int, ids: list[int], retried: bool = False) -> None:
        """A 1-byte register of the servos ``ids`` set at once (2.0): one Sync Write, read back with
        one Sync Read; a servo that does not read back ``value`` is written alone (confirmed by its
        status, as :meth:`_write`). One write each would leave the first servos' Bus Watchdog
        running while the others are written -- behind a USB adapter's 16 ms latency timer every
        confirmed write takes 16 ms, and ten of them outlast a 100 ms watchdog."""
        from dynamixel_sdk import GroupSyncWrite

        group = GroupSyncWrite(self.port, self.handler, self.reg[name], 1)
        for servo_id in ids:
            group.addParam(servo_id, [value])
        self._guard(group.txPacket)
        values = self._read_byte_of_all(name) or {}
        for servo in self.servos:
            if servo.id in ids and values.get(servo.id) != value:
                self._write(servo, self.reg[name], value, retried=retried)

    def _read_byte_of_all(self, name: str) -> dict[int, int] | None:
        """One sync read of a 1-byte register of every servo (2.0); None if the read failed."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead

        reader = self._byte_readers.get(name)
        if reader is None:
            reader = self._byte_readers[name] = GroupSyncRead(self.port, self.handler, self.reg[name], 1)
            for servo in self.servos:
                reader.addParam(servo.id)
        if self._guard(reader.txRxPacket) != COMM_SUCCESS:
            return None
        try:
            return {s.id: reader.getData(s.id, self.reg[name], 1) for s in self.servos}
        except IndexError:  # a late, empty reply (of a write) was taken for one of these
            return None

    def _confirm(self, servo_id: int, name: str) -> tuple[int, int] | None:
        """Read one servo's 1-byte register alone: (value, status error byte), None on failure.

        A group read's status packets carry no address: after a timeout, a late reply of an
        earlier transaction can be taken for this one's. Every alarming value is read again.
        """
        from dynamixel_sdk import COMM_SUCCESS

        value, result, error = self._guard(self.handler.read1ByteTxRx, self.port, servo_id, self.reg[name])
        return (value, error) if result == COMM_SUCCESS else None

    def hardware_errors(self) -> dict[int, int]:
        """Hardware Error Status of every servo that reports one (2.0; {} on 1.0 or a failed read).

        Confirmed by a single read whose status has the Alert bit set."""
        errors = self._read_byte_of_all("hardware_error") if self.p2 else None
        confirmed = {}
        for servo_id in [i for i, e in (errors or {}).items() if e]:
            check = self._confirm(servo_id, "hardware_error")
            if check is not None and check[0] and check[1] & ALERT_BIT:
                confirmed[servo_id] = check[0]
        return confirmed

    def expired_watchdogs(self) -> list[int]:
        """IDs whose Bus Watchdog expired (reads -1): they stopped and refuse goals until re-armed."""
        values = self._read_byte_of_all("watchdog") if self.p2 and self._watchdog_units else None
        suspects = [i for i, v in (values or {}).items() if v == 255]
        return [i for i in suspects if (check := self._confirm(i, "watchdog")) is not None and check[0] == 255]

    def rearm_watchdog(self, ids: list[int]) -> None:
        """Clear an expired Bus Watchdog (write 0, then the period again); the actuation stage
        restarts the yaw goals from where the joints stopped."""
        wanted = [servo.id for servo in self.servos if servo.id in ids]
        if wanted:
            self._write_every("watchdog", 0, wanted)
            self._write_every("watchdog", self._watchdog_units, wanted)

    def _raw_limits(self, servo: ServoWiring, limit: float) -> tuple[int, int]:
        """(CW, CCW) Angle Limit registers (1.0) for a joint limited to |angle| <= limit."""
        ends = sorted((self._to_raw_position(servo, -limit), self._to_raw_position(servo, limit)))
        if ends[0] < 0 or ends[1] > 4095:
            raise ChainError(f"{self.wiring.source}: servo ID {servo.id} ({servo.joint}): the joint limit "
                             f"+/-{limit} rad needs raw positions {ends[0]}..{ends[1]} with zero_offset "
                             f"{servo.zero_offset}, outside the servo's 0..4095")
        return ends[0], ends[1]

    def _configure(self) -> None:
        """Torque off, operating modes and Return Delay Time (2.0); joint mode with the joint limits
        as the servos' own angle limits (1.0)."""
        for servo in self.servos:
            is_yaw = servo in self.yaw
            if self.p2:
                self._write(servo, self.reg["torque"], 0, retried=True)
                self._write(servo, self.reg["rdt"], self.return_delay_units, retried=True)
                position_mode = is_yaw and self.yaw_command == "position"
                mode = OperatingMode.POSITION if position_mode else OperatingMode.VELOCITY
                self._write(servo, self.reg["mode"], mode, retried=True)
            else:  # joint mode with the joint limits as the servo's own angle limits
                self._write(servo, self.reg["torque"], 0, retried=True)
                self._write(servo, self.reg["rdt"], self.return_delay_units, retried=True)
                cw, ccw = self._raw_limits(servo, self.limits.yaw_limit if is_yaw else self.limits.pitch_limit)
                self._write(servo, self.reg["cw"], cw, size=2, retried=True)
                self._write(servo, self.reg["ccw"], ccw, size=2, retried=True)
        if not self.p2:
            log.warning("Protocol 1.0 chain: the servos have no Bus Watchdog. If this controller dies, each "
                        "servo finishes at most one step (%.3f rad) and holds still under torque; their angle "
                        "limits (|yaw| <= %.2f rad, |pitch| <= %.2f rad) are written to the servos.",
                        self.limits.max_speed * self.dt, self.limits.yaw_limit, self.limits.pitch_limit)
            if self.yaw_command == "velocity":
                log.info("Protocol 1.0: yaw joints are driven by stepped Goal Position (velocity mode would be "
                         "wheel mode, which never stops by itself)")

    def _prepare_hold(self, reading: JointReading) -> None:
        self._goal = np.concatenate([reading.phi, reading.psi])

    def _activate(self) -> None:
        for servo in self.servos:
            self._write(servo, self.reg["torque"], 1, retried=True)

    def _stop_servo(self, servo: ServoWiring) -> bool:
        from dynamixel_sdk import COMM_SUCCESS

        result, error = self._guard(self.handler.write1ByteTxRx, self.port, servo.id, self.reg["torque"], 0,
                                    even_if_lost=True)
        return bool(result == COMM_SUCCESS and not self._refused(error))

    def _after_stop(self, servo: ServoWiring) -> None:
        if self.p2 and self._watchdog_units:  # a stopped controller must not leave the "-1" state
            try:
                self._guard(self.handler.write1ByteTxRx, self.port, servo.id, self.reg["watchdog"], 0)
            except Exception:
                log.warning("chain: servo %d is off, but its Bus Watchdog could not be disarmed", servo.id)

    def _incomplete_stop(self, failed: list[int]) -> str:
        why = f"port lost ({self.port_lost})" if self.port_lost else "no confirmed reply"
        period_ms = round(self._watchdog_units * 1e3 * self.table.scale("Bus Watchdog"))
        backup = (f"; their Bus Watchdog ({period_ms} ms) stops them once this controller "
                  "is silent") if self.p2 and self._watchdog_units else ""
        return f"servo(s) {failed} could not be confirmed torque off: {why}{backup}"

    def describe(self) -> list[str]:
        models = self.check()
        reading = self.read()
        lines = [f"{len(models)} servos answer with the models of {self.wiring.source}"]
        for servo, angle in zip(self.servos, [*reading.phi, *reading.psi], strict=True):
            lines.append(f"  ID {servo.id:>3} {servo.joint:<7} model {models[servo.id]}  angle {angle:+.4f} rad")
        return lines

    def close(self) -> None:
        """Release the port (and its lock)."""
        if not self._opened:
            return
        self._opened = False
        try:
            self.port.closePort()
        except Exception:
            log.exception("chain: error closing the port")

    # --- per tick ------------------------------------------------------------------------------
    def _to_angle(self, servo: ServoWiring, raw: int) -> float:
        return servo.direction * (raw - servo.zero_offset) * self._position_unit

    def _to_raw_position(self, servo: ServoWiring, angle: float) -> int:
        return round(servo.zero_offset + servo.direction * angle / self._position_unit)

    def _read_joints(self) -> RawReading:
        """Present Position of every servo: one GroupSyncRead (2.0), one read per servo (1.0)."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead

        raw: dict[int, int] = {}
        failures = 0
        try:
            if self.p2:
                if self._reader is None:
                    self._reader = GroupSyncRead(self.port, self.handler, self.reg["position"], 4)
                    for servo in self.servos:
                        self._reader.addParam(servo.id)
                if self._guard(self._reader.txRxPacket) == COMM_SUCCESS:
                    for servo in self.servos:
                        try:
                            value = self._reader.getData(servo.id, self.reg["position"], 4)
                        except IndexError:  # a late, shorter reply of another transaction was taken for this one
                            failures += 1
                            continue
                        raw[servo.id] = value - (1 << 32) if value >= 1 << 31 else value
                else:
                    failures = len(self.servos)
            else:
                for servo in self.servos:
                    value, result, _ = self._guard(self.handler.read2ByteTxRx, self.port, servo.id,
                                                   self.reg["position"])
                    if result == COMM_SUCCESS:
                        raw[servo.id] = value
                    else:
                        failures += 1
        except ChainError:  # the port is gone
            failures = len(self.servos)
        if failures:
            return RawReading(None, failures)
        return RawReading(np.array([self._to_angle(s, raw[s.id]) for s in self.servos]))

    def _send(self, command: JointCommand) -> bool:
        """Yaw rates as Goal Velocity or the yaw goals as Goal Position, pitch rates as Goal Velocity
        (2.0); stepped Goal Positions with a Moving Speed (1.0)."""
        if self.p2:
            self.yaw_goal_sent = command.yaw_goal
            return self._write_p2(command)
        return self._write_p1(command)

    def _write_p2(self, command: JointCommand) -> bool:
        from dynamixel_sdk import COMM_SUCCESS, GroupBulkWrite

        yaw_rate, pitch_rate = command.yaw_rate, command.pitch_rate
        if self.yaw_command == "position":
            yaw_raw = self._raw_positions(self.yaw, command.yaw_goal)
            yaw_address = self.reg["goal_position"]
        else:
            yaw_raw = self._raw_velocities(self.yaw, yaw_rate)
            yaw_address = self.reg["goal_velocity"]
        pitch_raw = self._raw_velocities(self.pitch, pitch_rate)
        group = GroupBulkWrite(self.port, self.handler)
        for servo, raw in zip(self.yaw, yaw_raw, strict=True):
            group.addParam(servo.id, yaw_address, 4, _le(raw, 4))
        velocity_address = self.reg["goal_velocity"]
        for servo, raw in zip(self.pitch, pitch_raw, strict=True):
            group.addParam(servo.id, velocity_address, 4, _le(raw, 4))
        return bool(self._guard(group.txPacket) == COMM_SUCCESS)

    def _signs(self, servos: list[ServoWiring]) -> tuple[FloatArray, FloatArray]:
        """Direction signs and zero offsets of ``servos`` (the yaw or the pitch list), as arrays."""
        key = id(servos)
        cached = self._wiring_arrays.get(key)
        if cached is None or cached[0] is not servos:
            arrays = (np.array([s.direction for s in servos], dtype=float),
                      np.array([s.zero_offset for s in servos], dtype=float))
            cached = self._wiring_arrays[key] = (servos, *arrays)
        return cached[1], cached[2]

    def _raw_positions(self, servos: list[ServoWiring], angles: FloatArray) -> list[int]:
        """:meth:`_to_raw_position` of every servo at once (the same arithmetic, element by element)."""
        angles = np.asarray(angles, dtype=float)
        if not np.isfinite(angles).all():  # round() refuses them: fail exactly as one by one
            return [self._to_raw_position(s, a) for s, a in zip(servos, angles, strict=True)]
        directions, offsets = self._signs(servos)
        return [int(v) for v in np.rint(offsets + directions * angles / self._position_unit)]

    def _raw_velocities(self, servos: list[ServoWiring], rates: FloatArray) -> list[int]:
        """:meth:`_raw_velocity` of every servo at once (the same arithmetic, element by element)."""
        rates = np.asarray(rates, dtype=float)
        if not np.isfinite(rates).all():
            return [self._raw_velocity(s, r) for s, r in zip(servos, rates, strict=True)]
        directions, _ = self._signs(servos)
        cap = speed_cap(self.limits.max_speed, self._velocity_unit)
        return [int(v) for v in np.clip(np.rint(directions * rates / self._velocity_unit), -cap, cap)]

    def _write_p1(self, command: JointCommand) -> bool:
        """Goal Position stepped by rate x dt (at most one period at max speed ahead of the joint)
        and a Moving Speed that reaches it within the period, for every joint in one sync write."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite

        yaw_rate, pitch_rate, dt = command.yaw_rate, command.pitch_rate, command.dt
        rates = np.concatenate([yaw_rate, pitch_rate])
        present = np.concatenate([self._last.phi, self._last.psi])
        if self.yaw_command == "position":
            self._goal[: self.n - 1] = command.yaw_goal
        else:
            self._goal[: self.n - 1] += yaw_rate * dt
        self._goal[self.n - 1 :] += pitch_rate * dt
        lead = self.limits.max_speed * self.dt
        limits = np.array([self.limits.yaw_limit] * (self.n - 1) + [self.limits.pitch_limit] * (self.n - 1))
        self._goal = np.clip(np.clip(self._goal, present - lead, present + lead), -limits, limits)
        self.yaw_goal_sent = self._goal[: self.n - 1].copy() if self.yaw_command == "position" else command.yaw_goal
        needed = np.maximum(np.abs(rates), np.abs(self._goal - present) / max(self.dt, 1e-6)) * 1.1
        speed_cap = min(P1_MAX_SPEED_RAW, math.floor(self.limits.max_speed / self._velocity_unit))
        group = GroupSyncWrite(self.port, self.handler, self.reg["goal_position"], 4)
        for servo, goal, speed in zip(self.servos, self._goal, needed, strict=True):
            raw_speed = max(1, min(speed_cap, math.ceil(speed / self._velocity_unit)))  # 0 would mean "no limit"
            group.addParam(servo.id, _le(self._to_raw_position(servo, goal), 2) + _le(raw_speed, 2))
        return bool(self._guard(group.txPacket) == COMM_SUCCESS)

    def _raw_velocity(self, servo: ServoWiring, rate: float) -> int:
        cap = speed_cap(self.limits.max_speed, self._velocity_unit)
        return max(-cap, min(cap, round(servo.direction * rate / self._velocity_unit)))


def _le(value: int, size: int) -> list[int]:
    return list(int(value).to_bytes(size, "little", signed=True))
