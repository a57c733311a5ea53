"""CANopen frames described for people: every service of the predefined connection set decoded by
the EDS and the configured PDO mapping, bad frames named, never an exception."""

from __future__ import annotations

import struct

import pytest

from snake_hil.wire.canopen.describe import CanFrame, FrameLayout, describe_frame, pack_frame, unpack_frame
from snake_hil.wire.canopen.dictionary import load_eds

OD = load_eds(1)
LAYOUT = FrameLayout.of([(0x183, "TPDO1", 3, [(0x6041, 0), (0x6064, 0)]),
                         (0x203, "RPDO1", 3, [(0x6040, 0), (0x60FF, 0)])])


def _describe(cob_id: int, data: bytes, **flags: bool) -> tuple[str, int | None, dict]:
    return describe_frame(CanFrame(cob_id, data, **flags), OD, LAYOUT)


def test_a_packed_frame_unpacks_to_the_same_frame() -> None:
    for frame in (CanFrame(0x183, b"\x27\x02\x10\x00\x00\x00"), CanFrame(0x1ABCDEF, b"", extended=True, dlc=0),
                  CanFrame(0x703, b"", remote=True, dlc=1), CanFrame(0, b"", error=True, dlc=0)):
        packed = pack_frame(frame.arbitration_id, frame.data, frame.extended, frame.remote, frame.error, frame.dlc)
        got = unpack_frame(packed)
        assert (got.arbitration_id, got.data, got.extended, got.remote, got.error) == (
            frame.arbitration_id, frame.data, frame.extended, frame.remote, frame.error)
    assert unpack_frame(pack_frame(0x80, b"")).dlc == 0
    with pytest.raises(ValueError, match="at least 5 bytes"):
        unpack_frame(b"\x00\x01")


def test_nmt_sync_emcy_and_heartbeats() -> None:
    assert _describe(0x000, b"\x02\x00") == ("NMT", 0, {"command": "stop", "target": "all"})
    assert _describe(0x000, b"\x01\x05") == ("NMT", 5, {"command": "start", "target": 5})
    assert _describe(0x000, b"\x01")[2] == {"malformed": "1 bytes"}
    assert _describe(0x080, b"") == ("SYNC", None, {})
    assert _describe(0x080, b"\x07") == ("SYNC", None, {"counter": 7})
    kind, node, fields = _describe(0x083, bytes.fromhex("3081 11 00 00 00 00 00"))
    assert (kind, node, fields["error_code"]) == ("EMCY", 3, "0x8130")
    assert fields["meaning"] == "life guard or heartbeat error"
    assert fields["error_register"] == 0x11
    assert _describe(0x083, bytes.fromhex("1023 01"))[2]["meaning"] == "current"  # its class
    assert _describe(0x083, bytes.fromhex("0000 00 00 00 00 00 00"))[2]["meaning"] == "error reset or no error"
    assert _describe(0x703, b"\x05") == ("heartbeat", 3, {"state": "operational"})
    assert _describe(0x703, b"\x7f") == ("heartbeat", 3, {"state": "pre-operational"})
    assert _describe(0x703, b"\x00") == ("boot-up", 3, {"state": "boot-up"})
    assert _describe(0x703, b"", remote=True) == ("node guarding", 3, {})


def test_sdo_services_by_the_dictionary() -> None:
    # a controlword write of 0x000F (expedited, 2 bytes) and its confirmation
    kind, node, fields = _describe(0x603, bytes.fromhex("2b 40 60 00 0f 00 00 00"))
    assert (kind, node) == ("SDO request", 3)
    assert fields == {"service": "initiate download", "object": "0x6040.0 Controlword", "value": 15}
    assert _describe(0x583, bytes.fromhex("60 40 60 00 00 00 00 00"))[2] == {
        "service": "initiate download", "object": "0x6040.0 Controlword"}
    # an upload of the position (INTEGER32, signed) and its answer
    assert _describe(0x603, bytes.fromhex("40 64 60 00 00 00 00 00"))[2]["service"] == "initiate upload"
    answer = _describe(0x583, b"\x43\x64\x60\x00" + struct.pack("<i", -862))[2]
    assert answer["value"] == -862
    assert answer["object"] == "0x6064.0 Position actual value"
    # an abort, by its code's name
    abort = _describe(0x583, bytes.fromhex("80 00 20 00") + struct.pack("<I", 0x0602_0000))[2]
    assert abort == {"service": "abort", "object": "0x2000.0", "abort_code": "0x06020000", "reason": "no object"}
    # a segmented upload's initiate answer (its size) and a segment (its toggle bit)
    assert _describe(0x583, bytes.fromhex("41 08 10 00 0c 00 00 00"))[2]["size"] == 12
    assert _describe(0x583, bytes.fromhex("10 61 62 63 64 65 66 67"))[2] == {"service": "upload segment", "toggle": 1}
    assert _describe(0x603, b"\x40\x00")[2] == {"malformed": "2 bytes"}


def test_pdos_by_the_configured_mapping_and_unmapped_ones_by_their_cob_id() -> None:
    kind, node, fields = _describe(0x183, struct.pack("<Hi", 0x0237, 4096))
    assert (kind, node) == ("TPDO1", 3)
    assert fields == {"Statusword": 0x0237, "state": "operation enabled", "Position actual value": 4096}
    assert _describe(0x203, struct.pack("<Hi", 0x0002, -5))[2] == {
        "Controlword": 2, "command": "quick stop", "Target velocity": -5}
    assert _describe(0x183, b"\x27")[2] == {"malformed": "1 bytes do not hold the mapping"}
    assert "malformed" in _describe(0x183, struct.pack("<Hih", 0x27, 0, 0))[2]  # two bytes too many
    assert _describe(0x284, b"\x01\x02") == ("TPDO2", 4, {})  # not mapped by this controller
    assert _describe(0x7E5, b"\x00" * 8) == ("other", None, {})  # LSS
    assert _describe(0x123, b"", extended=True) == ("extended frame", None, {})
    assert _describe(0x000, b"", error=True) == ("error frame", None, {})
    # without a dictionary, objects are named by their index and values read as integers
    assert describe_frame(CanFrame(0x603, bytes.fromhex("2b 40 60 00 0f 00 00 00")))[2]["object"] == "0x6040.0"
