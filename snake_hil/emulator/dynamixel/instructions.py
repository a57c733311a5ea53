"""An emulated Dynamixel's instruction semantics: PING, READ, WRITE, REG_WRITE/ACTION, FACTORY_RESET,
REBOOT, CLEAR (the chain coordinates broadcast and sync/bulk reads)."""

from __future__ import annotations

from snake_hil.emulator.dynamixel.codes import (
    ACCESS_ERROR,
    DATA_LENGTH,
    DATA_RANGE,
    INSTRUCTION_ERROR,
    RESULT_FAIL,
    WriteError,
)
from snake_hil.emulator.dynamixel.state import DeviceState
from snake_hil.wire.dynamixel.protocol import Instruction

CLEAR_MULTI_TURN = bytes([0x01, 0x44, 0x58, 0x4C, 0x22])


class InstructionHandling(DeviceState):
    """One instruction addressed to this servo -> its status (a part of :class:`DynamixelDevice`)."""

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

    def take_pending_status(self) -> bytes | None:
        """A status composed before the instruction changed the ID (factory reset)."""
        status, self._pending_status = self._pending_status, None
        return status
