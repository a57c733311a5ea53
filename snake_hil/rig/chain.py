"""The controller's Dynamixel chain client on the unmodified dynamixel-sdk, from a wiring file.

Raw register units stay in here; the rest of the controller sees joint angles and rates in SI,
with each servo's direction sign and zero offset applied. Per control tick: one group read of
every Present Position (GroupSyncRead in 2.0; Protocol 1.0 has no sync read in the SDK, so one
read per servo) and one group write of every command (GroupBulkWrite in 2.0, since yaw goals and
pitch velocities live at different addresses; in 1.0 one GroupSyncWrite per register). Limits on
commanded speed and joint angle apply whatever the plant behind the port is.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from snake_hil.config import ConfigError, require_positive
from snake_hil.model.geometry import FloatArray
from snake_hil.wiring import BusWiring, ServoWiring

log = logging.getLogger(__name__)

POSITION_UNIT = 2 * math.pi / 4096
VELOCITY_UNIT_P2 = 0.229 * 2 * math.pi / 60
SPEED_UNIT_P1 = 0.114 * 2 * math.pi / 60

# Protocol 2.0 addresses (MX-64 2.0 firmware) and Protocol 1.0 addresses
ALERT_BIT = 0x80  # status packet error byte (2.0): a hardware error is present

P2 = {"mode": 11, "rdt": 9, "torque": 64, "goal_velocity": 104, "goal_position": 116, "position": 132,
      "watchdog": 98, "hardware_error": 70}
P1 = {"cw": 6, "ccw": 8, "rdt": 5, "torque": 24, "goal_position": 30, "speed": 32, "position": 36}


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


class DynamixelChain:
    """Yaw and pitch servos of one robot behind one port."""

    def __init__(self, wiring: BusWiring, port: Any, n: int, yaw_command: str = "velocity",
                 limits: ChainLimits | None = None, return_delay_units: int = 0) -> None:
        from dynamixel_sdk import PacketHandler, PortHandler

        if yaw_command not in ("velocity", "position"):
            raise ConfigError("yaw_command", yaw_command, "must be 'velocity' or 'position'")
        self.wiring = wiring
        self.port = PortHandler(port) if isinstance(port, str) else port
        self.handler = PacketHandler(float(wiring.protocol))
        self.n = n
        self.yaw_command = yaw_command
        self.limits = limits or ChainLimits()
        self.return_delay_units = return_delay_units
        self.yaw = [wiring.by_joint(f"yaw{i}") for i in range(1, n)]
        self.pitch = [wiring.by_joint(f"pitch{i}") for i in range(2, n + 1)]
        self.servos = self.yaw + self.pitch
        self._yaw_goal = np.zeros(n - 1)
        self._last = JointReading(np.zeros(n - 1), np.zeros(n - 1), False, 0)
        self._torque = False
        self._reader: Any = None
        self._byte_readers: dict[str, Any] = {}
        self._watchdog_units = 0
        self.read_failures = 0
        self.write_failures = 0

    @property
    def p2(self) -> bool:
        return self.wiring.protocol == 2

    # --- connection --------------------------------------------------------------------------
    def open(self) -> None:
        try:
            opened = self.port.openPort()
        except Exception as err:  # pyserial: missing or busy port
            raise ChainError(f"cannot open port {self.port.getPortName()}: {err}") from None
        if not opened or not self.port.setBaudRate(self.wiring.baud):
            raise ChainError(f"cannot open port {self.port.getPortName()} at {self.wiring.baud} bps")
        self._lock_port()

    def _lock_port(self) -> None:
        """Take the port for this process (flock, as pyserial's ``exclusive``): two controllers on
        one bus would fight over the servos. A port another process holds is 'busy'."""
        import fcntl

        serial_port = getattr(self.port, "ser", None)  # the SDK's PortHandler; in-process ports have none
        if serial_port is None or not hasattr(serial_port, "fileno"):
            return
        try:
            fcntl.flock(serial_port.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self.port.closePort()
            raise ChainError(f"port {self.port.getPortName()} is busy: another process holds it "
                             "(a running controller, scan or Dynamixel Wizard?)") from None

    def check(self) -> dict[int, int]:
        """Ping every wired servo and compare model numbers; raises ChainError naming the first problem."""
        from dynamixel_sdk import COMM_SUCCESS

        models = {}
        for servo in self.servos:
            model, result, _ = self.handler.ping(self.port, servo.id)
            if result != COMM_SUCCESS:
                raise ChainError(f"{self.wiring.source}: servo ID {servo.id} ({servo.joint}) does not answer "
                                 f"({self.handler.getTxRxResult(result)})")
            if model != servo.model:
                raise ChainError(f"{self.wiring.source}: servo ID {servo.id} ({servo.joint}) is model {model}, "
                                 f"the wiring says {servo.model}")
            models[servo.id] = model
        return models

    def _write1(self, servo: ServoWiring, address: int, value: int) -> None:
        from dynamixel_sdk import COMM_SUCCESS

        result, error = self.handler.write1ByteTxRx(self.port, servo.id, address, value)
        if result != COMM_SUCCESS or error:
            raise ChainError(f"servo ID {servo.id} ({servo.joint}): writing {value} to address {address} failed "
                             f"({self.handler.getTxRxResult(result)}, error {error})")

    def _write2(self, servo: ServoWiring, address: int, value: int) -> None:
        from dynamixel_sdk import COMM_SUCCESS

        result, error = self.handler.write2ByteTxRx(self.port, servo.id, address, value)
        if result != COMM_SUCCESS or error:
            raise ChainError(f"servo ID {servo.id} ({servo.joint}): writing {value} to address {address} failed")

    def arm_watchdog(self, seconds: float) -> None:
        """Bus Watchdog (2.0): each servo stops by itself when the controller is silent this long."""
        if not self.p2:
            return
        self._watchdog_units = max(1, min(127, round(seconds / 0.020)))
        for servo in self.servos:
            self._write1(servo, P2["watchdog"], self._watchdog_units)

    def _read_byte_of_all(self, name: str) -> dict[int, int] | None:
        """One sync read of a 1-byte register of every servo (2.0); None if the read failed."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead

        reader = self._byte_readers.get(name)
        if reader is None:
            reader = self._byte_readers[name] = GroupSyncRead(self.port, self.handler, P2[name], 1)
            for servo in self.servos:
                reader.addParam(servo.id)
        if reader.txRxPacket() != COMM_SUCCESS:
            return None
        try:
            return {s.id: reader.getData(s.id, P2[name], 1) for s in self.servos}
        except IndexError:  # a late, empty reply (of a write) was taken for one of these
            return None

    def _confirm(self, servo_id: int, name: str) -> tuple[int, int] | None:
        """Read one servo's 1-byte register alone: (value, status error byte), None on failure.

        A group read's status packets carry no address: after a timeout, a late reply of an
        earlier transaction can be taken for this one's. Every alarming value is read again.
        """
        from dynamixel_sdk import COMM_SUCCESS

        value, result, error = self.handler.read1ByteTxRx(self.port, servo_id, P2[name])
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
        """Clear an expired Bus Watchdog (write 0, then the period again) and restart the yaw
        goals from where the joints stopped."""
        for servo in self.servos:
            if servo.id in ids:
                self._write1(servo, P2["watchdog"], 0)
                self._write1(servo, P2["watchdog"], self._watchdog_units)
        self._yaw_goal = self._last.phi.copy()

    def start(self) -> JointReading:
        """Torque off, operating modes and Return Delay Time, goals = present positions, torque on."""
        for servo in self.servos:
            is_yaw = servo in self.yaw
            if self.p2:
                self._write1(servo, P2["torque"], 0)
                self._write1(servo, P2["rdt"], self.return_delay_units)
                position_mode = is_yaw and self.yaw_command == "position"
                self._write1(servo, P2["mode"], 3 if position_mode else 1)
            else:
                self._write1(servo, P1["torque"], 0)
                self._write1(servo, P1["rdt"], self.return_delay_units)
                wheel = not (is_yaw and self.yaw_command == "position")  # wheel mode: both limits 0
                self._write2(servo, P1["cw"], 0)
                self._write2(servo, P1["ccw"], 0 if wheel else 4095)
        reading = self.read()
        if not reading.ok:
            raise ChainError("cannot read the joint positions during start-up")
        self._yaw_goal = reading.phi.copy()
        self.write(np.zeros(self.n - 1), np.zeros(self.n - 1))
        for servo in self.servos:
            self._write1(servo, P2["torque"] if self.p2 else P1["torque"], 1)
        self._torque = True
        return reading

    def stop(self) -> None:
        """Safe stop: zero velocity (hold position), then torque off. Never raises."""
        try:
            if self._torque:
                self._yaw_goal = self._last.phi.copy()
                self.write(np.zeros(self.n - 1), np.zeros(self.n - 1))
            for servo in self.servos:
                if self.p2:  # a stopped controller must not trip the watchdog's "-1" state
                    self.handler.write1ByteTxRx(self.port, servo.id, P2["watchdog"], 0)
                self.handler.write1ByteTxRx(self.port, servo.id, P2["torque"] if self.p2 else P1["torque"], 0)
        except Exception:  # the bus may be the problem; stopping must still finish
            log.exception("chain: error during the safe stop")
        self._torque = False

    def close(self) -> None:
        try:
            self.port.closePort()
        except Exception:
            log.exception("chain: error closing the port")

    # --- per tick ------------------------------------------------------------------------------
    def _to_angle(self, servo: ServoWiring, raw: int) -> float:
        return servo.direction * (raw - servo.zero_offset) * POSITION_UNIT

    def _to_raw_position(self, servo: ServoWiring, angle: float) -> int:
        return round(servo.zero_offset + servo.direction * angle / POSITION_UNIT)

    def read(self) -> JointReading:
        """Present Position of every servo -> (phi, psi); on a failed exchange the last values."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead

        raw: dict[int, int] = {}
        failures = 0
        if self.p2:
            if self._reader is None:
                self._reader = GroupSyncRead(self.port, self.handler, P2["position"], 4)
                for servo in self.servos:
                    self._reader.addParam(servo.id)
            if self._reader.txRxPacket() == COMM_SUCCESS:
                for servo in self.servos:
                    try:
                        value = self._reader.getData(servo.id, P2["position"], 4)
                    except IndexError:  # a late, shorter reply of another transaction was taken for this one
                        failures += 1
                        continue
                    raw[servo.id] = value - (1 << 32) if value >= 1 << 31 else value
            else:
                failures = len(self.servos)
        else:
            for servo in self.servos:
                value, result, _ = self.handler.read2ByteTxRx(self.port, servo.id, P1["position"])
                if result == COMM_SUCCESS:
                    raw[servo.id] = value
                else:
                    failures += 1
        if failures:
            self.read_failures += 1
            return JointReading(self._last.phi, self._last.psi, False, failures)
        phi = np.array([self._to_angle(s, raw[s.id]) for s in self.yaw])
        psi = np.array([self._to_angle(s, raw[s.id]) for s in self.pitch])
        self._last = JointReading(phi, psi, True, 0)
        return self._last

    def _limited(self, rates: FloatArray, angles: FloatArray, limit: float) -> FloatArray:
        rates = np.clip(np.asarray(rates, dtype=float), -self.limits.max_speed, self.limits.max_speed)
        pushing_out = ((angles >= limit) & (rates > 0)) | ((angles <= -limit) & (rates < 0))
        out: FloatArray = np.where(pushing_out, 0.0, rates)
        return out

    def write(self, yaw_rate: FloatArray, pitch_rate: FloatArray, dt: float = 0.0) -> bool:
        """Command yaw rates (as Goal Velocity or integrated into Goal Position) and pitch rates."""
        from dynamixel_sdk import COMM_SUCCESS, GroupBulkWrite, GroupSyncWrite

        yaw_rate = self._limited(yaw_rate, self._last.phi, self.limits.yaw_limit)
        pitch_rate = self._limited(pitch_rate, self._last.psi, self.limits.pitch_limit)
        if self.yaw_command == "position":
            self._yaw_goal = np.clip(self._yaw_goal + yaw_rate * dt, -self.limits.yaw_limit, self.limits.yaw_limit)
        if self.p2:
            group = GroupBulkWrite(self.port, self.handler)
            for servo, rate in zip(self.yaw, yaw_rate, strict=True):
                if self.yaw_command == "position":
                    goal = self._yaw_goal[self.yaw.index(servo)]
                    group.addParam(servo.id, P2["goal_position"], 4, _le(self._to_raw_position(servo, goal), 4))
                else:
                    group.addParam(servo.id, P2["goal_velocity"], 4, _le(self._raw_velocity(servo, rate), 4))
            for servo, rate in zip(self.pitch, pitch_rate, strict=True):
                group.addParam(servo.id, P2["goal_velocity"], 4, _le(self._raw_velocity(servo, rate), 4))
            ok = bool(group.txPacket() == COMM_SUCCESS)
        else:
            speeds = GroupSyncWrite(self.port, self.handler, P1["speed"], 2)
            goals = GroupSyncWrite(self.port, self.handler, P1["goal_position"], 2)
            for servo, rate in zip(self.yaw, yaw_rate, strict=True):
                if self.yaw_command == "position":
                    goal = self._yaw_goal[self.yaw.index(servo)]
                    goals.addParam(servo.id, _le(self._to_raw_position(servo, goal), 2))
                else:
                    speeds.addParam(servo.id, _le(self._raw_speed_p1(servo, rate), 2))
            for servo, rate in zip(self.pitch, pitch_rate, strict=True):
                speeds.addParam(servo.id, _le(self._raw_speed_p1(servo, rate), 2))
            ok = bool(speeds.txPacket() == COMM_SUCCESS)
            if self.yaw_command == "position":
                ok = bool(goals.txPacket() == COMM_SUCCESS) and ok
        if not ok:
            self.write_failures += 1
        return ok

    def _raw_velocity(self, servo: ServoWiring, rate: float) -> int:
        return round(servo.direction * rate / VELOCITY_UNIT_P2)

    def _raw_speed_p1(self, servo: ServoWiring, rate: float) -> int:
        value = round(servo.direction * rate / SPEED_UNIT_P1)
        return min(abs(value), 1023) | (0x400 if value < 0 else 0)


def _le(value: int, size: int) -> list[int]:
    return list(int(value).to_bytes(size, "little", signed=True))


def wiring_for(scenario_n: int, wiring: BusWiring) -> None:
    """Check that a wiring drives every joint of an n-link robot (raises ChainError)."""
    joints = {s.joint for s in wiring.servos}
    missing = [j for j in [f"yaw{i}" for i in range(1, scenario_n)] + [f"pitch{i}" for i in range(2, scenario_n + 1)]
               if j not in joints]
    if missing:
        raise ChainError(f"{wiring.source}: no servo for joint(s) {', '.join(missing)} of the n = {scenario_n} robot")
