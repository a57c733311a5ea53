"""A second, independent NatNet client for the tests, written from the packet description alone
(OptiTrack's PacketClient layout as in ../shared/notes/natnet.md), not from the natnet package or the
emulator's encoder: it binds the data port the server announces and takes frames there, as
libmotioncapture's unicast client and the older Python samples do.

Handshake: NAT_CONNECT (0) with an empty payload from a command socket; NAT_SERVERINFO (1) back,
``char name[256], u8 version[4], u8 natnet_version[4], u64 clock, u16 data_port, u8 multicast,
u8 group[4]``. Frames: NAT_FRAMEOFDATA (7), read up to the rigid bodies: ``i32 frame``; marker
sets ``i32 n`` [+ ``i32 bytes`` from 4.1] and each ``cstr name, i32 n, n x 3f``; unlabeled markers
``i32 n`` [+ bytes], ``n x 3f``; rigid bodies ``i32 n`` [+ bytes], each ``i32 id, 3f position,
4f quaternion (x, y, z, w), f32 mean error, i16 params`` (bit 0: tracking valid).
"""

from __future__ import annotations

import socket
import struct
import time
from dataclasses import dataclass, field

CONNECT, SERVERINFO, FRAMEOFDATA = 0, 1, 7


@dataclass
class Body:
    id: int
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    valid: bool


@dataclass
class Frame:
    number: int
    bodies: list[Body]


@dataclass
class ServerInfo:
    name: str
    natnet_version: tuple[int, int, int, int]
    data_port: int
    multicast: bool
    group: str


@dataclass
class PacketClient:
    """Connect, then read frames on the announced data port (unicast) or the group (multicast)."""

    server: tuple[str, int]
    info: ServerInfo | None = None
    command: socket.socket = field(init=False)
    data: socket.socket | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.command.bind(("127.0.0.1", 0))
        self.command.settimeout(2.0)

    def connect(self) -> ServerInfo:
        self.command.sendto(struct.pack("<HH", CONNECT, 0), self.server)
        while True:
            packet, sender = self.command.recvfrom(65536)
            message, size = struct.unpack_from("<HH", packet)
            if message == SERVERINFO and sender == self.server:
                break
        body = packet[4 : 4 + size]
        name = body[:256].split(b"\0", 1)[0].decode()
        natnet_version = tuple(body[260:264])
        _clock, port, multicast = struct.unpack_from("<QHB", body, 264)
        group = socket.inet_ntoa(body[275:279])
        self.info = ServerInfo(name, natnet_version, port, bool(multicast), group)  # type: ignore[arg-type]
        return self.info

    def bind_data(self) -> socket.socket:
        """The data socket on the announced port: the group's in multicast, any address in unicast."""
        assert self.info is not None, "connect first"
        data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if self.info.multicast:
                data.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                data.bind((self.info.group, self.info.data_port))
                membership = socket.inet_aton(self.info.group) + socket.inet_aton("127.0.0.1")
                data.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            else:
                data.bind(("", self.info.data_port))  # as a data-port client does: raises if the port is taken
        except OSError:
            data.close()
            raise
        data.settimeout(0.5)
        self.data = data
        return data

    def frames(self, count: int, timeout: float = 5.0) -> list[Frame]:
        """The next ``count`` frames that arrive on the data socket."""
        assert self.data is not None
        assert self.info is not None
        frames: list[Frame] = []
        deadline = time.monotonic() + timeout
        while len(frames) < count and time.monotonic() < deadline:
            try:
                packet, _ = self.data.recvfrom(65536)
            except TimeoutError:
                continue
            message, size = struct.unpack_from("<HH", packet)
            if message == FRAMEOFDATA and size == len(packet) - 4:
                frames.append(self._frame(packet[4:]))
        return frames

    def pending_on_command(self) -> list[int]:
        """Message IDs of what is waiting on the command socket (drained)."""
        self.command.setblocking(False)
        found: list[int] = []
        try:
            while True:
                packet = self.command.recv(65536)
                found.append(struct.unpack_from("<H", packet)[0])
        except BlockingIOError:
            return found
        finally:
            self.command.settimeout(2.0)

    def _frame(self, body: bytes) -> Frame:
        assert self.info is not None
        sized = self.info.natnet_version[:2] >= (4, 1)  # a byte count after every section's count
        at = 0

        def i32() -> int:
            nonlocal at
            value = struct.unpack_from("<i", body, at)[0]
            at += 4
            return int(value)

        def count() -> int:
            n = i32()
            if sized:
                i32()
            return n

        number = i32()
        for _ in range(count()):  # marker sets
            at = body.index(b"\0", at) + 1
            markers = i32()
            at += 12 * markers
        unlabeled = count()
        at += 12 * unlabeled
        bodies = []
        for _ in range(count()):
            rb_id, x, y, z, qx, qy, qz, qw, _error, params = struct.unpack_from("<i7ffh", body, at)
            at += 38
            bodies.append(Body(rb_id, (x, y, z), (qx, qy, qz, qw), bool(params & 1)))
        return Frame(number, bodies)

    def close(self) -> None:
        self.command.close()
        if self.data is not None:
            self.data.close()
