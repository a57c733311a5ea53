"""What every part of an emulated Dynamixel shares (:class:`~snake_hil.emulator.dynamixel.device.DynamixelDevice`
is its register image, its motor binding, its protections and its instruction handling, one module
each): the model, the backend, the settings, the register image and the members one part calls
on another (declared here, each defined in its own part)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from snake_hil.emulator.backend import JointBackend
from snake_hil.model.actuator import ActuatorMode
from snake_hil.wire.dynamixel.control_table import Memory, ModelSpec, Register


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


@runtime_checkable
class PositionGainBackend(Protocol):
    """A backend whose position loop takes the Position P / I / D Gain registers (the plant's servo;
    an :class:`~snake_hil.emulator.backend.IdealServo` has no loop to tune)."""

    def set_position_gains(self, p: int, i: int, d: int) -> None: ...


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


class DeviceState:
    """The state of one emulated servo, as its parts see it (set up by ``DynamixelDevice.__post_init__``)."""

    spec: ModelSpec
    backend: ServoBackend
    config: DeviceConfig
    memory: Memory
    #: the Bus Watchdog stopped the servo (goals refused until it is written)
    watchdog_expired: bool
    #: the bus clock at the last instruction addressed to this servo [s]
    last_contact: float
    _p2: bool
    _position_unit: float
    _velocity_unit: float
    _position_max: int
    _turn_offset: int
    _current_sensing: bool
    _full_duty: int
    _input_voltage: float
    _temperature: float
    _mode_at: int
    _torque_at: int
    _watchdog_at: int
    _watchdog_unit: float
    _present: tuple[tuple[str, int, int], ...]
    _fillers: dict[str, Callable[[], None]]
    _refresh_plans: dict[tuple[int, int], tuple[Callable[[], None], ...]]
    _goal_position: Register
    _goal_velocity: Register
    _goal_writes: dict[tuple[int, int], Callable[[bytes], int]]
    _write_plans: dict[tuple[int, int], tuple[tuple[Register, int, int], ...] | int]
    _indirect_spans: dict[tuple[int, int], bool]
    _registered: tuple[int, bytes] | None
    #: Protocol 1.0's hardware error bits (2.0 keeps them in Hardware Error Status)
    _p1_hw_error: int = 0
    _pending_status: bytes | None = None

    if TYPE_CHECKING:  # defined in the device and its parts
        @property
        def id(self) -> int: ...
        @property
        def protocol(self) -> int: ...
        @property
        def torque_on(self) -> bool: ...
        def _error(self, code: int) -> int: ...
        def status(self, error: int, params: bytes = b"", servo_id: int | None = None) -> bytes: ...
        def answers(self, instruction: int) -> bool: ...
        def refresh(self, address: int = 0, length: int | None = None) -> None: ...
        def read(self, address: int, length: int) -> tuple[int, bytes]: ...
        def write(self, address: int, data: bytes) -> int: ...
        def _touches_indirect(self, address: int, length: int) -> bool: ...
        def _registers_in(self, address: int, data: bytes) -> list[tuple[Register, int]]: ...
        def _indirect_plan(self, address: int,
                           data: bytes) -> tuple[list[tuple[Register, int]], list[tuple[int, int]]]: ...
        def _apply(self, name: str) -> None: ...
        def _p1_joint_mode(self) -> bool: ...
        def _backend_mode(self) -> ActuatorMode: ...
        def _boot_goals(self) -> None: ...
        def _apply_position_gains(self) -> None: ...
        def _single_turn(self) -> None: ...
        def set_supply(self, voltage: float | None = None, temperature: float | None = None) -> None: ...
        def _clear_watchdog(self) -> None: ...
        def _shut_down(self) -> bool: ...
        def raise_hardware_error(self, bits: int) -> None: ...
