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
backend, which simulates the modes; on 2.0, also Position P / I / D Gain (80-84 on the MX-64(2.0):
their register defaults at boot, every write after) to a backend whose position loop takes them
(1.0's P / I / D Gain are stored only: their scaling onto that loop is not published). Not
modelled: Following Error, heating, Drive Mode's reverse direction and time-based profile, Homing
Offset.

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

from collections.abc import Callable
from dataclasses import dataclass, field

from snake_hil.emulator.dynamixel.codes import (  # noqa: F401 (the status codes, named here as before)
    ACCESS_ERROR,
    ALERT,
    CRC_ERROR,
    DATA_LENGTH,
    DATA_LIMIT,
    DATA_RANGE,
    HW_ENCODER,
    HW_OVERHEAT,
    HW_OVERLOAD,
    HW_SHOCK,
    HW_VOLTAGE,
    INSTRUCTION_ERROR,
    P1_ANGLE_LIMIT,
    P1_CHECKSUM,
    P1_INSTRUCTION,
    P1_OVERLOAD,
    P1_RANGE,
    READS,
    RESULT_FAIL,
    WriteError,
)
from snake_hil.emulator.dynamixel.instructions import InstructionHandling
from snake_hil.emulator.dynamixel.motor import MotorBinding
from snake_hil.emulator.dynamixel.protection import ServoProtection
from snake_hil.emulator.dynamixel.registers import RegisterImage
from snake_hil.emulator.dynamixel.state import DeviceConfig, ServoBackend
from snake_hil.wire.dynamixel.control_table import Memory, ModelSpec, Register, baud_of
from snake_hil.wire.dynamixel.protocol import Instruction, encode_status1, encode_status2


@dataclass
class DynamixelDevice(InstructionHandling, ServoProtection, MotorBinding, RegisterImage):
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
        self._apply_position_gains()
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
        return level >= 2 or (level == 1 and instruction in READS)

    def _error(self, code: int) -> int:
        """An error number of 2.0 expressed for this protocol (1.0: a Data Limit is the Angle Limit bit)."""
        if self.protocol == 2:
            return code
        return {INSTRUCTION_ERROR: P1_INSTRUCTION, DATA_LIMIT: P1_ANGLE_LIMIT}.get(code, P1_RANGE)

    # --- instructions ---------------------------------------------------------------------------


#: the registers :meth:`DynamixelDevice.refresh` fills from the backend, per protocol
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
