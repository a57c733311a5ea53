"""The recording's packet texts (read in place, decoded once per distinct packet) say what the
streaming decoder and :func:`describe` say, for any bytes a port may carry."""

from __future__ import annotations

import json

from hypothesis import given, settings
from hypothesis import strategies as st

from snake_hil.recording.packets import PacketStream, whole_packets
from snake_hil.wire.dynamixel.protocol import (
    Instruction,
    encode_instruction1,
    encode_instruction2,
    encode_status1,
    encode_status2,
)

_ids = st.integers(0, 253)


@st.composite
def _bulk_write(draw: st.DrawFn) -> bytes:
    servos = draw(st.lists(st.tuples(_ids, st.integers(0, 700), st.sampled_from([1, 2, 4, 4, 4, 3])), max_size=16))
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


def _texts_and_dicts(protocol: int, direction: str, chunks: list[bytes]) -> tuple[list[dict], list[dict]]:
    fast, slow = PacketStream(protocol), PacketStream(protocol)
    texts, dicts = [], []
    for chunk in chunks * 2:  # twice: the second time from the memory of texts
        texts += [json.loads(text) for text in fast.json_objects(direction, chunk)]
        dicts += [{key: value for key, value in record.items() if key != "t"}
                  for record in slow.feed_dicts(0.0, direction, chunk)]
    return texts, dicts


@settings(max_examples=150, deadline=None)
@given(st.lists(_chunk(_status2 | _bulk_write() | _instruction2), min_size=1, max_size=4),
       st.sampled_from(["tx", "rx"]))
def test_protocol_2_texts_are_the_decoders_records(chunks: list[bytes], direction: str) -> None:
    texts, dicts = _texts_and_dicts(2, direction, chunks)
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
    assert texts[0]["servos"] == {str(servo): {"address": 64, "value": 1} for servo in (1, 2, 3)}
