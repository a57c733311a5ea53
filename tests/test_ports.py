"""Ports by URL: a device path, the emulators' schemes, a spy that logs every byte, clear refusals."""

from __future__ import annotations

import logging
import os
import struct

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

from snake_hil import ports
from snake_hil.cli import main
from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.ports import in_process_url
from snake_hil.ports import PortError, SpyPort, open_port, port_for_url, register_scheme, schemes
from snake_hil.robot.dynamixel import DynamixelChain
from snake_hil.wire.wiring import default_wiring
from tests.paths import ROOT


def test_a_path_is_a_device_even_with_colons_in_it() -> None:
    by_path = "/dev/serial/by-path/pci-0000:00:14.0-usb-0:2:1.0-port0"
    port = port_for_url(by_path, 1_000_000)
    assert isinstance(port, PortHandler)
    assert port.getPortName() == by_path
    assert isinstance(port_for_url("ttyUSB0", 1_000_000), PortHandler)


def test_an_emulated_chain_from_a_wiring_file_answers_the_sdk(capsys: pytest.CaptureFixture[str]) -> None:
    url = f"emulated:{ROOT / 'bus' / 'sim8.toml'}"
    port = open_port(url, 1_000_000)
    try:
        found, result = PacketHandler(2.0).broadcastPing(port)
    finally:
        port.closePort()
    assert result == COMM_SUCCESS
    assert sorted(found) == list(range(1, 15))  # 7 yaw + 7 pitch servos
    assert main(["scan", "--port", url]) == 0  # the command line opens it the same way
    assert "14 servo(s)" in capsys.readouterr().out


def test_the_spy_logs_every_byte_both_ways(caplog: pytest.LogCaptureFixture) -> None:
    bus = EmulatedBus(default_wiring(6))
    chain = DynamixelChain(bus.wiring, "spy:" + in_process_url(bus.chain, VirtualClock(), 1_000_000), 6)
    with caplog.at_level(logging.INFO, logger="snake_hil.port.spy"):
        chain.open()
        models = chain.check()
    chain.close()
    assert models == {i: 311 for i in range(1, 11)}
    assert isinstance(chain.port, SpyPort)
    tx = [r.getMessage() for r in caplog.records if " tx " in r.getMessage()]
    rx = [r.getMessage() for r in caplog.records if " rx " in r.getMessage()]
    assert len(tx) == 10  # one ping per servo
    assert "ff ff fd 00 01 03 00 01 19 4e" in tx[0]  # ping ID 1, byte for byte
    assert chain.port.tx_bytes == 100
    assert chain.port.rx_bytes == 10 * 14  # each ping's status: 14 bytes
    assert rx


def test_unknown_schemes_and_spent_in_process_urls_are_refused() -> None:
    with pytest.raises(PortError, match=r"unknown scheme 'tcp' \(known: .*emulated.*inproc.*spy"):
        port_for_url("tcp:192.168.1.5:4001", 1_000_000)
    url = in_process_url(EmulatedBus(default_wiring(6)).chain, VirtualClock(), 1_000_000)
    open_port(url, 1_000_000).closePort()
    with pytest.raises(PortError, match="each in-process URL is opened once"):
        open_port(url, 1_000_000)
    with pytest.raises(PortError, match=r"emulated:/no/such\.toml"):
        open_port("emulated:/no/such.toml", 1_000_000)
    with pytest.raises(ValueError, match="port scheme"):
        register_scheme("Bad Scheme", lambda rest, baud: None)


def test_a_new_transport_is_one_registration() -> None:
    bus = EmulatedBus(default_wiring(6))
    register_scheme("loopback-test", lambda rest, baud: port_for_url(
        in_process_url(bus.chain, VirtualClock(), baud), baud))
    assert "loopback-test" in schemes()
    chain = DynamixelChain(bus.wiring, "loopback-test:anything", 6)
    chain.open()
    try:
        assert len(chain.check()) == 10
    finally:
        chain.close()
        ports._SCHEMES.pop("loopback-test")


def test_can_bus_urls_and_a_udp_multicast_bus_that_stays_on_loopback() -> None:
    import socket

    from snake_hil.ports import CAN_MULTICAST_GROUP, can_url, open_can_bus, parse_can_url

    assert parse_can_url(can_url("udp_multicast", CAN_MULTICAST_GROUP, 40001)) == ("udp_multicast",
                                                                                     CAN_MULTICAST_GROUP, 40001)
    assert parse_can_url("socketcan:can0") == ("socketcan", "can0", None)
    for bad in ("can0", "udp_multicast:239.1.2.3", "udp_multicast:239.1.2.3:x"):
        with pytest.raises(PortError, match="CAN bus"):
            parse_can_url(bad)
    with pytest.raises(PortError, match="is not an IPv4 multicast group"):
        open_can_bus("udp_multicast", "ff15::1")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    first = open_can_bus("udp_multicast", CAN_MULTICAST_GROUP, port=port)
    second = open_can_bus("udp_multicast", CAN_MULTICAST_GROUP, port=port)
    try:
        from snake_hil.can_loopback import LoopbackMulticastBus

        assert isinstance(first, LoopbackMulticastBus)  # python-can found it by its entry point
        sock = socket.socket(fileno=os.dup(first.fileno()))
        assert sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF) == struct.unpack(
            "<I", socket.inet_aton("127.0.0.1"))[0]  # sends on loopback
        assert sock.getsockname() == (CAN_MULTICAST_GROUP, port)  # bound to the group: no unicast from the LAN
        assert sock.getsockopt(socket.IPPROTO_IP, 49) == 0  # IP_MULTICAST_ALL off: only the group it joined
        import can

        first.send(can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
        received = second.recv(timeout=2.0)
        assert received is not None
        assert (received.arbitration_id, bytes(received.data)) == (0x181, b"\x01\x02")
        assert received.channel is None  # the sender's echo tag is not passed on
        # like a CAN controller, a bus does not hear its own frames (multicast loops them back);
        # an error frame crosses too
        second.send(can.Message(is_error_frame=True, arbitration_id=0, data=b"", is_extended_id=False))
        error = first.recv(timeout=2.0)
        assert error is not None
        assert error.is_error_frame
        assert first.recv(timeout=0.2) is None
        assert second.recv(timeout=0.2) is None
        # a datagram on the group that is not a frame: counted and skipped, the next frame still read
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
            stranger.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton("127.0.0.1"))
            stranger.sendto(b"not a CAN frame", (CAN_MULTICAST_GROUP, port))
        first.send(can.Message(arbitration_id=0x182, data=b"\x03", is_extended_id=False))
        received = second.recv(timeout=2.0)
        assert received is not None
        assert received.arbitration_id == 0x182
        assert second.rejected_datagrams == 1
    finally:
        sock.close()
        first.shutdown()
        second.shutdown()


def test_any_python_can_tool_can_open_the_loopback_interface_by_name() -> None:
    import can

    from snake_hil.ports import CAN_MULTICAST_GROUP, free_udp_port

    port = free_udp_port()
    with can.Bus(interface="snake_hil_loopback", channel=CAN_MULTICAST_GROUP, port=port) as a, \
            can.Bus(interface="snake_hil_loopback", channel=CAN_MULTICAST_GROUP, port=port) as b:
        a.send(can.Message(arbitration_id=0x701, data=b"\x05", is_extended_id=False))
        heard = b.recv(timeout=2.0)
        assert heard is not None
        assert heard.arbitration_id == 0x701
    with pytest.raises(can.CanInitializationError, match="IPv4 multicast group"):
        can.Bus(interface="snake_hil_loopback", channel="can0")


def test_a_group_that_is_not_multicast_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 30 item 10: --port udp_multicast:1:43113 gave a getaddrinfo() TypeError and a bus left open."""
    from snake_hil.ports import open_can_bus

    with pytest.raises(PortError, match=r"udp_multicast:1: '1' is not an IPv4 multicast group"):
        open_can_bus("udp_multicast", "1", port=43113)
    code = main(["run", str(ROOT / "scenarios" / "paper_n6_case2.toml"), "--bus",
                 str(ROOT / "bus" / "sim6_canopen.toml"), "--port", "udp_multicast:1:43113", "--dry-run"])
    err = capsys.readouterr().err
    assert code == 2
    assert "'1' is not an IPv4 multicast group" in err
    assert "not properly shut down" not in err
