"""Start-up exchanges tried again: a servo that misses its first PING or the first read still starts."""

from __future__ import annotations

import pytest

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.emulator.dynamixel.ports import in_process_url
from snake_hil.robot.chain import ChainError
from snake_hil.robot.dynamixel import DynamixelChain
from snake_hil.robot.startup import StartupRetry, TransientMissError
from snake_hil.wire.wiring import default_wiring


class DropFirst:
    """A reply filter: drops the first ``count`` status packets of each of ``ids`` once armed."""

    def __init__(self, ids: set[int], count: int = 1) -> None:
        self.left = dict.fromkeys(ids, count)
        self.armed = True
        self.dropped = 0

    def __call__(self, servo_id: int, status: bytes) -> bytes | None:
        if self.armed and self.left.get(servo_id, 0) > 0:
            self.left[servo_id] -= 1
            self.dropped += 1
            return None
        return status


def client_on(bus: EmulatedBus, clock: VirtualClock) -> DynamixelChain:
    chain = DynamixelChain(bus.wiring, in_process_url(bus.chain, clock, bus.wiring.baud), 6)
    # the retries' pauses on the port's virtual clock: no wall-clock wait in the test
    chain.startup = StartupRetry(clock=clock, sleep=clock.advance)
    chain.open()
    return chain


def test_servos_that_miss_their_first_ping_are_tried_again_and_counted() -> None:
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    clock = VirtualClock()
    dropper = DropFirst(set(range(1, 11)))
    bus.set_reply_filter(dropper)
    chain = client_on(bus, clock)
    assert chain.check() == {i: 311 for i in range(1, 11)}  # before: "servo ID 1 (yaw1) does not answer"
    assert dropper.dropped == 10
    assert chain.startup.retries == {"ping": 10}
    chain.close()


def test_a_missed_first_read_and_start_up_writes_are_tried_again() -> None:
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    clock = VirtualClock()
    chain = client_on(bus, clock)
    chain.check()
    dropper = DropFirst({4}, count=2)
    bus.set_reply_filter(dropper)
    reading = chain.first_reading()  # the sync read misses ID 4 twice, the third try has it
    assert reading.ok
    assert chain.startup.retries == {"read": 2}
    assert chain.read_failures == 0  # start-up misses are not the run's read failures
    dropper.left = {7: 1}
    chain.start()  # its first write to ID 7 has no status: written again
    assert chain.startup.retries["write"] == 1
    assert bus.read_register(7, "Torque Enable") == 1
    chain.stop()
    chain.close()


def test_a_servo_that_never_answers_still_fails_with_the_tries_said() -> None:
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    clock = VirtualClock()
    bus.set_silent(3)
    chain = client_on(bus, clock)
    with pytest.raises(ChainError, match=r"servo ID 3 \(yaw3\) does not answer \(.*; 3 tries within 1 s\)"):
        chain.check()
    assert chain.startup.retries == {"ping": 2}
    assert clock.now() >= 1.0  # the three tries spread over the second
    chain.close()


def test_a_read_that_never_comes_is_a_start_up_chain_error() -> None:
    bus = EmulatedBus(default_wiring(6), timing=TimingModel(enabled=False))
    clock = VirtualClock()
    chain = client_on(bus, clock)
    chain.check()
    bus.set_silent(5)
    with pytest.raises(ChainError, match=r"cannot read the joint positions during start-up \(.*3 tries"):
        chain.first_reading()
    chain.close()


def test_startup_retry_spreads_its_tries_and_stops_at_other_errors() -> None:
    clock = VirtualClock()
    retry = StartupRetry(attempts=3, within=1.0, clock=clock, sleep=clock.advance)
    tries: list[float] = []

    def miss() -> int:
        tries.append(clock.now())
        raise TransientMissError("no answer")

    with pytest.raises(TransientMissError, match="no answer"):
        retry.run("ping", "PING", miss)
    assert tries == pytest.approx([0.0, 0.5, 1.0])
    assert retry.total == 2

    def broken() -> int:
        raise ValueError("refused")

    with pytest.raises(ValueError, match="refused"):
        retry.run("write", "write", broken)
    assert retry.retries == {"ping": 2}  # an error that is not a miss is never tried again
    with pytest.raises(ValueError, match="attempts >= 1"):
        StartupRetry(attempts=0)


def test_a_plant_whose_first_answer_comes_late_still_starts_on_a_pty() -> None:
    """Through the SDK on a real pty: the first status of the chain leaves 0.3 s late (a plant the
    machine had not scheduled yet); the PING is tried again and the check passes."""
    bus = EmulatedBus(default_wiring(6))
    late = [0.3]
    bus.chain.reply_delay = lambda _servo_id: late.pop() if late else 0.0
    with bus:
        chain = DynamixelChain(bus.wiring, bus.port, 6)
        chain.open()
        try:
            assert chain.check() == {i: 311 for i in range(1, 11)}  # before: "servo ID 1 (yaw1) does not answer"
            assert chain.startup.retries.get("ping", 0) >= 1
            assert chain.first_reading().ok
        finally:
            chain.close()
