"""The recording's packet texts (read in place, decoded once per distinct packet) say what the
streaming decoder and :func:`describe` say, for any bytes a port may carry."""

from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snake_hil.recording.packets import PacketStream, whole_packets
from snake_hil.wire.dynamixel.control_table import MODELS
from snake_hil.wire.dynamixel.protocol import (
    Instruction,
    encode_instruction1,
    encode_instruction2,
    encode_status1,
    encode_status2,
)

_ids = st.integers(0, 253)
_addresses = st.sampled_from([64, 65, 104, 116, 117, 132, 700])  # register starts, inside ones, off the table


@st.composite
def _bulk_write(draw: st.DrawFn) -> bytes:
    servos = draw(st.lists(st.tuples(_ids, _addresses | st.integers(0, 700), st.sampled_from([1, 2, 4, 4, 4, 3])),
                           max_size=16))
    params = b"".join(bytes([servo]) + address.to_bytes(2, "little") + length.to_bytes(2, "little")
                      + draw(st.binary(min_size=length, max_size=length)) for servo, address, length in servos)
    return encode_instruction2(0xFE, Instruction.BULK_WRITE, params)


_status2 = st.builds(encode_status2, _ids, st.integers(0, 255), st.binary(max_size=12))
_instruction2 = st.builds(encode_instruction2, st.just(0xFE) | _ids, st.sampled_from(list(Instruction)),
                          st.binary(max_size=20))


@st.composite
def _chunk(draw: st.DrawFn, packets: st.SearchStrategy[bytes]) -> bytes:
    """Packets end to end, now and then one damaged or cut, or garbage between them."""
    out = bytearray()
    for packet in draw(st.lists(packets, min_size=1, max_size=6)):
        damage = draw(st.sampled_from(["none"] * 6 + ["flip", "cut", "garbage"]))
        packet = bytearray(packet)
        if damage == "flip":
            packet[draw(st.integers(0, len(packet) - 1))] ^= draw(st.integers(1, 255))
        elif damage == "cut":
            del packet[draw(st.integers(1, len(packet) - 1)):]
        elif damage == "garbage":
            packet[:0] = draw(st.binary(min_size=1, max_size=4))
        out += packet
    return bytes(out)


#: every ID an MX-64(2.0): the register names of any address a packet may name
_NAMED = {servo: MODELS[311] for servo in range(254)}


def _texts_and_dicts(protocol: int, direction: str, chunks: list[bytes],
                     models: dict | None = None) -> tuple[list[str], list[str]]:
    """The recording's texts, and the decoder's records written by json (the same text, key for
    key: a viewer shows them as they are)."""
    fast, slow = PacketStream(protocol, models), PacketStream(protocol, models)
    texts, dicts = [], []
    for chunk in chunks * 2:  # twice: the second time from the memory of texts
        texts += fast.json_objects(direction, chunk)
        dicts += [json.dumps({key: value for key, value in record.items() if key != "t"}, separators=(",", ":"))
                  for record in slow.feed_dicts(0.0, direction, chunk)]
    return texts, dicts


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(st.lists(_chunk(_status2 | _bulk_write() | _instruction2), min_size=1, max_size=4),
       st.sampled_from(["tx", "rx"]), st.booleans())
def test_protocol_2_texts_are_the_decoders_records(chunks: list[bytes], direction: str, named: bool) -> None:
    texts, dicts = _texts_and_dicts(2, direction, chunks, _NAMED if named else None)
    assert texts == dicts


@settings(max_examples=80, deadline=None)
@given(st.lists(_chunk(st.builds(encode_status1, _ids, st.integers(0, 255), st.binary(max_size=8))
                       | st.builds(encode_instruction1, _ids, st.sampled_from([1, 2, 3, 0x83]), st.binary(max_size=8))),
                min_size=1, max_size=4),
       st.sampled_from(["tx", "rx"]))
def test_protocol_1_texts_are_the_decoders_records(chunks: list[bytes], direction: str) -> None:
    texts, dicts = _texts_and_dicts(1, direction, chunks)
    assert texts == dicts


def test_whole_packets_cuts_only_whole_good_frames() -> None:
    status = encode_status2(3, 0, bytes([1, 2, 3, 4]))
    write = encode_instruction2(3, Instruction.WRITE, bytes([116, 0, 1, 0, 0, 0]))
    assert whole_packets(2, status + write) == [status, write]
    assert whole_packets(2, status + write[:-1]) is None  # cut
    assert whole_packets(2, b"\x00" + status) is None  # garbage first
    assert whole_packets(2, status[:5] + b"\x02\x00" + status[7:]) is None  # LEN 2: too short to be a packet
    one = encode_status1(4, 0, bytes([7]))
    assert whole_packets(1, one + one) == [one, one]
    assert whole_packets(1, b"\xff" + one) is None  # three FF: the header starts one later


def test_a_bulk_write_that_only_looks_uniform_is_decoded_entry_by_entry() -> None:
    # three 1-byte entries are 18 bytes, as long as two 4-byte ones
    params = b"".join(bytes([servo]) + (64).to_bytes(2, "little") + (1).to_bytes(2, "little") + b"\x01"
                      for servo in (1, 2, 3))
    texts, dicts = _texts_and_dicts(2, "tx", [encode_instruction2(0xFE, Instruction.BULK_WRITE, params)])
    assert texts == dicts
    assert json.loads(texts[0])["servos"] == {str(servo): {"address": 64, "value": 1} for servo in (1, 2, 3)}


def _entry(servo: int, value: int) -> bytes:
    return bytes([servo]) + (116).to_bytes(2, "little") + (4).to_bytes(2, "little") + value.to_bytes(4, "little")


def test_awkward_packets_are_written_as_the_decoder_reads_them() -> None:
    stuffed_value = 0xFDFFFF00  # little-endian 00 FF FF FD: the encoder stuffs an FD after it
    packets = {
        "tx": [
            encode_instruction2(0xFE, Instruction.BULK_WRITE, _entry(1, 10) + _entry(1, 20)),  # ID 1 twice
            encode_instruction2(0xFE, Instruction.BULK_WRITE, _entry(1, stuffed_value) + _entry(2, 5)),
            encode_instruction2(3, Instruction.WRITE, bytes([116, 0]) + stuffed_value.to_bytes(4, "little")),
        ],
        "rx": [
            encode_status2(4, 0, stuffed_value.to_bytes(4, "little")),
            encode_status2(4, 0, b""),
            bytes.fromhex("ff ff fd 00 04 03 00 55") + bytes(2),  # a status without its error byte: BAD
        ],
    }
    assert b"\xff\xff\xfd\xfd" in packets["tx"][1]  # stuffed indeed
    for direction, chunk in packets.items():
        for one in chunk:
            texts, dicts = _texts_and_dicts(2, direction, [one])
            assert texts == dicts, one.hex(" ")
        for cut in range(1, len(chunk[0])):  # a packet split across two reads at every byte
            texts, dicts = _texts_and_dicts(2, direction, [chunk[0][:cut], chunk[0][cut:] + chunk[1]])
            assert texts == dicts
    duplicate = json.loads(_texts_and_dicts(2, "tx", [packets["tx"][0]])[0][0])
    assert duplicate["servos"] == {"1": {"address": 116, "value": 20}}
    too_long = bytearray(encode_status2(4, 0, bytes(4)))
    too_long[5:7] = (1025).to_bytes(2, "little")  # LEN over the decoder's limit: garbage, skipped
    assert _texts_and_dicts(2, "rx", [bytes(too_long)]) == ([], [])
    p1 = encode_status1(0xFD, 0, bytes([1]))  # Protocol 1.0 has no stuffing: ID 0xFD is an ID
    texts, dicts = _texts_and_dicts(1, "rx", [b"\xff" + p1, p1])  # three FF first: a header one later
    assert texts == dicts
    assert len(texts) == 4


def test_instructions_name_their_registers_by_each_servos_model() -> None:
    models = {1: MODELS[311], 2: MODELS[311]}
    stream = PacketStream(2, models)
    goals = encode_instruction2(0xFE, Instruction.BULK_WRITE, _entry(1, 100) + _entry(2, 200) + _entry(9, 1))
    read = encode_instruction2(0xFE, Instruction.SYNC_READ, bytes([132, 0, 4, 0, 1, 2]))
    write = encode_instruction2(2, Instruction.WRITE, bytes([65, 0, 1]))  # LED
    inside = encode_instruction2(2, Instruction.READ, bytes([117, 0, 2, 0]))  # Goal Position's second byte
    texts = [json.loads(text) for text in stream.json_objects("tx", goals + read + write + inside)]
    assert texts[0]["servos"] == {"1": {"address": 116, "register": "Goal Position", "value": 100},
                                  "2": {"address": 116, "register": "Goal Position", "value": 200},
                                  "9": {"address": 116, "value": 1}}  # ID 9: no model known
    assert (texts[1]["address"], texts[1]["register"]) == (132, "Present Position")
    assert (texts[2]["address"], texts[2]["register"], texts[2]["value"]) == (65, "LED", 1)
    assert "register" not in texts[3]
