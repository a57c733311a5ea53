"""Fuzzing: at least 100 000 random and mutated packets never break the decoder or a chain of mixed models."""

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.wire.dynamixel.protocol import Decoder, Instruction, Packet, encode_instruction1, encode_instruction2
from snake_hil.wire.wiring import load_wiring
from tests.paths import ROOT

PACKETS_PER_EXAMPLE = 250
EXAMPLES = 400  # 100 000 packets per protocol


def mutated_packets(rng: random.Random, protocol: int, count: int) -> bytes:
    encode = encode_instruction2 if protocol == 2 else encode_instruction1
    instructions = [int(i) for i in Instruction] + [rng.randrange(256) for _ in range(4)]
    out = bytearray()
    for _ in range(count):
        kind = rng.random()
        if kind < 0.15:
            out += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40)))
            continue
        params = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 24)))
        servo = rng.choice([1, 2, 3, 0xFE, rng.randrange(1, 13), rng.randrange(256)])  # the mixed chain: IDs 1..12
        instruction = rng.choice(instructions)
        if protocol == 2 and kind > 0.9:  # clean reads and writes around the (mapped) indirect area
            instruction = rng.choice([Instruction.READ, Instruction.WRITE, Instruction.REG_WRITE])
            address = rng.randrange(160, 240)
            params = bytes([address & 0xFF, address >> 8]) + params[: rng.randrange(1, 9)]
        packet = bytearray(encode(servo, instruction, params))
        if kind < 0.45:
            packet[rng.randrange(len(packet))] ^= 1 << rng.randrange(8)  # bit flip
        elif kind < 0.6:
            del packet[rng.randrange(len(packet)):]  # truncated
        elif kind < 0.7 and protocol == 2:
            packet[5:7] = bytes([0xFF, 0xFF])  # huge length
        elif kind < 0.8:
            packet.insert(rng.randrange(len(packet)), rng.randrange(256))
        out += packet
    return bytes(out)


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), protocol=st.sampled_from([1, 2]))
def chain_survives(seed: int, protocol: int) -> None:
    """One example: a stream of random and mutated packets, then a clean PING of every servo."""
    bus = _buses[protocol]
    stream = mutated_packets(random.Random(seed), protocol, PACKETS_PER_EXAMPLE)
    rng = random.Random(seed ^ 0xA5)
    position = 0
    while position < len(stream):  # in pieces of random size, as a serial port delivers them
        step = rng.randrange(1, 64)
        bus.chain.receive(stream[position : position + step], 0.0)
        position += step
    _fed[protocol] += PACKETS_PER_EXAMPLE
    assert bus.chain.internal_errors == 0, "a request raised inside the chain (see the log)"
    # afterwards every servo still answers a clean ping at its current ID and baud (the random but
    # valid WRITEs in the stream may have changed both, as they would on a real servo)
    encode = encode_instruction2 if protocol == 2 else encode_instruction1
    bus.chain.decoder.reset()
    for device in bus.devices:
        bus.chain.port_baud = device.baud
        replies = bus.chain.receive(encode(device.id, Instruction.PING), 0.0)
        assert any(device.id in r.ids for r in replies), f"servo {device.id} no longer answers"


#: a chain of every model of each protocol (bus/mixed_models*.toml): MX, X and AX control tables, with indirect data
_buses = {p: EmulatedBus(load_wiring(ROOT / "bus" / name), timing=TimingModel(enabled=False))
          for p, name in ((1, "mixed_models_p1.toml"), (2, "mixed_models.toml"))}
for _device in _buses[2].devices:  # Indirect Data 1..4 -> Goal Position, 5 -> LED, 6..9 -> Present Position
    for _k, _target in enumerate((116, 117, 118, 119, 65, 132, 133, 134, 135)):
        assert _device.write(_device.spec.address(f"Indirect Address {_k + 1}"), _target.to_bytes(2, "little")) == 0
_fed = {1: 0, 2: 0}


@pytest.mark.slow
def test_chain_survives_random_and_mutated_packets() -> None:
    """The property above, on at least 100 000 packets in total."""
    fed_before = _fed[1] + _fed[2]
    chain_survives()
    assert _fed[1] + _fed[2] - fed_before >= 100_000


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=600))
def test_decoder_never_raises_on_bytes(data: bytes) -> None:
    for protocol in (1, 2):
        decoder = Decoder(protocol)
        items = decoder.feed(data)
        assert all(isinstance(i, Packet) or i.reason for i in items)
        assert decoder.pending() <= len(data)
