"""CANopen (CiA 301) vocabulary shared by the emulated drives and the tests: COB-IDs of the
predefined connection set, NMT commands and states, heartbeat state bytes, SDO command specifiers
and abort codes, and PDO mapping entries. Data only, no transport."""

from __future__ import annotations

from enum import IntEnum

__all__ = ["HEARTBEAT_STATE", "Abort", "NmtCommand", "NmtState", "cob_ids", "mapping_entry", "parse_mapping"]

NMT_COB_ID, SYNC_COB_ID = 0x000, 0x080
EMCY_BASE, TPDO_BASE, RPDO_BASE, SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE = 0x080, 0x180, 0x200, 0x580, 0x600, 0x700
#: COB-ID bit 31: the PDO (or EMCY) does not exist / is disabled
COB_INVALID = 0x8000_0000


class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """Heartbeat state bytes (CiA 301 7.2.8.3.2.1)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


HEARTBEAT_STATE = {state: int(state) for state in NmtState}


class Abort(IntEnum):
    """SDO abort codes (CiA 301 7.2.4.3.17) the emulated drive sends."""

    TOGGLE_BIT = 0x0503_0000
    TIMEOUT = 0x0504_0000
    COMMAND_SPECIFIER = 0x0504_0001
    UNSUPPORTED_ACCESS = 0x0601_0000
    WRITE_ONLY = 0x0601_0001
    READ_ONLY = 0x0601_0002
    NO_OBJECT = 0x0602_0000
    NOT_MAPPABLE = 0x0604_0041
    PDO_TOO_LONG = 0x0604_0042
    LENGTH = 0x0607_0010
    NO_SUBINDEX = 0x0609_0011
    VALUE_RANGE = 0x0609_0030
    VALUE_TOO_HIGH = 0x0609_0031
    VALUE_TOO_LOW = 0x0609_0032
    GENERAL = 0x0800_0000
    DEVICE_STATE = 0x0800_0022


def cob_ids(node_id: int) -> dict[str, int]:
    """The predefined connection set of a node."""
    return {"emcy": EMCY_BASE + node_id, "sdo_tx": SDO_TX_BASE + node_id, "sdo_rx": SDO_RX_BASE + node_id,
            "heartbeat": HEARTBEAT_BASE + node_id,
            **{f"tpdo{k + 1}": TPDO_BASE + 0x100 * k + node_id for k in range(4)},
            **{f"rpdo{k + 1}": RPDO_BASE + 0x100 * k + node_id for k in range(4)}}


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping parameter value: index (16 bits), subindex (8), length in bits (8)."""
    return (index << 16) | (subindex << 8) | bits


def parse_mapping(value: int) -> tuple[int, int, int]:
    """(index, subindex, bits) of a PDO mapping parameter value."""
    return (value >> 16) & 0xFFFF, (value >> 8) & 0xFF, value & 0xFF
