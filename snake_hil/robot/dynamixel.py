"""The controller's Dynamixel chain client on the unmodified dynamixel-sdk, from a wiring file.

Raw register units stay in here; the rest of the controller sees joint angles and rates in SI,
with each servo's direction sign and zero offset applied. Per control tick: one group read of
every Present Position (GroupSyncRead in 2.0; Protocol 1.0 has no sync read in the SDK, so one
read per servo) and one group write of every command. Limits on commanded speed and joint angle
apply whatever the plant behind the port is.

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
every later exchange fails fast. The safe stop (:meth:`ChainClient.stop`) treats every servo
on its own, retries each, and reports the servos it could not confirm as stopped.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from snake_hil.config import ConfigError, require_positive
from snake_hil.model.geometry import FloatArray
from snake_hil.ports import PORT_FAILURES, open_port
from snake_hil.robot.startup import StartupRetry, TransientMissError
from snake_hil.wire.dynamixel.control_table import MODELS, ModelSpec, OperatingMode
from snake_hil.wire.wiring import AnyWiring, BusWiring, ServoWiring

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


def limited_rates(rates: FloatArray, angles: FloatArray, limit: float, max_speed: float) -> FloatArray:
    """Joint rates clipped to +/-max_speed, and 0 for a joint at its angle limit pushing outwards
    (both buses' clients apply it to every command)."""
    rates = np.clip(np.asarray(rates, dtype=float), -max_speed, max_speed)
    pushing_out = ((angles >= limit) & (rates > 0)) | ((angles <= -limit) & (rates < 0))
    out: FloatArray = np.where(pushing_out, 0.0, rates)
    return out


class ChainError(RuntimeError):
    """The chain does not match its wiring or does not answer; the message names the servo."""


@dataclass(frozen=True)
class ChainLimits:
    """Safety limits applied to every command, on the emulator and on the robot."""

    max_speed: float = 3.0  # rad/s, any joint
    yaw_limit: float = 1.9  # rad, |phi|
    pitch_limit: float = 0.3  # rad, |psi|

    def __post_init__(self) -> None:
        require_positive(self, "max_speed", "yaw_limit", "pitch_limit")


@dataclass(frozen=True)
class JointReading:
    phi: FloatArray
    psi: FloatArray
    ok: bool
    failures: int


@dataclass(frozen=True)
class StopReport:
    """What the safe stop achieved: servos confirmed torque off, and those it could not reach."""

    stopped: tuple[int, ...]
    not_stopped: tuple[int, ...]
    detail: str = ""

    @property
    def complete(self) -> bool:
        return not self.not_stopped


class ChainClient:
    """Yaw and pitch servos of one robot behind one port, opened by URL (see :mod:`snake_hil.ports`)."""

    def __init__(self, wiring: BusWiring, url: str, n: int, yaw_command: str = "velocity",
                 limits: ChainLimits | None = None, return_delay_units: int = 0, dt: float = 0.02) -> None:
        from dynamixel_sdk import PacketHandler

        if yaw_command not in ("velocity", "position"):
            raise ConfigError("yaw_command", yaw_command, "must be 'velocity' or 'position'")
        self.wiring = wiring
        self.url = url
        self.port: Any = None  # opened by open()
        self.handler = PacketHandler(float(wiring.protocol))
        self.table = chain_table(wiring)
        self.reg = {key: self.table.address(name) for key, name in REGISTERS[wiring.protocol].items()}
        self._position_unit = self.table.scale("Present Position")
        self._velocity_unit = self.table.scale("Goal Velocity" if wiring.protocol == 2 else "Moving Speed")
        self.n = n
        self.yaw_command = yaw_command
        self.limits = limits or ChainLimits()
        self.return_delay_units = return_delay_units
        #: the control period: on 1.0 a goal is never more than one period at max speed ahead
        self.dt = dt
        self.yaw = [wiring.by_joint(f"yaw{i}") for i in range(1, n)]
        self.pitch = [wiring.by_joint(f"pitch{i}") for i in range(2, n + 1)]
        self.servos = self.yaw + self.pitch
        self._yaw_goal = np.zeros(n - 1)
        self._goal = np.zeros(2 * (n - 1))  # 1.0: every joint's goal (yaw, then pitch)
        self._last = JointReading(np.zeros(n - 1), np.zeros(n - 1), False, 0)
        self._torque = False
        self._opened = False
        self._untapped: tuple[Any, Any] = (None, None)  # the port's own writePort and readPort
        self._startup: list[tuple[str, bytes]] | None = None  # the bytes kept since open (keep_startup)
        self._reader: Any = None
        self._byte_readers: dict[str, Any] = {}
        self._wiring_arrays: dict[int, tuple[list[ServoWiring], FloatArray, FloatArray]] = {}
        self._watchdog_units = 0
        self.read_failures = 0
        self.write_failures = 0
        #: exchanges in a row whose port raised, and the last such error
        self._port_errors = 0
        self.last_port_error: str | None = None
        #: the exchanges before torque are tried again when they miss (counted in its ``retries``)
        self.startup = StartupRetry()

    @property
    def p2(self) -> bool:
        return self.wiring.protocol == 2

    @property
    def servo_models(self) -> dict[int, ModelSpec]:
        """Each wired servo's model by its ID (for the recording's register names)."""
        return {servo.id: MODELS[servo.model] for servo in self.wiring.servos if servo.model in MODELS}

    #: this many exchanges in a row raising from the port: the device is gone (unplugged, plant exited)
    PORT_LOST_AFTER = 3

    @property
    def port_lost(self) -> str | None:
        """Why the port counts as gone, or None. One exception (another process touched the port)
        is an ordinary failed exchange; several in a row are a vanished device."""
        return self.last_port_error if self._port_errors >= self.PORT_LOST_AFTER else None

    @property
    def torque_enabled(self) -> bool:
        """Torque was enabled by :meth:`start` and not yet turned off by :meth:`stop`."""
        return self._torque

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
        for servo in self.servos:
            self._write(servo, self.reg["watchdog"], self._watchdog_units, retried=True)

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

    def emergencies(self) -> dict[int, int]:
        """Errors the bus reported by itself: none -- a Dynamixel speaks only when asked (its
        errors come with :meth:`hardware_errors`)."""
        return {}

    def lost_nodes(self) -> list[int]:
        """Servos the bus itself shows gone: none -- a silent Dynamixel is a failed read."""
        return []

    def bus_summary(self) -> dict[str, object]:
        """The wire's figures for the run summary (the CAN client's bus load; nothing here)."""
        return {}

    def rearm_watchdog(self, ids: list[int]) -> None:
        """Clear an expired Bus Watchdog (write 0, then the period again) and restart the yaw
        goals from where the joints stopped."""
        for servo in self.servos:
            if servo.id in ids:
                self._write(servo, self.reg["watchdog"], 0)
                self._write(servo, self.reg["watchdog"], self._watchdog_units)
        self._yaw_goal = self._last.phi.copy()

    def _raw_limits(self, servo: ServoWiring, limit: float) -> tuple[int, int]:
        """(CW, CCW) Angle Limit registers (1.0) for a joint limited to |angle| <= limit."""
        ends = sorted((self._to_raw_position(servo, -limit), self._to_raw_position(servo, limit)))
        if ends[0] < 0 or ends[1] > 4095:
            raise ChainError(f"{self.wiring.source}: servo ID {servo.id} ({servo.joint}): the joint limit "
                             f"+/-{limit} rad needs raw positions {ends[0]}..{ends[1]} with zero_offset "
                             f"{servo.zero_offset}, outside the servo's 0..4095")
        return ends[0], ends[1]

    def start(self) -> JointReading:
        """Torque off, operating modes and Return Delay Time, goals = present positions, torque on."""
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
        reading = self.first_reading()
        self._yaw_goal = reading.phi.copy()
        self._goal = np.concatenate([reading.phi, reading.psi])
        self.write(np.zeros(self.n - 1), np.zeros(self.n - 1))
        self._torque = True  # from the first torque-on write: a failure half-way still needs the stop
        for servo in self.servos:
            self._write(servo, self.reg["torque"], 1, retried=True)
        return reading

    def stop(self, attempts: int = 3) -> StopReport:
        """Safe stop: hold (zero velocity), then torque off servo by servo. Never raises.

        Each servo is turned off on its own, retried up to ``attempts`` times, and counts as
        stopped only when its status confirms the write. On 2.0 the Bus Watchdog of a stopped
        servo is then disarmed; a servo that could not be turned off keeps its watchdog armed, so
        it stops by itself once this controller falls silent.
        """
        from dynamixel_sdk import COMM_SUCCESS

        if not self._torque:  # never enabled (or already stopped): nothing to stop
            return StopReport((), ())
        if self.port_lost is None:
            try:
                self._yaw_goal = self._last.phi.copy()
                self._goal = np.concatenate([self._last.phi, self._last.psi])
                self.write(np.zeros(self.n - 1), np.zeros(self.n - 1))
            except Exception:  # the bus may be the problem; every servo is still tried below
                log.exception("chain: the hold command of the safe stop failed")
        stopped: list[int] = []
        failed: list[int] = []
        torque = self.reg["torque"]
        for servo in self.servos:
            done = False
            for _ in range(1 if self.port_lost else attempts):  # a gone port fails at once: one try each
                try:
                    result, error = self._guard(self.handler.write1ByteTxRx, self.port, servo.id, torque, 0,
                                                even_if_lost=True)
                except Exception:
                    continue
                if result == COMM_SUCCESS and not self._refused(error):
                    done = True
                    break
            if not done:
                failed.append(servo.id)
                continue
            stopped.append(servo.id)
            if self.p2 and self._watchdog_units:  # a stopped controller must not leave the "-1" state
                try:
                    self._guard(self.handler.write1ByteTxRx, self.port, servo.id, self.reg["watchdog"], 0)
                except Exception:
                    log.warning("chain: servo %d is off, but its Bus Watchdog could not be disarmed", servo.id)
        self._torque = bool(failed)
        detail = ""
        if failed:
            why = f"port lost ({self.port_lost})" if self.port_lost else "no confirmed reply"
            period_ms = round(self._watchdog_units * 1e3 * self.table.scale("Bus Watchdog"))
            backup = (f"; their Bus Watchdog ({period_ms} ms) stops them once this controller "
                      "is silent") if self.p2 and self._watchdog_units else ""
            detail = f"servo(s) {failed} could not be confirmed torque off: {why}{backup}"
            log.error("chain: safe stop incomplete: %s", detail)
        return StopReport(tuple(stopped), tuple(failed), detail)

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

    def first_reading(self) -> JointReading:
        """The joint positions before torque: the read tried again while it misses (:attr:`startup`;
        the misses count as start-up retries, not as the run's read failures); ChainError if none came."""
        return first_reading(self)

    def read(self) -> JointReading:
        """Present Position of every servo -> (phi, psi); on a failed exchange the last values."""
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
            self.read_failures += 1
            return JointReading(self._last.phi, self._last.psi, False, failures)
        phi = np.array([self._to_angle(s, raw[s.id]) for s in self.yaw])
        psi = np.array([self._to_angle(s, raw[s.id]) for s in self.pitch])
        self._last = JointReading(phi, psi, True, 0)
        return self._last

    def _limited(self, rates: FloatArray, angles: FloatArray, limit: float) -> FloatArray:
        return limited_rates(rates, angles, limit, self.limits.max_speed)

    def write(self, yaw_rate: FloatArray, pitch_rate: FloatArray, dt: float = 0.0) -> bool:
        """Command yaw rates (as Goal Velocity or integrated into Goal Position) and pitch rates."""
        yaw_rate = self._limited(yaw_rate, self._last.phi, self.limits.yaw_limit)
        pitch_rate = self._limited(pitch_rate, self._last.psi, self.limits.pitch_limit)
        if self.yaw_command == "position":
            self._yaw_goal = np.clip(self._yaw_goal + yaw_rate * dt, -self.limits.yaw_limit, self.limits.yaw_limit)
        try:
            ok = self._write_p2(yaw_rate, pitch_rate) if self.p2 else self._write_p1(yaw_rate, pitch_rate, dt)
        except ChainError:  # the port is gone
            ok = False
        if not ok:
            self.write_failures += 1
        return ok

    def _write_p2(self, yaw_rate: FloatArray, pitch_rate: FloatArray) -> bool:
        from dynamixel_sdk import COMM_SUCCESS, GroupBulkWrite

        if self.yaw_command == "position":
            yaw_raw = self._raw_positions(self.yaw, self._yaw_goal)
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
        return [int(v) for v in np.rint(directions * rates / self._velocity_unit)]

    def _write_p1(self, yaw_rate: FloatArray, pitch_rate: FloatArray, dt: float) -> bool:
        """Goal Position stepped by rate x dt (at most one period at max speed ahead of the joint)
        and a Moving Speed that reaches it within the period, for every joint in one sync write."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite

        rates = np.concatenate([yaw_rate, pitch_rate])
        present = np.concatenate([self._last.phi, self._last.psi])
        if self.yaw_command == "position":
            self._goal[: self.n - 1] = self._yaw_goal
        else:
            self._goal[: self.n - 1] += yaw_rate * dt
        self._goal[self.n - 1 :] += pitch_rate * dt
        lead = self.limits.max_speed * self.dt
        limits = np.array([self.limits.yaw_limit] * (self.n - 1) + [self.limits.pitch_limit] * (self.n - 1))
        self._goal = np.clip(np.clip(self._goal, present - lead, present + lead), -limits, limits)
        if self.yaw_command == "position":
            self._yaw_goal = self._goal[: self.n - 1].copy()
        needed = np.maximum(np.abs(rates), np.abs(self._goal - present) / max(self.dt, 1e-6)) * 1.1
        speed_cap = min(P1_MAX_SPEED_RAW, math.floor(self.limits.max_speed / self._velocity_unit))
        group = GroupSyncWrite(self.port, self.handler, self.reg["goal_position"], 4)
        for servo, goal, speed in zip(self.servos, self._goal, needed, strict=True):
            raw_speed = max(1, min(speed_cap, math.ceil(speed / self._velocity_unit)))  # 0 would mean "no limit"
            group.addParam(servo.id, _le(self._to_raw_position(servo, goal), 2) + _le(raw_speed, 2))
        return bool(self._guard(group.txPacket) == COMM_SUCCESS)

    def _raw_velocity(self, servo: ServoWiring, rate: float) -> int:
        return round(servo.direction * rate / self._velocity_unit)


def _le(value: int, size: int) -> list[int]:
    return list(int(value).to_bytes(size, "little", signed=True))


def wiring_for(scenario_n: int, wiring: AnyWiring) -> None:
    """Check that a wiring drives every joint of an n-link robot (raises ChainError)."""
    joints = {s.joint for s in wiring.servos}
    missing = [j for j in [f"yaw{i}" for i in range(1, scenario_n)] + [f"pitch{i}" for i in range(2, scenario_n + 1)]
               if j not in joints]
    if missing:
        raise ChainError(f"{wiring.source}: no servo for joint(s) {', '.join(missing)} of the n = {scenario_n} robot")


def first_reading(chain: Any) -> JointReading:
    """A chain's joint positions before torque (either bus's client): its ``read()`` tried again
    while it misses, by the chain's ``startup`` retry. The misses count as start-up retries, not as
    the run's ``read_failures``; ChainError if no try succeeded."""
    failures_before = chain.read_failures

    def attempt() -> JointReading:
        reading: JointReading = chain.read()
        if not reading.ok:
            raise TransientMissError(f"{reading.failures} joint(s) without an answer")
        return reading

    retry: StartupRetry = chain.startup
    try:
        return retry.run("read", "the first read of the joint positions", attempt)
    except TransientMissError as miss:
        raise ChainError(f"cannot read the joint positions during start-up ({miss}; {retry.describe()})") from None
    finally:
        chain.read_failures = failures_before
