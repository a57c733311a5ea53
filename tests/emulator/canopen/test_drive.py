"""The emulated CiA 402 drives through the canopen package and python-can only: NMT and heartbeat,
SDO of every object with the abort codes, the 402 state machine with quick stop and fault reset,
PDO remapping and SYNC, the modes of operation."""

from __future__ import annotations

import struct
import time

import pytest

from snake_hil.wire.canopen.dictionary import load_eds
from tests.emulator.canopen.conftest import reset_and_wait


def wait_for(predicate, timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return bool(predicate())


def aborted(node, index: int, subindex: int, write: bytes | None = None) -> int:
    """The abort code of an SDO upload (or of a download of ``write``)."""
    import canopen

    def transfer() -> object:
        return node.sdo.upload(index, subindex) if write is None else node.sdo.download(index, subindex, write)

    with pytest.raises(canopen.SdoAbortedError) as raised:
        transfer()
    return int(raised.value.code)


def enable(node, mode: int) -> None:
    node.sdo["Modes of operation"].raw = mode
    for controlword in (0x06, 0x07, 0x0F):  # shutdown, switch on, enable operation
        node.sdo["Controlword"].raw = controlword
    assert node.sdo["Statusword"].raw & 0x6F == 0x27


@pytest.mark.slow
def test_boot_up_nmt_states_and_heartbeat(can_rig) -> None:
    node = can_rig.nodes[2]
    node.sdo["Producer heartbeat time"].raw = 50
    assert node.nmt.wait_for_heartbeat(1.0) == "PRE-OPERATIONAL"
    node.nmt.state = "OPERATIONAL"
    assert wait_for(lambda: node.nmt.wait_for_heartbeat(1.0) == "OPERATIONAL")
    node.nmt.state = "STOPPED"
    assert wait_for(lambda: node.nmt.wait_for_heartbeat(1.0) == "STOPPED")
    import canopen

    with pytest.raises(canopen.SdoCommunicationError):  # a stopped node has no SDO
        node.sdo["Device type"].raw  # noqa: B018
    reset_and_wait(node, "RESET COMMUNICATION")
    assert node.sdo["Producer heartbeat time"].raw == 0  # communication area back to defaults
    can_rig.chain.set_silent(2)
    node.sdo.RESPONSE_TIMEOUT = 0.2
    with pytest.raises(canopen.SdoCommunicationError):
        node.sdo["Device type"].raw  # noqa: B018


def test_every_object_reads_its_default_and_writable_ones_take_their_default_back(can_rig) -> None:
    node = can_rig.nodes[1]
    dictionary = load_eds(1)
    volatile = {0x6041, 0x6064, 0x606C, 0x6077}  # the drive's own state
    for (index, subindex), entry in dictionary.entries.items():
        value = entry.type.decode(node.sdo.upload(index, subindex))
        if index not in volatile:
            assert value == entry.default, (hex(index), subindex, entry.name)
        if entry.writable and not 0x1600 <= index <= 0x1A03 and index not in (0x6040, 0x1005):
            node.sdo.download(index, subindex, entry.type.encode(entry.default))
    assert node.sdo["Manufacturer device name"].raw == "snake_hil emulated CiA 402 drive"  # segmented upload
    assert node.sdo[0x1018][4].raw == 0x1001  # $NODEID + 0x1000
    assert node.sdo["COB-ID EMCY"].raw == 0x81


def test_sdo_abort_codes(can_rig) -> None:
    node = can_rig.nodes[3]
    assert aborted(node, 0x2345, 0) == 0x0602_0000  # no such object
    assert aborted(node, 0x1018, 9) == 0x0609_0011  # no such subindex
    assert aborted(node, 0x6041, 0, b"\x01\x00") == 0x0601_0002  # read-only
    assert aborted(node, 0x6060, 0, bytes([7])) == 0x0609_0030  # no mode 7
    assert aborted(node, 0x605A, 0, struct.pack("<h", 9)) == 0x0609_0031  # above its high limit
    assert aborted(node, 0x6040, 0, b"\x06\x00\x00\x00") == 0x0607_0010  # 4 bytes into a U16
    assert aborted(node, 0x1A00, 1, struct.pack("<I", 0x60410010)) == 0x0800_0022  # mapping while sub 0 != 0
    node.sdo.download(0x1A00, 0, bytes([0]))
    node.sdo.download(0x1A00, 1, struct.pack("<I", 0x10080020))
    assert aborted(node, 0x1A00, 0, bytes([1])) == 0x0604_0041  # a string is not mappable
    for sub in range(1, 4):
        node.sdo.download(0x1A00, sub, struct.pack("<I", 0x60640020))
    assert aborted(node, 0x1A00, 0, bytes([3])) == 0x0604_0042  # 96 bits
    assert node.sdo["Device type"].raw == 0x00020192  # the server still answers


def test_the_402_state_machine_quick_stop_and_fault_reset(can_rig) -> None:
    node, servo = can_rig.nodes[1], can_rig.servos[1]
    emergencies = []
    node.emcy.add_callback(emergencies.append)
    assert node.sdo["Statusword"].raw & 0x4F == 0x40  # switch on disabled
    node.sdo["Controlword"].raw = 0x06
    assert node.sdo["Statusword"].raw & 0x6F == 0x21  # ready to switch on
    node.sdo["Controlword"].raw = 0x07
    assert node.sdo["Statusword"].raw & 0x6F == 0x23  # switched on
    assert not servo.torque_enabled
    enable(node, 9)
    assert servo.torque_enabled
    node.sdo["Controlword"].raw = 0x07  # disable operation
    assert node.sdo["Statusword"].raw & 0x6F == 0x23
    node.sdo["Controlword"].raw = 0x0F
    node.sdo["Controlword"].raw = 0x02  # quick stop: at rest already, option 2 ends in switch on disabled
    assert wait_for(lambda: node.sdo["Statusword"].raw & 0x4F == 0x40)
    assert not servo.torque_enabled
    enable(node, 9)
    can_rig.chain.raise_fault(1, 0x2310)  # an over-current
    assert wait_for(lambda: node.sdo["Statusword"].raw & 0x4F == 0x08)  # fault
    assert wait_for(lambda: emergencies and emergencies[0].code == 0x2310)
    assert node.sdo["Error code"].raw == 0x2310
    assert node.sdo["Error register"].raw & 0x01
    node.sdo["Controlword"].raw = 0x0F  # nothing but a fault reset leaves fault
    assert node.sdo["Statusword"].raw & 0x4F == 0x08
    node.sdo["Controlword"].raw = 0x80  # fault reset (bit 7 rising)
    assert node.sdo["Statusword"].raw & 0x4F == 0x40
    assert node.sdo["Error code"].raw == 0
    assert wait_for(lambda: len(emergencies) == 2 and emergencies[1].code == 0)  # "error reset"


@pytest.mark.slow
def test_pdo_remap_and_sync(can_rig) -> None:
    network, node, servo = can_rig.network, can_rig.nodes[2], can_rig.servos[2]
    node.tpdo.read()
    node.rpdo.read()
    node.tpdo[1].clear()
    node.tpdo[1].add_variable("Statusword")
    node.tpdo[1].add_variable("Velocity actual value")
    node.tpdo[1].trans_type = 1
    node.tpdo[1].enabled = True
    node.tpdo[2].clear()
    node.tpdo[2].add_variable("Position actual value")
    node.tpdo[2].trans_type = 2  # every second SYNC
    node.tpdo[2].enabled = True
    node.tpdo.save()
    node.rpdo[1].clear()
    node.rpdo[1].add_variable("Controlword")
    node.rpdo[1].add_variable("Target velocity")
    node.rpdo[1].trans_type = 1
    node.rpdo[1].enabled = True
    node.rpdo.save()
    fresh = load_eds(2)
    assert node.sdo[0x1A00][0].raw == 2
    assert node.sdo[0x1A00][2].raw == 0x606C0020 != fresh.entry(0x1A00, 2).default
    network.sync.transmit()  # pre-operational: no PDOs
    assert node.tpdo[1].wait_for_reception(0.2) is None
    enable(node, 9)
    node.nmt.state = "OPERATIONAL"
    time.sleep(0.05)
    node.rpdo[1]["Controlword"].raw = 0x0F
    node.rpdo[1]["Target velocity"].raw = -2048  # half a turn per second, backwards
    node.rpdo[1].transmit()
    time.sleep(0.05)
    assert servo.goal_velocity == 0.0  # a synchronous RPDO waits for the SYNC
    counts = {1: 0, 2: 0}
    node.tpdo[1].add_callback(lambda _pdo: counts.__setitem__(1, counts[1] + 1))
    node.tpdo[2].add_callback(lambda _pdo: counts.__setitem__(2, counts[2] + 1))
    for _ in range(4):
        network.sync.transmit()
        time.sleep(0.02)
    assert servo.goal_velocity == pytest.approx(-3.14159265, abs=1e-6)
    servo.advance(1.0)
    network.sync.transmit()
    assert wait_for(lambda: node.tpdo[1]["Velocity actual value"].raw == -2048)
    assert node.tpdo[1]["Statusword"].raw & 0x6F == 0x27
    assert wait_for(lambda: counts[1] == 5)
    assert counts[2] == 2  # every second SYNC


def test_cyclic_synchronous_position_and_profile_position(can_rig) -> None:
    node, servo = can_rig.nodes[3], can_rig.servos[3]
    enable(node, 8)  # CSP
    node.sdo["Target position"].raw = 1024  # a quarter turn
    assert servo.goal_position == pytest.approx(3.14159265 / 2)
    assert node.sdo["Position actual value"].raw == 1024  # the ideal servo is there at once
    node.sdo["Software position limit"][2].raw = 2000
    node.sdo["Target position"].raw = 5000
    assert node.sdo["Position actual value"].raw == 2000  # clamped to the limit
    node.sdo["Controlword"].raw = 0x07
    enable(node, 1)  # profile position
    node.sdo["Profile velocity"].raw = 4096
    node.sdo["Target position"].raw = 0
    node.sdo["Controlword"].raw = 0x1F  # new set-point
    assert not node.sdo["Statusword"].raw & 0x0400  # moving: target not reached
    servo.advance(1.0)  # 0.5 turn at 1 turn per second: there
    servo.advance(0.01)  # and at rest
    assert node.sdo["Position actual value"].raw == 0
    assert node.sdo["Statusword"].raw & 0x0400  # target reached


def test_malformed_frames_never_stop_the_drives(can_rig) -> None:
    """Garbage for node 3 from a second bus client; node 3 then still answers a well-formed SDO
    upload (read off the raw bus: the garbage's abort replies arrive there first)."""
    import can

    with can.Bus(interface="virtual", channel=can_rig.channel) as other:
        for cob_id, data in ((0x603, b""), (0x603, b"\xff" * 8), (0x603, b"\x60" + b"\x00" * 7),
                             (0x603, b"\x00" * 3), (0x000, b"\x01\x03\x00"), (0x203, b"\x01"), (0x080, b"\x00" * 8)):
            other.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        other.send(can.Message(arbitration_id=0x603, data=b"\x40\x00\x10\x00\x00\x00\x00\x00", is_extended_id=False))
        replies = []
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            message = other.recv(timeout=0.1)
            if message is not None and message.arbitration_id == 0x583:
                replies.append(bytes(message.data))
                if replies[-1][0] == 0x43:
                    break
    aborts = [r for r in replies if r[0] == 0x80]
    assert struct.unpack_from("<I", aborts[0], 4)[0] == 0x0504_0001  # 0xFF: no such command specifier
    assert replies[-1] == b"\x43\x00\x10\x00" + struct.pack("<I", 0x00020192)
    assert can_rig.nodes[1].sdo["Device type"].raw == 0x00020192


def test_a_late_tick_sends_the_heartbeats_that_fell_due_and_a_long_gap_starts_over() -> None:
    """The producer heartbeat keeps its period when the drive's thread is scheduled late (a loaded
    machine): their number over a second is the period's, not one per late tick."""
    from snake_hil.emulator.backend import IdealServo
    from snake_hil.emulator.canopen.drive import HEARTBEAT_BASE, DriveConfig, EmulatedDrive

    sent: list[tuple[int, bytes]] = []
    drive = EmulatedDrive(DriveConfig(3), IdealServo(), lambda cob_id, data: sent.append((cob_id, data)))
    drive.values[(0x1017, 0)] = 50  # producer heartbeat time [ms]
    sent.clear()  # the boot-up message
    for now in (0.0, 0.001, 0.2, 0.2005, 0.26, 0.5):  # ticks 200 ms and 240 ms apart
        drive.tick(now)
    beats = [data for cob_id, data in sent if cob_id == HEARTBEAT_BASE + 3]
    assert len(beats) == 11  # t = 0, 0.05, ..., 0.5: every one that fell due, none twice
    sent.clear()
    drive.tick(5.0)  # a gap past HEARTBEAT_CATCH_UP: one heartbeat, then the period from there
    drive.tick(5.04)
    drive.tick(5.05)
    assert [cob_id for cob_id, _ in sent].count(HEARTBEAT_BASE + 3) == 2
