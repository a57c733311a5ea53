"""Bus timing through the pty, and the in-process port whose timeouts run on a virtual clock."""

import time

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncRead, PacketHandler

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import ChainEmulator, TimingModel
from snake_hil.emulator.dynamixel.link import InProcessPort
from snake_hil.wire.wiring import default_wiring

PRESENT_VELOCITY = 128


def predicted_sync_read(servos: int, data_bytes: int, baud: int, rdt_s: float = 500e-6,
                        processing: float = 50e-6) -> float:
    request = 14 + servos
    reply = 11 + data_bytes
    return request * 10 / baud + servos * (processing + rdt_s + reply * 10 / baud)


@pytest.mark.snake_hil_bus(n=8, protocol=2, timing=True)
def test_fourteen_servo_sync_read_takes_at_least_its_wire_time(sdk) -> None:
    """The emulator answers no sooner than 14 replies at 1 Mbps take (a machine under load makes it
    later, never sooner); how close to the model it stays is benchmarks/bus.py's figure."""
    port, h, bus = sdk
    assert len(bus.devices) == 14
    group = GroupSyncRead(port, h, PRESENT_VELOCITY, 8)
    for device in bus.devices:
        group.addParam(device.id)
    durations = []
    for _ in range(45):  # a read a loaded machine delays past the SDK's timeout is tried again
        start = time.perf_counter()
        if group.txRxPacket() == COMM_SUCCESS:
            durations.append(time.perf_counter() - start)
        if len(durations) == 15:
            break
    assert len(durations) >= 5
    expected = predicted_sync_read(14, 8, 1_000_000)
    assert expected == pytest.approx(10.64e-3, rel=1e-3)
    assert min(durations) >= 0.95 * expected
    assert bus.chain.dropped_partial == 0  # whole requests never trip the packet timeout


def test_in_process_port_runs_the_sdk_on_virtual_time() -> None:
    bus = EmulatedBus(default_wiring(8))
    clock = VirtualClock()
    port = InProcessPort(bus.chain, clock)
    assert port.openPort()
    handler = PacketHandler(2.0)
    group = GroupSyncRead(port, handler, PRESENT_VELOCITY, 8)
    for device in bus.devices:
        group.addParam(device.id)
    start = clock.now()
    assert group.txRxPacket() == COMM_SUCCESS
    assert clock.now() - start == pytest.approx(predicted_sync_read(14, 8, 1_000_000), rel=1e-6)
    before = clock.now()
    assert handler.ping(port, 99)[1] == COMM_RX_TIMEOUT
    waited = clock.now() - before
    assert 0.030 < waited < 0.040  # the SDK's own ~34 ms timeout, waited on the virtual clock
    assert handler.write4ByteTxRx(port, 3, 116, 2500) == (COMM_SUCCESS, 0)
    assert bus.read_register(3, "Goal Position") == 2500


def test_chain_drives_the_plant_servo_interface() -> None:
    pytest.importorskip("pybullet")
    import numpy as np

    from snake_hil.sim.urdf import SnakeUrdfParams
    from snake_hil.sim.world import SnakePlant

    with SnakePlant(SnakeUrdfParams(4)) as plant:
        plant.reset(np.zeros(6))
        backends = {name: plant.servos.handle(name) for name in plant.servos.names}
        bus = EmulatedBus(default_wiring(4), backends=backends, timing=TimingModel(enabled=False))
        port = InProcessPort(bus.chain, VirtualClock())
        port.openPort()
        h = PacketHandler(2.0)
        assert h.write1ByteTxRx(port, 1, 11, 1) == (COMM_SUCCESS, 0)  # yaw1: velocity mode
        for servo_id in range(1, 7):
            assert h.write1ByteTxRx(port, servo_id, 64, 1) == (COMM_SUCCESS, 0)
        assert h.write4ByteTxRx(port, 1, 104, 50) == (COMM_SUCCESS, 0)  # 50 x 0.229 rpm
        plant.advance(0.5)
        velocity, result, _ = h.read4ByteTxRx(port, 1, 128)
        assert result == COMM_SUCCESS
        signed = velocity - (1 << 32) if velocity >= 1 << 31 else velocity
        assert signed == pytest.approx(50, abs=2)
        position = h.read4ByteTxRx(port, 1, 132)[0]
        expected_ticks = 2048 + round(plant.joint_angles()[0] / (2 * np.pi / 4096))
        assert position == pytest.approx(expected_ticks, abs=1)
        current = h.read2ByteTxRx(port, 5, 126)[0]  # a pitch servo holding the body up
        assert current != 0


def test_timing_model_off_answers_at_once() -> None:
    chain = ChainEmulator(EmulatedBus(default_wiring(6)).devices, 2, TimingModel(enabled=False))
    from snake_hil.wire.dynamixel.protocol import Instruction, encode_instruction2

    replies = chain.receive(encode_instruction2(2, Instruction.PING), 5.0)
    assert [r.time for r in replies] == [5.0]


# --- the published symlink (``snake-hil bus serve --link PATH``) --------------------------------

def _link_error():
    from snake_hil.emulator.dynamixel.link import LinkPathError

    return LinkPathError


def test_link_never_replaces_an_existing_file(tmp_path) -> None:
    precious = tmp_path / "precious.txt"
    precious.write_text("thesis draft\n")
    bus = EmulatedBus(default_wiring(4))
    with pytest.raises(_link_error(), match=r"precious\.txt.*regular file"):
        bus.start(symlink=precious)
    assert bus.link is None
    bus.stop()
    assert not precious.is_symlink()
    assert precious.read_text() == "thesis draft\n"


def test_link_refuses_a_directory(tmp_path) -> None:
    folder = tmp_path / "ports"
    folder.mkdir()
    (folder / "keep").write_text("x")
    bus = EmulatedBus(default_wiring(4))
    with pytest.raises(_link_error(), match=r"ports.*directory"):
        bus.start(symlink=folder)
    assert folder.is_dir()
    assert (folder / "keep").read_text() == "x"


@pytest.mark.parametrize("target", ["file", "dir", "dangling"])
def test_link_refuses_a_symlink_that_is_not_a_stale_pty_link(tmp_path, target: str) -> None:
    real = tmp_path / "data.txt"
    real.write_text("keep me")
    pointee = {"file": str(real), "dir": str(tmp_path), "dangling": str(tmp_path / "gone")}[target]
    link = tmp_path / "ttyDXL"
    link.symlink_to(pointee)
    with pytest.raises(_link_error(), match=r"ttyDXL.*symlink"):
        EmulatedBus(default_wiring(4)).start(symlink=link)
    assert link.is_symlink()
    assert str(link.readlink()) == pointee
    assert real.read_text() == "keep me"


def test_a_stale_pty_link_is_replaced_and_removed_on_stop(tmp_path) -> None:
    link = tmp_path / "ttyDXL"
    link.symlink_to("/dev/pts/987654")  # left behind by an earlier run that was killed
    bus = EmulatedBus(default_wiring(4), timing=TimingModel(enabled=False))
    port_path = bus.start(symlink=link)
    try:
        assert port_path == str(link)
        assert str(link.readlink()) == bus.link.device_path
        from dynamixel_sdk import PortHandler

        port = PortHandler(str(link))
        assert port.openPort()
        try:
            assert PacketHandler(2.0).ping(port, 2)[1] == COMM_SUCCESS
        finally:
            port.closePort()
    finally:
        bus.stop()
    assert not link.is_symlink()
    assert not link.exists()


def test_stop_removes_only_its_own_link(tmp_path) -> None:
    link = tmp_path / "sub" / "ttyDXL"  # missing parent folders are created
    bus = EmulatedBus(default_wiring(4))
    bus.start(symlink=link)
    assert link.is_symlink()
    link.unlink()
    link.symlink_to(tmp_path / "someone-else")  # another tool took the name meanwhile
    bus.stop()
    assert link.is_symlink()
    assert link.readlink() == tmp_path / "someone-else"


class _CountingHold:
    """A re-entrant lock that counts how often the link took it and what was written inside."""

    def __init__(self) -> None:
        import threading

        self.lock = threading.RLock()
        self.entered = 0
        self.depth = 0

    def __enter__(self) -> None:
        self.lock.acquire()
        self.depth += 1
        self.entered += self.depth == 1

    def __exit__(self, *exc: object) -> None:
        self.depth -= 1
        self.lock.release()


def test_a_served_chain_holds_the_plants_lock_once_over_a_whole_sync_read() -> None:
    """With ``hold`` (the plant process's physics lock) the link answers a 14-servo sync read under
    one hold, and writes every reply inside it: no physics step can start between the replies."""
    from tests.emulator.dynamixel.conftest import sdk_on

    hold = _CountingHold()
    bus = EmulatedBus(default_wiring(8))
    bus.start(hold=hold)
    try:
        assert bus.link is not None
        link = bus.link
        written_held: list[bool] = []
        write = link._write_all

        def recorded(data: bytes) -> None:
            written_held.append(hold.depth > 0)
            write(data)

        link._write_all = recorded  # type: ignore[method-assign]
        with sdk_on(bus) as (port, handler):
            group = GroupSyncRead(port, handler, PRESENT_VELOCITY, 8)
            for device in bus.devices:
                group.addParam(device.id)
            written_held.clear()
            before = hold.entered
            assert group.txRxPacket() == COMM_SUCCESS
            assert hold.entered - before == 1  # one hold for the request and its 14 replies
            assert written_held == [True] * 14
            assert all(group.isAvailable(d.id, PRESENT_VELOCITY, 8) for d in bus.devices)
    finally:
        bus.stop()
