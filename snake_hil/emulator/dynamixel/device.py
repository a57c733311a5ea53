"""One emulated Dynamixel (any model of :data:`~snake_hil.wire.dynamixel.control_table.MODELS`; the
MX-64 the robot has): control table, instruction semantics, and the bridge to a servo in SI units.

The device answers single-servo instructions (the chain in :mod:`snake_hil.emulator.dynamixel.chain`
coordinates broadcast and sync/bulk reads). It converts raw register values to SI for its
backend -- the plant's :class:`snake_hil.sim.servo.ServoHandle` or an :class:`IdealServo` -- with
the wiring's direction sign and zero offset, so Present Position reads like the real servo on the
same joint. Modelled: access, EEPROM-lock, range, limit and length errors; Status Return Level;
REG_WRITE/ACTION; factory reset options; reboot; clear multi-turn; operating modes (1.0 wheel
mode from zero angle limits); Moving; Present Current/Load from the backend torque (Present Load,
0.1 % of stall, for models without current sensing); Hardware Error Status with Shutdown and
Alert (only REBOOT recovers); Bus Watchdog; Indirect Address / Indirect Data (reads and writes
through them, with the target's rules); the supply voltage and internal temperature (settable,
with the Input Voltage and Overheating errors beyond the limits); Realtime Tick from the bus
clock; Moving Status (profile type, Profile Ongoing, In-Position); the operating modes the
model's file lists (others are a Data Range Error): current, velocity, position, extended
position, current-based position and PWM, with Goal Current within Current Limit and Goal PWM
within PWM Limit (beyond: Data Limit Error), both reset to their limits on a write of Operating
Mode, as the e-Manual says (the gains it also resets per mode are not: their per-mode values are
not published); Present PWM from the backend's duty. The device hands its model's motor envelope
(stall torque, no-load speed, stall current at the rated voltage) and its supply voltage to the
backend, which simulates the modes. Not modelled: Following Error, heating, Drive Mode's
reverse direction and time-based profile, Homing Offset.

Protocol 1.0 angle limits (modelling choice): in joint mode (not wheel mode, where both CW and
CCW Angle Limit are 0, nor multi-turn mode, where both are 4095) a Goal Position outside
[CW Angle Limit, CCW Angle Limit] is refused -- the status carries the Angle Limit bit (0x02)
and the goal is not applied, so the servo holds its previous goal. The e-Manual only says the
bit is set "if the Goal Position is set outside of the range between CW Angle Limit and CCW
Angle Limit"; what the firmware then does with the goal is not documented, and refusing the
write is the conservative reading (the joint never travels past a limit). REG_WRITE is checked
at registration; SYNC_WRITE applies the check per servo, silently. Moving Speed in joint mode
bounds the speed to the goal (0-1023 x 0.114 rpm; 0 = no speed control, the servo's maximum),
handed to the backend as Profile Velocity.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from snake_hil.emulator.backend import JointBackend
from snake_hil.wire.dynamixel.control_table import Memory, ModelSpec, OperatingMode, Register, baud_of
from snake_hil.wire.dynamixel.protocol import Instruction, encode_status1, encode_status2

_POSITION_MODES = (OperatingMode.POSITION, OperatingMode.EXTENDED_POSITION, OperatingMode.CURRENT_BASED_POSITION)
#: Operating Mode register values -> what the backend simulates
_MODE_OF = {int(mode): mode for mode in OperatingMode}

# Protocol 2.0 status error numbers
RESULT_FAIL, INSTRUCTION_ERROR, CRC_ERROR, DATA_RANGE, DATA_LENGTH, DATA_LIMIT, ACCESS_ERROR = 1, 2, 3, 4, 5, 6, 7
ALERT = 0x80
# Protocol 1.0 status error bits
P1_ANGLE_LIMIT, P1_RANGE, P1_CHECKSUM, P1_OVERLOAD, P1_INSTRUCTION = 0x02, 0x08, 0x10, 0x20, 0x40
# Hardware Error Status bits (2.0)
HW_VOLTAGE, HW_OVERHEAT, HW_ENCODER, HW_SHOCK, HW_OVERLOAD = 0x01, 0x04, 0x08, 0x10, 0x20
#: Moving Status's In-Position: within this many pulses of Goal Position, at rest (a modelling choice)
IN_POSITION_PULSES = 2
_READS = frozenset((Instruction.READ, Instruction.SYNC_READ, Instruction.BULK_READ))
CLEAR_MULTI_TURN = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])


class ServoBackend(JointBackend, Protocol):
    """What a Dynamixel device drives: a joint, with its current, PWM, supply and motor envelope."""

    def set_goal_current(self, current: float) -> None: ...
    def set_goal_pwm(self, duty: float) -> None: ...
    def set_supply(self, voltage: float) -> None: ...
    def set_motor(self, stall_torque: float, no_load_speed: float, stall_current: float,
                  rated_voltage: float) -> None: ...

    @property
    def present_pwm(self) -> float: ...
    @property
    def moving(self) -> bool: ...


@dataclass
class DeviceConfig:
    """Emulator-side settings of one servo (not in its control table)."""

    #: joint direction sign and raw zero offset, as in the wiring file
    direction: int = 1
    zero_offset: int = 2048
    #: answer FAST_SYNC_READ / FAST_BULK_READ (MX(2.0) does not list them; off = silence)
    fast_read: bool = False
    #: a status is sent for an instruction with a bad CRC addressed to this ID (real MX: unknown)
    reply_to_bad_crc: bool = False
    #: the supply at the servo [V] (None: the model's rated voltage) and its internal temperature [C]
    input_voltage: float | None = None
    temperature: float = 30.0


class WriteError(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass
class Mx64Device:
    """An MX-64 with Protocol 2.0 (model 311) or 1.0 (model 310) firmware."""

    spec: ModelSpec
    backend: ServoBackend
    config: DeviceConfig = field(default_factory=DeviceConfig)
    initial_id: int = 1
    initial_baud: int = 1_000_000

    def __post_init__(self) -> None:
        spec = self.spec
        # raw units in SI, from the control table
        self._position_unit = spec.scale("Present Position")
        self._velocity_unit = spec.scale("Goal Velocity" if spec.protocol == 2 else "Moving Speed")
        self._return_delay_unit = spec.scale("Return Delay Time")
        self._p2 = spec.protocol == 2
        self._current_sensing = spec.has("Present Current")
        self._position_max = spec.register("Present Position").maximum
        # the one-byte registers read on every exchange and tick, read straight from the image
        self._id_at = _byte_address(spec, "ID")
        self._baud_at = _byte_address(spec, "Baud Rate")
        self._rdt_at = _byte_address(spec, "Return Delay Time")
        self._torque_at = _byte_address(spec, "Torque Enable")
        self._level_at = _byte_address(spec, "Status Return Level")
        if self._p2:
            self._hw_error_at = _byte_address(spec, "Hardware Error Status")
            self._watchdog_at = _byte_address(spec, "Bus Watchdog")
            self._watchdog_unit = spec.scale("Bus Watchdog")
            self._mode_at = _byte_address(spec, "Operating Mode")
        self._present = _present_registers(spec)
        self._bauds: dict[int, int] = {}
        self._refresh_plans: dict[tuple[int, int], tuple[Callable[[], None], ...]] = {}
        self._fillers: dict[str, Callable[[], None]] = {
            "Present Position": self._fill_position, "Present Velocity": self._fill_velocity,
            "Present Speed": self._fill_velocity, "Present Current": self._fill_torque,
            "Present Load": self._fill_torque, "Moving": self._fill_moving,
            "Present Input Voltage": self._fill_voltage, "Present Voltage": self._fill_voltage,
            "Present Temperature": self._fill_temperature, "Realtime Tick": self._fill_tick,
            "Moving Status": self._fill_moving_status, "Present PWM": self._fill_pwm}
        #: writes of exactly one goal register (2.0), by (address, length): the control loop's traffic
        self._goal_writes: dict[tuple[int, int], Callable[[bytes], int]] = {}
        if self._p2:
            for name, setter in (("Goal Position", self._write_goal_position),
                                 ("Goal Velocity", self._write_goal_velocity)):
                reg = spec.register(name)
                if reg.writable and not reg.eeprom and reg.size == 4 and reg.signed:
                    self._goal_writes[(reg.address, reg.size)] = setter
            self._goal_position = spec.register("Goal Position")
            self._goal_velocity = spec.register("Goal Velocity")
        self._write_plans: dict[tuple[int, int], tuple[tuple[Register, int, int], ...] | int] = {}
        self._indirect_spans: dict[tuple[int, int], bool] = {}
        self.memory = Memory(self.spec)
        self.memory.set("ID", self.initial_id)
        from snake_hil.wire.dynamixel.control_table import register_value_for_baud

        self.memory.set("Baud Rate", register_value_for_baud(self.spec, self.initial_baud))
        self._eeprom_defaults = {"ID": self.initial_id, "Baud Rate": self.memory.get("Baud Rate")}
        self._registered: tuple[int, bytes] | None = None
        self._turn_offset = 0
        self.silent = False  # fault hook: the servo does not answer at all
        rated = self.config.input_voltage
        self._input_voltage = float(rated) if rated is not None else spec.rated_voltage
        self._temperature = float(self.config.temperature)
        self.last_contact = 0.0
        self.watchdog_expired = False
        self._full_duty = spec.register("PWM Limit").maximum if spec.has("PWM Limit") else 885
        self.backend.set_motor(spec.stall_torque, spec.no_load_speed, spec.stall_current, spec.rated_voltage)
        self._apply_mode()
        self.set_supply()  # a supply configured out of its limits is an error from the start

    # --- identity ----------------------------------------------------------------------------
    @property
    def protocol(self) -> int:
        return self.spec.protocol

    @property
    def id(self) -> int:
        return self.memory.data[self._id_at]

    @property
    def baud(self) -> int:
        value = self.memory.data[self._baud_at]
        baud = self._bauds.get(value)
        if baud is None:
            baud = self._bauds[value] = baud_of(self.spec, value)
        return baud

    @property
    def return_delay(self) -> float:
        return self.memory.data[self._rdt_at] * self._return_delay_unit

    @property
    def torque_on(self) -> bool:
        return self.memory.data[self._torque_at] == 1

    @property
    def hardware_error(self) -> int:
        return self.memory.data[self._hw_error_at] if self._p2 else self._p1_hw_error

    _p1_hw_error: int = 0

    # --- status --------------------------------------------------------------------------------
    def status(self, error: int, params: bytes = b"", servo_id: int | None = None) -> bytes:
        """A status packet from this servo (``servo_id``: the ID the instruction was sent to)."""
        sender = self.memory.data[self._id_at] if servo_id is None else servo_id
        if self._p2:
            return encode_status2(sender, error | (ALERT if self.memory.data[self._hw_error_at] else 0), params)
        return encode_status1(sender, error | self._p1_hw_error, params)  # 1.0: the error's own bit

    def answers(self, instruction: int) -> bool:
        """Status Return Level: 0 = PING only, 1 = PING and reads, 2 = everything."""
        level = self.memory.data[self._level_at]
        if instruction == Instruction.PING:
            return True
        return level >= 2 or (level == 1 and instruction in _READS)

    def _error(self, code: int) -> int:
        """An error number of 2.0 expressed for this protocol (1.0: a Data Limit is the Angle Limit bit)."""
        if self.protocol == 2:
            return code
        return {INSTRUCTION_ERROR: P1_INSTRUCTION, DATA_LIMIT: P1_ANGLE_LIMIT}.get(code, P1_RANGE)

    # --- reading -----------------------------------------------------------------------------
    def refresh(self, address: int = 0, length: int | None = None) -> None:
        """Copy the backend's present state into the control table (raw units).

        With ``address`` and ``length``: only the present-state registers that overlap those bytes
        (what a read of them returns; the backend's other values are not even asked for).
        """
        span = (address, self.spec.size - address if length is None else length)
        fillers = self._refresh_plans.get(span)
        if fillers is None:
            end = address + span[1]
            wanted = {name for name, start, stop in self._present if start < end and address < stop}
            # in the order of the full refresh (position, velocity, torque, moving)
            fillers = tuple(self._fillers[name] for name, _, _ in self._present if name in wanted)
            if len(self._refresh_plans) < 64:
                self._refresh_plans[span] = fillers
        for fill in fillers:
            fill()

    def _fill_position(self) -> None:
        cfg = self.config
        raw = cfg.zero_offset + cfg.direction * round(self.backend.present_position / self._position_unit)
        if self._p2:
            self.memory.set("Present Position", raw - self._turn_offset)
        else:
            self.memory.set("Present Position", max(0, min(self._position_max, raw - self._turn_offset)))

    def _fill_velocity(self) -> None:
        velocity = self.config.direction * self.backend.present_velocity
        raw_velocity = round(velocity / self._velocity_unit)
        if self._p2:
            self.memory.set("Present Velocity", raw_velocity)
        else:
            self.memory.set("Present Speed", _p1_signed(raw_velocity))

    def _fill_torque(self) -> None:
        torque = self.config.direction * self.backend.present_torque if self.torque_on else 0.0
        spec = self.spec
        if self._p2 and self._current_sensing:  # the current that torque takes (linear to stall)
            reg = spec.register("Present Current")
            current = round(torque / spec.stall_torque * spec.stall_current / reg.scale)
            self.memory.set("Present Current", max(reg.minimum, min(reg.maximum, current)))
        elif self._p2:  # Present Load: 0.1 % of the stall torque, signed
            reg = spec.register("Present Load")
            load = round(torque / spec.stall_torque * 1000)
            self.memory.set("Present Load", max(reg.minimum, min(reg.maximum, load)))
        else:
            self.memory.set("Present Load", _p1_signed(round(torque / spec.stall_torque * 1023)))

    def _fill_moving(self) -> None:
        self.memory.set("Moving", 1 if self.backend.moving else 0)

    def _fill_moving_status(self) -> None:
        """Moving Status (2.0): the profile type (bits 4-5: none, rectangular, triangular or trapezoidal,
        from Profile Velocity / Acceleration and the distance still to go), Profile Ongoing (bit 1:
        the backend moving towards a Goal Position) and, in the position modes, In-Position (bit 0:
        not moving and within ``IN_POSITION_PULSES`` of the goal; the e-Manual gives no threshold,
        this is a modelling choice). Following Error (bit 3) is not modelled."""
        m = self.memory
        velocity, acceleration = m.get("Profile Velocity"), m.get("Profile Acceleration")
        self._fill_position()
        to_go = abs(m.get("Goal Position") - m.get("Present Position"))
        position_mode = m.data[self._mode_at] in (3, 4, 5)
        if velocity == 0:
            profile = 0x00
        elif acceleration == 0:
            profile = 0x10
        else:  # triangular when speeding up and slowing down would take more than the distance left
            v = velocity * self.spec.scale("Profile Velocity")
            a = acceleration * self.spec.scale("Profile Acceleration")
            profile = 0x20 if v * v / a > to_go * self._position_unit else 0x30
        moving = bool(self.backend.moving)
        status = profile | (0x02 if moving and position_mode else 0)
        if position_mode and not moving and to_go <= IN_POSITION_PULSES:
            status |= 0x01
        m.set("Moving Status", status)

    def _fill_pwm(self) -> None:
        """Present PWM: the backend's duty, full duty being PWM Limit's largest value (885 = 100 %)."""
        reg = self.spec.register("Present PWM")
        duty = self.config.direction * self.backend.present_pwm if self.torque_on else 0.0
        self.memory.set("Present PWM", max(reg.minimum, min(reg.maximum, round(duty * self._full_duty))))

    def _fill_voltage(self) -> None:
        name = "Present Input Voltage" if self._p2 else "Present Voltage"
        reg = self.spec.register(name)
        self.memory.set(name, max(reg.minimum, min(reg.maximum, round(self.input_voltage / reg.scale))))

    def _fill_temperature(self) -> None:
        reg = self.spec.register("Present Temperature")
        self.memory.set("Present Temperature", max(reg.minimum, min(reg.maximum, round(self.temperature))))

    def _fill_tick(self) -> None:
        """Realtime Tick: milliseconds of the bus clock at the last instruction, modulo 32768."""
        self.memory.set("Realtime Tick", int(self.last_contact * 1000.0) % 32768)

    @property
    def input_voltage(self) -> float:
        return self._input_voltage

    @property
    def temperature(self) -> float:
        return self._temperature

    def set_supply(self, voltage: float | None = None, temperature: float | None = None) -> None:
        """Change the supply voltage [V] or the internal temperature [C]. Outside the Min/Max Voltage
        Limit sets the Input Voltage error, above the Temperature Limit the Overheating error (what
        Shutdown lists among them turns the torque off until REBOOT, as for any hardware error)."""
        if voltage is not None:
            if not (math.isfinite(voltage) and voltage >= 0):
                raise ValueError(f"servo {self.id}: supply voltage {voltage!r} V must be a finite number >= 0")
            self._input_voltage = float(voltage)
        self.backend.set_supply(self._input_voltage)
        if temperature is not None:
            self._temperature = float(temperature)
        m, spec = self.memory, self.spec
        bad_voltage = False
        if spec.has("Min Voltage Limit") and spec.has("Max Voltage Limit"):
            scale = spec.scale("Min Voltage Limit")
            low, high = m.get("Min Voltage Limit") * scale, m.get("Max Voltage Limit") * scale
            bad_voltage = not low - 1e-9 <= self._input_voltage <= high + 1e-9
        too_hot = self._temperature > m.get("Temperature Limit")
        if not self._p2:  # 1.0 has no REBOOT: its error bits follow the conditions
            self._p1_hw_error &= ~(HW_VOLTAGE | HW_OVERHEAT)
        if bad_voltage:
            self.raise_hardware_error(HW_VOLTAGE)
        if too_hot:
            self.raise_hardware_error(HW_OVERHEAT)

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data) of a READ; past the end of the table: Access Error and no data. An
        Indirect Data byte reads as the byte its Indirect Address points at."""
        if length <= 0 or address < 0 or address + length > self.spec.size:
            return self._error(ACCESS_ERROR), b""
        self.refresh(address, length)
        if not self._touches_indirect(address, length):
            return 0, bytes(self.memory.data[address : address + length])
        data = bytearray(self.memory.data[address : address + length])
        for offset, target in self._indirect_targets(address, length):
            self.refresh(target, 1)
            data[offset] = self.memory.data[target]
        return 0, bytes(data)

    def _touches_indirect(self, address: int, length: int) -> bool:
        """Whether a span includes Indirect Data bytes (worked out once per span: the control loop's
        reads and writes are a few spans, asked every tick)."""
        known = self._indirect_spans.get((address, length))
        if known is None:
            known = self.spec.indirect_span(address, length)
            if len(self._indirect_spans) < 256:
                self._indirect_spans[(address, length)] = known
        return known

    def _indirect_targets(self, address: int, length: int) -> list[tuple[int, int]]:
        """(offset in the span, target address) of every Indirect Data byte in [address, address + length)."""
        pointers = self.spec.indirect_data
        memory = self.memory.data
        return [(offset, int.from_bytes(memory[pointers[address + offset] : pointers[address + offset] + 2], "little"))
                for offset in range(length) if address + offset in pointers]

    # --- writing -------------------------------------------------------------------------------
    def _registers_in(self, address: int, data: bytes) -> list[tuple[Register, int]]:
        """Whole registers covered by a write and their new values, or raise WriteError."""
        plan = self._write_plans.get((address, len(data)))
        if plan is None:
            plan = self._write_plan(address, len(data))
        if isinstance(plan, int):
            raise WriteError(plan)
        covered = [(reg, int.from_bytes(data[start:stop], "little", signed=reg.signed)) for reg, start, stop in plan]
        for reg, value in covered:
            if not reg.writable:
                raise WriteError(ACCESS_ERROR)
            if reg.eeprom and self.spec.eeprom_locked_by_torque and self.torque_on and reg.name != "Torque Enable":
                raise WriteError(ACCESS_ERROR)
            if not reg.minimum <= value <= reg.maximum:
                raise WriteError(DATA_RANGE)
            self._check_limit(reg, value)
        return covered

    def _write_plan(self, address: int, length: int) -> tuple[tuple[Register, int, int], ...] | int:
        """Which whole registers a write of ``length`` bytes at ``address`` covers -- (register, first
        and end offset in the data) -- or the error number if the span itself is refused. Depends on
        the span alone, so it is worked out once per span."""
        end = address + length
        plan: tuple[tuple[Register, int, int], ...] | int
        if not length or address < 0 or end > self.spec.size:
            plan = ACCESS_ERROR
        else:
            covered: list[tuple[Register, int, int]] = []
            position = address
            while position < end:
                reg = self.spec.at(position)
                if reg is None or not reg.writable:
                    covered, plan = [], ACCESS_ERROR
                    break
                if reg.address != position or reg.end > end:
                    covered, plan = [], DATA_LENGTH
                    break
                covered.append((reg, position - address, reg.end - address))
                position = reg.end
            else:
                plan = tuple(covered)
        if len(self._write_plans) < 256:  # any span a host may send; the usual ones are few
            self._write_plans[(address, length)] = plan
        return plan

    def _check_limit(self, reg: Register, value: int) -> None:
        m = self.memory
        goals = ("Goal Velocity", "Goal Position", "Moving Speed", "Goal Current", "Goal PWM")
        if self.watchdog_expired and reg.name in goals:
            raise WriteError(DATA_RANGE)
        if self._p2:
            if reg.name == "Goal Velocity" and abs(value) > m.get("Velocity Limit"):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Goal Current" and abs(value) > m.get("Current Limit"):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Goal PWM" and abs(value) > m.get("PWM Limit"):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Operating Mode" and value not in self.spec.operating_modes:
                raise WriteError(DATA_RANGE)
            if reg.name == "Goal Position" and m.get("Operating Mode") == 3 and not (
                m.get("Min Position Limit") <= value <= m.get("Max Position Limit")
            ):
                raise WriteError(DATA_LIMIT)
            if reg.name == "Bus Watchdog" and value == 0:
                self._clear_watchdog()
        elif reg.name == "Goal Position" and self._p1_joint_mode() and not (
            m.get("CW Angle Limit") <= value <= m.get("CCW Angle Limit")
        ):
            raise WriteError(DATA_LIMIT)  # -> the 1.0 Angle Limit error bit

    def write(self, address: int, data: bytes) -> int:
        """Apply a WRITE; returns the error (0 on success)."""
        goal = self._goal_writes.get((address, len(data)))
        if goal is not None:
            return goal(data)
        if self._touches_indirect(address, len(data)):
            return self._write_indirect(address, data)
        try:
            covered = self._registers_in(address, data)
        except WriteError as err:
            return self._error(err.code)
        memory = self.memory
        for reg, value in covered:
            if reg.name == "Bus Watchdog" and self._p2:
                self._clear_watchdog()
            memory.set(reg.name, value)
        for reg, _ in covered:
            self._apply(reg.name)
        return 0

    def _write_indirect(self, address: int, data: bytes) -> int:
        """A WRITE that includes Indirect Data bytes (see :meth:`_indirect_plan`); 0 or the error."""
        try:
            covered, plain = self._indirect_plan(address, data)
        except WriteError as err:
            return self._error(err.code)
        memory = self.memory
        for where, value in plain:
            memory.data[where] = value
        for reg, value in covered:
            memory.set(reg.name, value)
        for reg, _ in covered:
            self._apply(reg.name)
        return 0

    def _indirect_plan(self, address: int, data: bytes) -> tuple[list[tuple[Register, int]], list[tuple[int, int]]]:
        """What a write that includes Indirect Data bytes does -- (registers and values, plain bytes) --
        or raise WriteError; nothing is written. Each Indirect Data byte goes to the byte its Indirect
        Address points at, and the bytes so written must make whole registers there, which obey
        their own rules (access, EEPROM lock, range, limits): as the e-Manual says, the Indirect Data
        "inherits" the target's properties. A target that is itself an Indirect Data byte (each
        points at itself until mapped) is a plain byte, stored and read as it is. The write's other
        bytes must be whole registers too; one that rewrites an Indirect Address, or a byte also
        written through Indirect Data, in the same packet is refused (Access Error): which would
        win is not documented."""
        targets = dict(self._indirect_targets(address, len(data)))
        pointers = set(self.spec.indirect_data.values())
        writes: dict[int, int] = {}  # target address -> byte
        plain: list[tuple[int, int]] = []  # Indirect Data bytes as targets: stored as they are
        direct: list[tuple[int, int]] = []  # (address, byte) of the write's own, non-indirect bytes
        for offset, value in enumerate(data):
            if offset in targets:
                target = targets[offset]
                if target in writes or any(t == target for t, _ in plain):
                    raise WriteError(ACCESS_ERROR)  # two Indirect Data bytes on one target
                if target in self.spec.indirect_data:
                    plain.append((target, value))
                else:
                    writes[target] = value
            else:
                where = address + offset
                if any(p <= where < p + 2 for p in pointers) or where in writes:
                    raise WriteError(ACCESS_ERROR)
                direct.append((where, value))
        if any(where in writes for where, _ in direct):
            raise WriteError(ACCESS_ERROR)
        runs: list[tuple[int, bytes]] = []
        for pairs in (sorted(writes.items()), direct):  # consecutive addresses make one run
            start: int | None = None
            chunk = bytearray()
            for where, value in pairs:
                if start is not None and where == start + len(chunk):
                    chunk.append(value)
                    continue
                if start is not None:
                    runs.append((start, bytes(chunk)))
                start, chunk = where, bytearray([value])
            if start is not None:
                runs.append((start, bytes(chunk)))
        covered: list[tuple[Register, int]] = []
        for run_start, run in runs:
            covered += self._registers_in(run_start, run)
        return covered, plain

    def _write_goal_position(self, data: bytes) -> int:
        """:meth:`write` of Goal Position alone (2.0): the same checks, in the same order."""
        reg, m = self._goal_position, self.memory
        value = int.from_bytes(data, "little", signed=True)
        if not reg.minimum <= value <= reg.maximum or self.watchdog_expired:
            return DATA_RANGE
        if m.data[self._mode_at] == 3 and not m.get("Min Position Limit") <= value <= m.get("Max Position Limit"):
            return DATA_LIMIT
        m.data[reg.address : reg.address + 4] = data
        cfg = self.config
        raw = value + self._turn_offset
        self.backend.set_goal_position(cfg.direction * (raw - cfg.zero_offset) * self._position_unit)
        return 0

    def _write_goal_velocity(self, data: bytes) -> int:
        """:meth:`write` of Goal Velocity alone (2.0): the same checks, in the same order."""
        reg, m = self._goal_velocity, self.memory
        value = int.from_bytes(data, "little", signed=True)
        if not reg.minimum <= value <= reg.maximum or self.watchdog_expired:
            return DATA_RANGE
        if abs(value) > m.get("Velocity Limit"):
            return DATA_LIMIT
        m.data[reg.address : reg.address + 4] = data
        self.backend.set_goal_velocity(self.config.direction * value * self._velocity_unit)
        return 0

    def _apply(self, name: str) -> None:
        m, cfg, backend = self.memory, self.config, self.backend
        if name == "Torque Enable":
            enabled = m.get("Torque Enable") == 1 and not self._shut_down()
            if not enabled:
                m.set("Torque Enable", 0)
            elif self.protocol == 2 and m.get("Operating Mode") == 3:
                self._single_turn()
            backend.set_torque(enabled)
        elif name in ("Operating Mode", "CW Angle Limit", "CCW Angle Limit"):
            self._apply_mode()
        elif name == "Goal Velocity":
            backend.set_goal_velocity(cfg.direction * m.get("Goal Velocity") * self._velocity_unit)
        elif name == "Goal Position":
            raw = m.get("Goal Position") + self._turn_offset
            backend.set_goal_position(cfg.direction * (raw - cfg.zero_offset) * self._position_unit)
        elif name in ("Goal Current", "Current Limit"):
            self._apply_goal_current()
        elif name in ("Goal PWM", "PWM Limit"):
            self._apply_goal_pwm()
        elif name in ("Profile Acceleration", "Profile Velocity"):
            accel = m.get("Profile Acceleration") * self.spec.scale("Profile Acceleration")
            backend.set_profile(accel, m.get("Profile Velocity") * self.spec.scale("Profile Velocity"))
        elif name == "Moving Speed":
            speed = m.get("Moving Speed")
            if self._wheel_mode():
                magnitude = (speed & 0x3FF) * self._velocity_unit
                sign = -1.0 if speed & 0x400 else 1.0
                backend.set_goal_velocity(cfg.direction * sign * magnitude)
            else:
                backend.set_profile(0.0, (speed & 0x3FF) * self._velocity_unit)
        elif name == "Bus Watchdog":
            self._clear_watchdog()

    def _wheel_mode(self) -> bool:
        return self.protocol == 1 and self.memory.get("CW Angle Limit") == 0 and self.memory.get("CCW Angle Limit") == 0

    def _p1_joint_mode(self) -> bool:
        """Protocol 1.0 joint mode: neither wheel mode (both limits 0) nor multi-turn (both 4095)."""
        if self.protocol != 1:
            return False
        cw, ccw = self.memory.get("CW Angle Limit"), self.memory.get("CCW Angle Limit")
        return not (cw == ccw == 0 or cw == ccw == 4095)

    def _apply_mode(self) -> None:
        """A write of Operating Mode (or the 1.0 angle limits): the backend's mode; on 2.0, Profile
        Velocity / Acceleration to 0 and Goal PWM / Goal Current to PWM Limit / Current Limit."""
        m = self.memory
        kind = self._backend_mode()
        if self.protocol == 2:
            mode = m.get("Operating Mode")
            m.set("Profile Acceleration", 0)
            m.set("Profile Velocity", 0)
            self.backend.set_profile(0.0, 0.0)
            for goal, limit in (("Goal PWM", "PWM Limit"), ("Goal Current", "Current Limit")):
                if self.spec.has(goal) and self.spec.has(limit):
                    m.set(goal, m.get(limit))
            if mode == 3:
                self._single_turn()
        self.backend.set_mode(kind)
        self._apply_goal_current()
        self._apply_goal_pwm()

    def _boot_goals(self) -> None:
        """The RAM goals at boot (REBOOT, FACTORY_RESET), registers and backend alike: the mode from
        its register, no profile, Goal PWM / Current at their limits, Goal Velocity 0, Goal Position
        where the joint is (its register is not rewritten), Present Position within one turn."""
        self._apply_mode()
        self._single_turn()
        self.backend.set_goal_velocity(0.0)
        self.backend.set_goal_position(self.backend.present_position)

    def _backend_mode(self) -> OperatingMode:
        """What the backend simulates for the Operating Mode register (1.0: wheel or joint mode)."""
        if self.protocol == 2:
            return _MODE_OF.get(self.memory.get("Operating Mode"), OperatingMode.POSITION)
        return OperatingMode.VELOCITY if self._wheel_mode() else OperatingMode.POSITION

    def _apply_goal_current(self) -> None:
        """Goal Current (within Current Limit) to the backend in A; without one, no current limit."""
        m, spec = self.memory, self.spec
        if not (spec.has("Goal Current") and spec.has("Current Limit")):
            self.backend.set_goal_current(math.inf)
            return
        raw = max(-m.get("Current Limit"), min(m.get("Current Limit"), m.get("Goal Current")))
        self.backend.set_goal_current(self.config.direction * raw * spec.scale("Goal Current"))

    def _apply_goal_pwm(self) -> None:
        """Goal PWM (within PWM Limit) to the backend as a duty; without one, full duty."""
        m, spec = self.memory, self.spec
        if not (spec.has("Goal PWM") and spec.has("PWM Limit")):
            self.backend.set_goal_pwm(1.0)
            return
        raw = max(-m.get("PWM Limit"), min(m.get("PWM Limit"), m.get("Goal PWM")))
        self.backend.set_goal_pwm(self.config.direction * raw / self._full_duty)

    def _single_turn(self) -> None:
        """Present Position back within one turn (position mode, torque on, reboot)."""
        cfg = self.config
        raw = cfg.zero_offset + cfg.direction * round(self.backend.present_position / self._position_unit)
        self._turn_offset = (raw // 4096) * 4096

    # --- faults ------------------------------------------------------------------------------
    def _shut_down(self) -> bool:
        if self.protocol == 2:
            return bool(self.memory.get("Hardware Error Status") & self.memory.get("Shutdown"))
        return bool(self._p1_hw_error & self.memory.get("Shutdown"))

    def raise_hardware_error(self, bits: int) -> None:
        """Set Hardware Error Status bits; an error in Shutdown turns torque off until REBOOT."""
        if self.protocol == 2:
            self.memory.set("Hardware Error Status", self.memory.get("Hardware Error Status") | bits)
        else:
            self._p1_hw_error |= P1_OVERLOAD if bits & HW_OVERLOAD else bits
        if self._shut_down():
            self.memory.set("Torque Enable", 0)
            self.backend.set_torque(False)

    def _clear_watchdog(self) -> None:
        """Bus Watchdog written: the error is cleared, and a current or PWM mode it stopped drives again."""
        if self.watchdog_expired and self._p2 and self.memory.data[self._mode_at] in (OperatingMode.CURRENT,
                                                                                     OperatingMode.PWM):
            self.backend.set_mode(self._backend_mode())
        self.watchdog_expired = False

    def touches_watchdog(self, address: int, length: int) -> bool:
        """Whether a write of these bytes covers what the Bus Watchdog depends on (its own register
        or Torque Enable)."""
        if not self._p2:
            return False
        if self._touches_indirect(address, length):  # its targets may be (conservatively: yes)
            return True
        end = address + length
        return address <= self._torque_at < end or address <= self._watchdog_at < end

    def watchdog_deadline(self) -> float:
        """When :meth:`check_watchdog` could first stop this servo, as things stand (inf: it cannot,
        until an instruction or a fault changes its Torque Enable, Bus Watchdog or last contact)."""
        if not self._p2 or self.watchdog_expired:
            return math.inf
        data = self.memory.data
        period = data[self._watchdog_at]
        if data[self._torque_at] != 1 or not 0 < period <= 127:
            return math.inf
        return self.last_contact + period * self._watchdog_unit

    def check_watchdog(self, now: float) -> None:
        """Stop the servo when the host has been silent longer than Bus Watchdog (2.0)."""
        if not self._p2 or self.watchdog_expired:
            return
        data = self.memory.data
        if data[self._torque_at] != 1:  # torque off
            return
        period = data[self._watchdog_at]
        if 0 < period <= 127 and now - self.last_contact > period * self._watchdog_unit:
            self.watchdog_expired = True
            self.memory.set("Bus Watchdog", 255)  # reads as -1
            self.memory.set("Goal Velocity", 0)
            self.backend.set_goal_velocity(0.0)
            self.backend.set_goal_position(self.backend.present_position)
            if data[self._mode_at] in (OperatingMode.CURRENT, OperatingMode.PWM):
                # "the DYNAMIXEL will stop": without a position or velocity goal, braked to rest (a
                # modelling choice; Goal Current / PWM keep their values, read-only until cleared)
                self.backend.set_mode(OperatingMode.VELOCITY)

    # --- instructions ---------------------------------------------------------------------------
    def handle(self, instruction: int, params: bytes, broadcast: bool) -> bytes | None:
        """Execute one instruction addressed to this servo; return its status packet or None."""
        addressed_as = self.id  # a write to ID answers with the old ID
        reply = self._execute(instruction, params, broadcast)
        pending = self.take_pending_status()
        if reply is None or (broadcast and instruction != Instruction.PING):
            return None
        error, data = reply
        if not self.answers(instruction):
            return None
        return pending if pending is not None else self.status(error, data, addressed_as)

    def _execute(self, instruction: int, params: bytes, broadcast: bool) -> tuple[int, bytes] | None:
        p2 = self.protocol == 2
        if instruction == Instruction.PING:
            if p2:
                return 0, bytes([self.spec.model_number & 0xFF, self.spec.model_number >> 8, self.spec.firmware])
            return 0, b""
        if instruction == Instruction.READ:
            if p2 and len(params) == 4:
                return self.read(params[0] | params[1] << 8, params[2] | params[3] << 8)
            if not p2 and len(params) == 2:
                return self.read(params[0], params[1])
            return self._error(DATA_LENGTH if p2 else INSTRUCTION_ERROR), b""
        if instruction in (Instruction.WRITE, Instruction.REG_WRITE):
            head = 2 if p2 else 1
            if len(params) <= head:
                return self._error(DATA_LENGTH if p2 else INSTRUCTION_ERROR), b""
            address = params[0] | (params[1] << 8 if p2 else 0)
            data = params[head:]
            if instruction == Instruction.WRITE:
                return self.write(address, data), b""
            try:  # checked at registration, through Indirect Data too (ACTION resolves the pointers again)
                if self._touches_indirect(address, len(data)):
                    self._indirect_plan(address, data)
                else:
                    self._registers_in(address, data)
            except WriteError as err:
                return self._error(err.code), b""
            self._registered = (address, data)
            self.memory.set("Registered Instruction" if p2 else "Registered", 1)
            return 0, b""
        if instruction == Instruction.ACTION:
            if self._registered is None:
                return self._error(INSTRUCTION_ERROR), b""
            address, data = self._registered
            self._registered = None
            self.memory.set("Registered Instruction" if p2 else "Registered", 0)
            return self.write(address, data), b""
        if instruction == Instruction.FACTORY_RESET:
            option = params[0] if params else 0xFF
            if broadcast and option == 0xFF:
                return None  # MX(2.0) ignores a broadcast reset of everything
            if p2 and self.torque_on:
                return ACCESS_ERROR, b""
            keep = {0xFF: (), 0x01: ("ID",), 0x02: ("ID", "Baud Rate")}.get(option if p2 else 0xFF)
            if keep is None:
                return self._error(DATA_RANGE), b""
            status = self.status(0)  # sent with the old ID, before the reset
            self.memory.reset(keep=keep)
            self.watchdog_expired = False
            self.backend.set_torque(False)
            self._boot_goals()
            self._pending_status = status
            return 0, b""
        if p2 and instruction == Instruction.REBOOT:
            self.memory.reset_ram()
            self.watchdog_expired = False
            self._registered = None
            self.backend.set_torque(False)
            self._boot_goals()
            self.set_supply()  # a supply still out of its limits is an error again at boot
            return 0, b""
        if p2 and instruction == Instruction.CLEAR:
            if params != CLEAR_MULTI_TURN:
                return DATA_RANGE, b""
            if self.backend.moving:
                return RESULT_FAIL, b""
            self._single_turn()
            return 0, b""
        return self._error(INSTRUCTION_ERROR), b""

    _pending_status: bytes | None = None

    def take_pending_status(self) -> bytes | None:
        """A status composed before the instruction changed the ID (factory reset)."""
        status, self._pending_status = self._pending_status, None
        return status


#: the registers :meth:`Mx64Device.refresh` fills from the backend, per protocol
_PRESENT = {2: ("Present Position", "Present Velocity", ("Present Current", "Present Load"), "Moving",
                ("Present Input Voltage",), ("Present Temperature",), ("Realtime Tick", None),
                ("Moving Status", None), ("Present PWM", None)),
            1: ("Present Position", "Present Speed", ("Present Load",), "Moving", ("Present Voltage",),
                ("Present Temperature",), ("Realtime Tick", None))}


def _present_registers(spec: ModelSpec) -> tuple[tuple[str, int, int], ...]:
    """(name, first byte, end) of every present-state register of the model (of the torque ones,
    the first the model has: a model without current sensing reports Present Load)."""
    regs = []
    for entry in _PRESENT[spec.protocol]:
        choices: tuple[str | None, ...] = entry if isinstance(entry, tuple) else (entry,)
        name = next(choice for choice in choices if choice is None or spec.has(choice))  # None: it may have none
        if name is not None:
            regs.append(spec.register(name))
    return tuple((reg.name, reg.address, reg.end) for reg in regs)


def _byte_address(spec: ModelSpec, name: str) -> int:
    """Address of a one-byte unsigned register, which the device reads straight from its image."""
    reg = spec.register(name)
    if reg.size != 1 or reg.signed:
        raise ValueError(f"{spec.name}: the emulated device needs {name} as one unsigned byte")
    return reg.address


def _p1_signed(value: int) -> int:
    """Protocol 1.0 speed/load encoding: magnitude in bits 0-9, bit 10 set for CW (negative)."""
    magnitude = min(abs(value), 1023)
    return magnitude | (0x400 if value < 0 else 0)


