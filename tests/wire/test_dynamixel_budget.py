"""The per-tick wire budget of a Dynamixel chain against the emulated chain's own timing: the same
packets take the same time, reply by reply, at any baud and Return Delay Time."""

from __future__ import annotations

import pytest

from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import ChainEmulator, TimingModel
from snake_hil.wire.dynamixel.budget import tick_budget
from snake_hil.wire.dynamixel.protocol import (
    BROADCAST_ID,
    Instruction,
    encode_instruction1,
    encode_instruction2,
)
from snake_hil.wire.wiring import default_wiring


def _chain(n: int, protocol: int, baud: int, return_delay_units: int) -> ChainEmulator:
    wiring = default_wiring(n, protocol, baud)
    chain = ChainEmulator(EmulatedBus(wiring).devices, protocol, TimingModel(), port_baud=baud)
    if protocol == 2:  # Return Delay Time is register 9 (2.0 firmware), 5 (1.0)
        chain.receive(encode_instruction2(BROADCAST_ID, Instruction.WRITE, bytes([9, 0, return_delay_units])), 0.0)
    else:
        chain.receive(encode_instruction1(BROADCAST_ID, Instruction.WRITE, bytes([5, return_delay_units])), 0.0)
    return chain


@pytest.mark.parametrize(("n", "baud", "return_delay_units"), [(6, 1_000_000, 0), (16, 4_000_000, 0),
                                                                (12, 1_000_000, 250), (16, 2_000_000, 3)])
def test_a_sync_read_takes_on_the_emulated_chain_what_the_budget_says(n: int, baud: int,
                                                                       return_delay_units: int) -> None:
    chain = _chain(n, 2, baud, return_delay_units)
    ids = list(range(1, 2 * n - 1))
    budget = tick_budget(ids, 2, baud, 50.0, return_delay_units)
    read, write = budget.exchanges
    request = encode_instruction2(BROADCAST_ID, Instruction.SYNC_READ, bytes([132, 0, 4, 0]) + bytes(ids))
    assert len(request) == read.request_bytes
    replies = chain.receive(request, 10.0)
    assert [r.ids for r in replies] == [(i,) for i in ids]
    assert sum(len(r.data) for r in replies) == read.reply_bytes
    assert replies[-1].time - 10.0 == pytest.approx(read.total_s, rel=1e-12)
    assert write.replies == 0
    assert budget.total_s == pytest.approx(read.total_s + write.wire_s)
    assert budget.share == pytest.approx(budget.total_s * 50.0)


def test_protocol_1_reads_each_servo_and_sums_their_exchanges() -> None:
    chain = _chain(6, 1, 1_000_000, 0)
    budget = tick_budget(list(range(1, 11)), 1, 1_000_000, 50.0)
    read = budget.exchanges[0]
    end = 0.0
    for servo in range(1, 11):
        start = end + 1.0
        replies = chain.receive(encode_instruction1(servo, Instruction.READ, bytes([36, 2])), start)
        assert len(replies) == 1
        end = replies[0].time
        assert end - start == pytest.approx(read.total_s / 10, rel=1e-12)
    assert read.replies == 10


def test_the_sixteen_link_chain_fits_its_tick_only_with_a_short_return_delay() -> None:
    ids = list(range(1, 32))
    assert tick_budget(ids, 2, 1_000_000, 50.0, 250).share > 1.0  # the factory Return Delay Time: 500 us each
    fast = tick_budget(ids, 2, 4_000_000, 50.0, 0)
    assert fast.share < 0.2
    lines = fast.lines()
    assert "31 servos" in lines[0]
    assert lines[-1].endswith("% of the period")
    with pytest.raises(ValueError, match="no servos"):
        tick_budget([], 2, 1_000_000, 50.0)
