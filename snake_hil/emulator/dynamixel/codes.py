"""The status error numbers and bits an emulated Dynamixel answers with, per protocol (e-Manual)."""

from __future__ import annotations

from snake_hil.wire.dynamixel.protocol import Instruction

# Protocol 2.0 status error numbers
RESULT_FAIL, INSTRUCTION_ERROR, CRC_ERROR, DATA_RANGE, DATA_LENGTH, DATA_LIMIT, ACCESS_ERROR = 1, 2, 3, 4, 5, 6, 7
ALERT = 0x80
# Protocol 1.0 status error bits
P1_ANGLE_LIMIT, P1_RANGE, P1_CHECKSUM, P1_OVERLOAD, P1_INSTRUCTION = 0x02, 0x08, 0x10, 0x20, 0x40
# Hardware Error Status bits (2.0)
HW_VOLTAGE, HW_OVERHEAT, HW_ENCODER, HW_SHOCK, HW_OVERLOAD = 0x01, 0x04, 0x08, 0x10, 0x20
#: the instructions a Status Return Level of 1 answers
READS = frozenset((Instruction.READ, Instruction.SYNC_READ, Instruction.BULK_READ))


class WriteError(Exception):
    """A write refused with a 2.0 error number (:meth:`DynamixelDevice._error` gives 1.0's bit)."""

    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code
