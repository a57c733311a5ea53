"""The controller's CANopen chain client against emulated CiA 402 drives on a python-can virtual bus:
start-up, cyclic reads and writes, the heartbeat watchdog, drive faults and the safe stop."""

from __future__ import annotations

import contextlib
import itertools
import math
import threading
import time
import uuid
from collections.abc import Iterator

import numpy as np
import pytest

from snake_hil.emulator.backend import IdealServo
from snake_hil.emulator.canopen.chain import CanDriveChain
from snake_hil.emulator.canopen.drive import DriveConfig
from snake_hil.robot.canopen_chain import HEARTBEAT_FAULT, CanopenChain
from snake_hil.robot.chain import ChainError, JointCommand
from snake_hil.wire.wiring import load_any_wiring
from tests.paths import ROOT

WIRING = load_any_wiring(ROOT / "bus" / "sim6_canopen.toml")


@pytest.fixture
def rig() -> Iterator[tuple[CanopenChain, CanDriveChain, dict[int, IdealServo]]]:
    """The n = 6 robot's ten drives on ideal servos and the client, each on its own bus instance."""
    import can

    channel = f"client-{uuid.uuid4().hex[:8]}"
    device_bus = can.Bus(interface="virtual", channel=channel)
    client_bus = can.Bus(interface="virtual", channel=channel)
    servos = {d.id: IdealServo() for d in WIRING.servos}
    drives = CanDriveChain(device_bus, [DriveConfig.of(d) for d in WIRING.servos], servos).start()
    client = CanopenChain(WIRING, 6, bus=client_bus)
    client.open()
    try:
        yield client, drives, servos
    finally:
        client.close()
        drives.stop()
        device_bus.shutdown()
        client_bus.shutdown()


def test_start_read_write_and_a_confirmed_safe_stop(rig) -> None:
    client, drives, servos = rig
    assert set(client.check().values()) == {0x00020192}
    servos[3].set_goal_position(0.25)  # torque off: the ideal servo stays where it is put
    servos[3]._position = 0.25
    before = client.read()  # before start: by SDO
    assert before.ok
    assert before.phi[2] == pytest.approx(0.25, abs=2 * math.pi / 4096)
    reading = client.start()
    assert reading.ok
    assert all(servo.torque_enabled for servo in servos.values())
    assert all(drive.state.value == "operation enabled" for drive in drives.drives.values())
    assert client.write(JointCommand(np.full(5, 0.5), np.full(5, -0.2), client.last_reading.phi))
    drives.settle()
    assert servos[1].goal_velocity == pytest.approx(0.5, abs=2 * math.pi / 4096)
    assert servos[6].goal_velocity == pytest.approx(-0.2, abs=2 * math.pi / 4096)
    for servo in servos.values():
        servo.advance(0.1)
    reading = client.read()
    assert reading.ok
    np.testing.assert_allclose(reading.phi[[0, 1, 3, 4]], 0.05, atol=2 * math.pi / 4096)
    np.testing.assert_allclose(reading.psi, -0.02, atol=2 * math.pi / 4096)
    report = client.stop()
    assert report.complete
    assert report.stopped == tuple(d.id for d in client.servos)
    assert not any(servo.torque_enabled for servo in servos.values())
    assert all(drive.state.value == "switch on disabled" for drive in drives.drives.values())


def test_a_silent_controller_trips_every_drives_heartbeat_watchdog(rig) -> None:
    client, drives, servos = rig
    client.start()
    client.arm_watchdog(0.1)
    client.write(JointCommand(np.full(5, 0.3), np.zeros(5), client.last_reading.phi))  # with its heartbeat
    drives.settle()
    time.sleep(0.3)  # the controller falls silent
    client.read()
    assert sorted(client.expired_watchdogs()) == [d.id for d in WIRING.servos]
    assert client.hardware_errors() == {}
    assert not any(servo.torque_enabled and servo.goal_velocity for servo in servos.values())
    assert {drive.values[(0x603F, 0)] for drive in drives.drives.values()} == {HEARTBEAT_FAULT}
    client.rearm_watchdog(client.expired_watchdogs())
    assert all(drive.state.value == "operation enabled" for drive in drives.drives.values())
    assert all(servo.goal_velocity == 0.0 for servo in servos.values())  # not the goal from before the fault
    client.write(JointCommand(np.zeros(5), np.zeros(5), client.last_reading.phi))
    assert client.read().ok
    assert client.expired_watchdogs() == []


def test_a_drive_fault_is_reported_with_its_error_code_and_counts_as_off_in_the_safe_stop(rig) -> None:
    client, drives, servos = rig
    client.start()
    drives.raise_fault(4, 0x2310)  # over-current
    client.read()
    assert client.hardware_errors() == {4: 0x2310}
    assert client.expired_watchdogs() == []
    report = client.stop()
    assert report.complete  # a drive in fault has its torque off already
    assert 4 in report.stopped
    assert not servos[4].torque_enabled


@pytest.mark.slow
def test_a_silent_drive_is_a_failed_read_and_a_missing_one_fails_the_check(rig) -> None:
    client, drives, _ = rig
    client.start()
    drives.set_silent(7)
    client.tpdo_timeout = 0.05
    reading = client.read()
    assert not reading.ok
    assert reading.failures == 1
    assert client.read_failures == 1
    with pytest.raises(ChainError, match=r"node 7 \(pitch3\): reading Device type failed"):
        client.check()
    report = client.stop(attempts=1)
    assert report.not_stopped == (7,)
    assert "could not be confirmed disabled" in report.detail


def test_a_drive_that_leaves_operation_enabled_is_named_every_tick(rig) -> None:
    """Issue 30 item 2: a foreign SDO write of controlword 0x0000 to node 3 (another tool on the
    bus) disables the drive; the next TPDO1's statusword says so."""
    import can

    client, drives, _ = rig
    client.start()
    assert client.read().ok
    assert client.not_enabled() == {}
    foreign = can.Bus(interface="virtual", channel=client.network.bus.channel_id)  # the rig's channel
    try:  # SDO expedited download of 0x6040:00 = 0x0000 to node 3
        foreign.send(can.Message(arbitration_id=0x603, data=[0x2B, 0x40, 0x60, 0x00, 0x00, 0x00, 0, 0],
                                 is_extended_id=False))
        drives.settle()
        assert client.read().ok
        assert client.not_enabled() == {3: "switch on disabled"}
    finally:
        foreign.shutdown()


def test_a_fault_that_the_error_code_does_not_confirm_is_not_a_hardware_error(rig) -> None:
    """Issue 30 item 3: a TPDO1 whose statusword says fault (0x0008) while the drive's Error code is 0."""
    import struct

    client, drives, _ = rig
    client.start()
    drives.frame_filter = lambda node, cob, data: (struct.pack("<H", 0x0008) + data[2:]) if cob == 0x182 else "send"
    assert client.read().ok
    assert client.hardware_errors() == {}
    assert client.expired_watchdogs() == []
    assert client.unconfirmed_faults >= 1


def test_an_unanswered_error_code_is_a_communication_fault_not_a_hardware_error(rig) -> None:
    """Issue 30 item 4: a drive in heartbeat fault whose Error code read times out."""
    client, drives, _ = rig
    client.start()
    drives.raise_fault(5, HEARTBEAT_FAULT)
    assert client.read().ok
    drives.frame_filter = lambda node, cob, data: "drop" if cob == 0x585 else "send"  # node 5's SDO answers lost
    assert client.hardware_errors() == {}
    assert list(client.communication_faults()) == [5]
    drives.frame_filter = None
    assert client.expired_watchdogs() == [5]  # answered: the watchdog's, re-armed as such
    assert client.communication_faults() == {}


@pytest.mark.slow
def test_garbage_on_the_loopback_group_costs_a_counter_never_a_send(caplog: pytest.LogCaptureFixture) -> None:
    """Issue 30 item 7: 3,934 random datagrams on the run's group made 20 sends fail (a receive
    error raised into a send) and 7,868 warnings. Now each costs one counter, warnings are bounded."""
    import random
    import socket

    from snake_hil.emulator.devices import devices_for
    from snake_hil.ports import parse_can_url

    servos = {d.id: IdealServo() for d in WIRING.servos}
    devices = devices_for(WIRING, {d.joint: servos[d.id] for d in WIRING.servos}, "served")
    client = CanopenChain(WIRING, 6, url=devices.url, tpdo_timeout=0.5)
    _, group, port = parse_can_url(devices.url)
    rng = random.Random(3)
    try:
        client.open()
        client.start()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            stranger.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            for _ in range(50):
                for _ in range(40):
                    stranger.sendto(rng.randbytes(rng.randrange(1, 64)), (group, port))
                client.read()
                assert client.write(JointCommand(np.zeros(5), np.zeros(5), client.last_reading.phi))
        assert client.write_failures == 0
        assert client.port_lost is None
        assert client.bus_summary()["can_rejected_datagrams"] >= 1000  # some may be dropped by the socket's buffer
        assert sum("not a CAN frame" in r.message for r in caplog.records) <= 2 * 3  # the first three, per bus
    finally:
        client.stop()
        client.close()
        devices.stop()


def test_an_nmt_stop_is_seen_in_the_heartbeats_and_nmt_start_brings_the_drives_back(rig) -> None:
    """Issue 30 item 5: one broadcast NMT Stop (0x000 02 00) from another node: the heartbeats say
    Stopped, no TPDO comes; the controller names every drive and restarts them."""
    import can

    client, _drives, _ = rig
    client.start()
    assert client.read().ok
    assert client.not_operational() == {}
    foreign = can.Bus(interface="virtual", channel=client.network.bus.channel_id)
    try:
        foreign.send(can.Message(arbitration_id=0x000, data=[0x02, 0x00], is_extended_id=False))
        deadline = time.monotonic() + 2.0  # the next heartbeat of every drive (100 ms apart)
        while len(client.not_operational()) < len(WIRING.servos) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert client.not_operational() == {d.id: "stopped" for d in WIRING.servos}
        client.tpdo_timeout = 0.05
        assert not client.read().ok  # a stopped drive sends no PDO
        client.restart_nodes([d.id for d in WIRING.servos])
        deadline = time.monotonic() + 2.0
        while client.not_operational() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert client.not_operational() == {}
        client.tpdo_timeout = 0.5
        assert client.read().ok
    finally:
        foreign.shutdown()


def test_the_safe_stop_reaches_drives_an_nmt_stop_left_running(rig) -> None:
    """A drive in NMT Stopped keeps its 402 state (Operation Enabled, its last target) and takes no
    PDO or SDO: the safe stop sends NMT Start first and then stops every drive, confirmed, through
    the cyclic frames (before, it found no drive answering and gave up: incomplete)."""
    import can

    client, _drives, _ = rig
    client.start()
    assert client.read().ok
    foreign = can.Bus(interface="virtual", channel=client.network.bus.channel_id)
    try:
        foreign.send(can.Message(arbitration_id=0x000, data=[0x02, 0x00], is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while len(client.not_operational()) < len(WIRING.servos) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert len(client.not_operational()) == len(WIRING.servos)
        made = _count_sdo(client)
        report = client.stop()
        assert report.complete, report.detail
        assert sorted(report.stopped) == sorted(d.id for d in WIRING.servos)
        assert client.port_lost is None
        assert [name for name in made if name != "Consumer heartbeat time"] == []  # no SDO needed
    finally:
        foreign.shutdown()


def _count_sdo(client: CanopenChain) -> list[str]:
    """Every SDO the client makes from now on, by object name."""
    made: list[str] = []
    write, read = client._sdo_write, client._sdo_read

    def counted_write(drive, name, value, sub=None):  # type: ignore[no-untyped-def]
        made.append(f"write {name}")
        return write(drive, name, value, sub)

    def counted_read(drive, name):  # type: ignore[no-untyped-def]
        made.append(f"read {name}")
        return read(drive, name)

    client._sdo_write, client._sdo_read = counted_write, counted_read  # type: ignore[method-assign]
    return made


def test_the_safe_stop_goes_through_the_cyclic_frames_without_sdo(rig) -> None:
    """Issue 30 item 6: quick stop and disable voltage by RPDO, confirmed by the TPDO statuswords."""
    client, drives, servos = rig
    client.start()
    client.arm_watchdog(0.5)
    made = _count_sdo(client)
    report = client.stop()
    assert report.complete
    assert not any(servo.torque_enabled for servo in servos.values())
    assert all(drive.state.value == "switch on disabled" for drive in drives.drives.values())
    assert not [m for m in made if "Controlword" in m or "Statusword" in m]  # only the heartbeat consumers cleared


def test_a_safe_stop_on_an_unreachable_bus_tries_no_sdo_and_says_why(rig) -> None:
    """Issue 30 item 6: with the drives gone (the plant killed) the stop took 21 s of SDO timeouts."""
    client, drives, _ = rig
    client.start()
    drives.stop()  # nobody answers any more
    made = _count_sdo(client)
    report = client.stop()
    assert sorted(report.not_stopped) == sorted(d.id for d in WIRING.servos)
    assert "no drive answered a SYNC during the safe stop" in report.detail
    assert client.port_lost is not None
    assert made == []  # no SDO timeout after another


@contextlib.contextmanager
def another_node_on_every_sync(client: CanopenChain, cob_id: int, data: bytes) -> Iterator[threading.Event]:
    """Another node on the client's bus that sends ``cob_id`` ``data`` after every SYNC (a second
    producer: two drives with one node ID, a tool left running); the event: it has sent."""
    import can

    foreign = can.Bus(interface="virtual", channel=client.network.bus.channel_id)
    sent = threading.Event()

    class OnSync(can.Listener):
        def on_message_received(self, message: can.Message) -> None:
            if message.arbitration_id == 0x080:
                foreign.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
                sent.set()

    notifier = can.Notifier(foreign, [OnSync()], timeout=0.05)
    try:
        yield sent
    finally:
        notifier.stop()
        foreign.shutdown()


def test_a_second_producer_of_a_drives_tpdo_is_named(rig) -> None:
    """Issue 30 item 1: another node answering every SYNC with node 1's TPDO1 (forged positions):
    two frames of one synchronous TPDO in one cycle."""
    client, _drives, _ = rig
    client.start()
    assert client.read().ok
    client.read()
    assert client.second_producers() == []
    with another_node_on_every_sync(client, 0x181, bytes([0x37, 0x02, 0xE8, 0x03, 0, 0])) as sent:
        for _ in range(50):  # a cycle is counted when the next one starts; the forger answers every SYNC
            client.read()
            if client.second_producers():
                break
        assert sent.is_set()
        assert client.second_producers() == [1]


def test_a_second_producer_of_a_drives_heartbeat_is_named(rig) -> None:
    """Issue 30 item 1: another node sending node 2's heartbeat (a tool left running, a second
    drive with its ID): more heartbeats than one producer sends in the window; node 2's TPDO1 alone
    would not show it. Before it, a second of the drives' own heartbeats names nobody."""
    from snake_hil.robot.canopen_chain import HEARTBEAT_WINDOW

    client, _drives, _ = rig
    client.start()
    for _ in range(round(HEARTBEAT_WINDOW / client.dt) + 5):  # a whole window of one producer each
        client.read()
    assert client.second_producers() == []
    with another_node_on_every_sync(client, 0x702, b"\x05") as beats:  # node 2 operational, again
        for _ in range(round(2 * HEARTBEAT_WINDOW / client.dt)):
            client.read()
            if client.second_producers():
                break
        assert beats.is_set()
        assert client.second_producers() == [2]


def test_the_trace_starts_at_the_opening_and_its_times_never_go_back(rig, tmp_path) -> None:
    """Issue 30 item 11: a run's bus.asc lacked the ~20 set-up frames before the run folder existed,
    and its times went backwards 7-12 times a run (a Tx SYNC, then an Rx heartbeat stamped earlier)."""
    import can

    client, _drives, _ = rig
    own = CanopenChain(WIRING, 6, bus=can.Bus(interface="virtual", channel=client.network.bus.channel_id))
    try:
        own.open(keep_startup=True)
        own.check()  # SDO uploads of every device type, before the trace has a file
        own.record_trace(tmp_path / "bus.asc")
        own.start()
        for _ in range(20):
            own.read()
            own.write(JointCommand(np.zeros(5), np.zeros(5), own.last_reading.phi))
        own.stop()
    finally:
        own.close()
        own._given_bus.shutdown()
    frames = list(can.LogReader(str(tmp_path / "bus.asc")))
    assert frames[0].arbitration_id == 0x601  # the check's first SDO request
    assert bytes(frames[0].data[:4]) == b"\x40\x00\x10\x00"
    stamps = [f.timestamp for f in frames]
    assert all(b >= a for a, b in itertools.pairwise(stamps))
    assert len(frames) == own.meter.frames  # every frame the client sent and received
