"""``snake_hil_loopback``: a python-can interface for a CAN bus between processes of this machine.

Frames travel as UDP datagrams to an IPv4 multicast group, in python-can's own ``udp_multicast``
encoding (:func:`can.interfaces.udp_multicast.utils.pack_message`), but the socket never leaves
loopback: bound to the group address (no unicast datagram from the LAN reaches it), joined on
127.0.0.1 only, sent on loopback with TTL 1. Like a CAN controller, a bus does not receive the
frames it sent itself. A datagram that is not a frame is counted (:attr:`rejected_datagrams`) and
skipped, never raised to the reader.

Registered through python-can's ``can.interface`` entry point (``pyproject.toml``), so any
python-can tool can join a run's bus: ``can.Bus(interface="snake_hil_loopback",
channel="239.74.163.2", port=PORT)``. Not modelled: arbitration, bit timing (the emulated drives
account wire time themselves), CAN FD.
"""

from __future__ import annotations

import contextlib
import copy
import ipaddress
import logging
import select
import socket
import struct
import time
import uuid
from typing import Any

import can
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_PORT", "LoopbackMulticastBus"]

#: python-can's udp_multicast default port
DEFAULT_PORT = 43113
#: Linux's IP_MULTICAST_ALL (not in the socket module): 0 = take only the groups this socket joined
_IP_MULTICAST_ALL = 49
_TOKEN_PREFIX = "snake_hil:"
#: largest datagram read (a packed classic frame is ~130 bytes)
_MAX_DATAGRAM = 4096


class LoopbackMulticastBus(can.BusABC):
    """A CAN bus on ``channel`` (an IPv4 multicast group) and UDP ``port``, on loopback only."""

    def __init__(self, channel: str, port: int = DEFAULT_PORT, **kwargs: Any) -> None:
        try:
            multicast = ipaddress.IPv4Address(channel).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            raise can.CanInitializationError(f"snake_hil_loopback: channel {channel!r} must be an IPv4 "
                                             "multicast group (224.0.0.0/4), e.g. 239.74.163.2")
        self._group, self._port = channel, int(port)
        self._token = f"{_TOKEN_PREFIX}{uuid.uuid4().hex[:12]}"
        #: datagrams on the group that were not a CAN frame (skipped)
        self.rejected_datagrams = 0
        try:
            self._socket = _loopback_socket(channel, self._port)
        except OSError as err:
            raise can.CanInitializationError(f"snake_hil_loopback {channel}:{port}: {err}") from None
        self.channel_info = f"snake_hil_loopback {channel}:{port} (loopback only)"
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        tagged = copy.copy(msg)
        tagged.channel = self._token  # packed with the frame: how this bus knows its own echo
        try:
            self._socket.sendto(pack_message(tagged), (self._group, self._port))
        except OSError as err:
            raise can.CanOperationError(f"snake_hil_loopback: send failed: {err}") from None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            ready, _, _ = select.select([self._socket], [], [], timeout)
            if not ready:
                return None, False
            data = self._socket.recv(_MAX_DATAGRAM)
        except OSError as err:
            raise can.CanOperationError(f"snake_hil_loopback: receive failed: {err}") from None
        try:
            message = unpack_message(data, replace={"timestamp": time.time()}, check=True)
        except Exception:  # not a frame: another program on the group, a truncated datagram
            self.rejected_datagrams += 1
            if self.rejected_datagrams <= 3:
                log.warning("snake_hil_loopback %s:%d: a datagram that is not a CAN frame (%d bytes), skipped",
                            self._group, self._port, len(data))
            return None, False
        channel = message.channel
        if isinstance(channel, str) and channel.startswith(_TOKEN_PREFIX):
            if channel == self._token:
                return None, False  # our own, looped back: python-can's recv() waits on for the next
            message.channel = None
        return message, False

    def fileno(self) -> int:
        return self._socket.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        with contextlib.suppress(OSError):
            self._socket.close()


def _loopback_socket(group: str, port: int) -> socket.socket:
    """A UDP socket on ``group:port``: bound to the group, joined on 127.0.0.1, TTL 1, looped back."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, struct.pack("@I", 1))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        loopback = socket.inet_aton("127.0.0.1")
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, loopback)
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        with contextlib.suppress(OSError):  # Linux only
            sock.setsockopt(socket.IPPROTO_IP, _IP_MULTICAST_ALL, 0)
        sock.bind((group, port))
        sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, socket.inet_aton(group) + loopback)
    except OSError:
        sock.close()
        raise
    return sock
