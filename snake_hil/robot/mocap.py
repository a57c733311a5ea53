"""The controller's motion-capture source: NatNet datagrams from a Motive host -> planar head pose w.

Decoding is the ``natnet`` package's own (its SERVERINFO, MODELDEF and FRAMEOFDATA readers, as
its client uses them; message IDs and the datagram header are the shared vocabulary of
:mod:`snake_hil.wire.natnet`); the transport around it is ours, because natnet 0.3.0's ``NatNetClient``
cannot be pointed at a real robot safely: it binds to 127.0.0.1 whatever the host (a Motive host
on the lab network is unreachable: ``sendto`` fails with EINVAL), accepts datagrams from any
sender on a socket bound to 0.0.0.0 (one forged frame can abort a run), and its receive threads
are not daemons (a failed start-up hangs the process while the robot is under torque).

So :class:`MocapSource`:

- binds to the local interface that routes to the host (or the one given), one socket in
  unicast (Motive sends frames to the endpoint a client's NAT_CONNECT came from), plus the group
  socket in multicast;
- accepts datagrams only from the server it connected to: its address and, in unicast, its
  command port for replies and, for frames, the data port announced in SERVERINFO (as Motive sends
  them) -- or, with ``frame_port = "first"``, the port the first decodable frame after the
  handshake came from (for an emulator that leaves the announced port to a data-port client on
  its host: ``snake-hil mocap serve --unicast-to both``); either way one port only, once a frame
  has come from it;
- treats frame numbers as a sequence (:class:`FrameSequence`): int32 wrap is a step of one, a
  repeated or older number is no news, and a restarted server is followed only when several
  frames in a row agree -- a single outlier never changes what counts as new;
- sends keepalives in unicast and repeats NAT_CONNECT when the stream stops (server restart);
- receives on one daemon thread, joined with a timeout on close.

Every datagram, from a socket or from the in-process frame feed of lockstep runs, goes through
:meth:`MocapSource.feed`. :meth:`MocapSource.latest` returns the latest *valid* pose with its age
on the given clock and flags it stale when no valid frame arrived within ``stale_after``.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from snake_hil.clock import Clock, WallClock
from snake_hil.config import ConfigError, require_choice, require_positive
from snake_hil.model.frames import UP_AXES, from_stream, planar_head_pose
from snake_hil.model.geometry import FloatArray
from snake_hil.wire import natnet

log = logging.getLogger(__name__)

NAT_CONNECT, NAT_SERVERINFO, NAT_MODELDEF = natnet.Message.CONNECT, natnet.Message.SERVERINFO, natnet.Message.MODELDEF
NAT_REQUEST_MODELDEF, NAT_FRAMEOFDATA = natnet.Message.REQUEST_MODELDEF, natnet.Message.FRAMEOFDATA
NAT_DISCONNECT, NAT_KEEPALIVE = natnet.Message.DISCONNECT, natnet.Message.KEEPALIVE
IN_PROCESS = natnet.IN_PROCESS_SENDER


class MocapConnectError(OSError):
    """The mocap host cannot be reached from this machine (name, route or interface)."""


@dataclass(frozen=True)
class MocapSample:
    """The latest valid head pose and how fresh it is."""

    w: FloatArray | None  # None until a valid frame has arrived
    frame_number: int
    frame_timestamp: float  # Motive's software timestamp [s]
    received: float  # clock time of arrival [s]
    age: float  # now - received [s]
    stale: bool
    frames: int  # frames of the tracked body received so far (valid or not)
    invalid_frames: int
    rejected: int = 0  # datagrams refused: foreign sender or malformed


#: where unicast frames may come from: the announced data port, or the first frame's port
FRAME_PORTS = ("announced", "first")


@dataclass(frozen=True)
class MocapClientConfig:
    """Where the Motive host is and how its stream is read."""

    server: str = "127.0.0.1"
    #: local interface address; unset: the address of the interface that routes to ``server``
    local: str | None = None
    command_port: int = 1510
    #: multicast: the group's port (unicast frames come to the NAT_CONNECT endpoint)
    data_port: int = 1511
    multicast: bool = False
    multicast_group: str = "239.255.42.99"
    rigid_body_id: int = 1
    up_axis: str = "y"
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: no valid frame for this long: the sample is stale [s]
    stale_after: float = 0.1
    connect_timeout: float = 5.0
    #: unicast: a keepalive this often, so the server keeps streaming to us [s]
    keepalive_period: float = 1.0
    #: unicast: NAT_CONNECT again when no datagram came from the server for this long [s]
    reconnect_after: float = 1.0
    #: unicast: frames only from the data port SERVERINFO announces ("announced", as Motive sends
    #: them), or from the port the first decoded frame came from ("first")
    frame_port: str = "announced"

    def __post_init__(self) -> None:
        require_choice(self, "up_axis", UP_AXES)
        require_choice(self, "frame_port", FRAME_PORTS)
        require_positive(self, "stale_after", "connect_timeout", "keepalive_period", "reconnect_after")
        for name in ("command_port", "data_port"):
            value = getattr(self, name)
            if not 0 <= value <= 65535:
                raise ConfigError(name, value, "must be a UDP port 0..65535")


def resolve_host(host: str) -> str:
    """The IPv4 address of a host name (raises MocapConnectError naming it)."""
    try:
        return socket.gethostbyname(host)
    except OSError as err:
        raise MocapConnectError(f"mocap host {host!r}: unknown host ({err})") from None


def local_address_for(host: str, port: int = 1510) -> str:
    """The address of the local interface the kernel routes ``host`` through.

    Found by connecting a UDP socket (which sends nothing) and reading its local address.
    """
    address = resolve_host(host)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((address, port or 1510))
        except OSError as err:
            raise MocapConnectError(f"no route to the mocap host {host} ({err.strerror}); "
                                    "name the local interface with --mocap-interface") from None
        return str(probe.getsockname()[0])


class FrameSequence:
    """Which NatNet frame numbers are news.

    Frame numbers are int32 and grow by one per camera frame. A number 1..``max_gap`` ahead of
    the last accepted one (modulo 2^32, so the wrap from 2^31 - 1 to -2^31 is a step of one) is
    news. Anything else -- a repeat (frozen stream), an older number, a jump beyond ``max_gap`` --
    is not; but when ``confirm`` such numbers in a row continue each other, the stream has
    restarted (Motive restarted, a recording looped) and the sequence follows it from there.
    """

    def __init__(self, max_gap: int = 10_000, confirm: int = 3) -> None:
        self.max_gap = max_gap
        self.confirm = confirm
        self.last: int | None = None
        self._candidates: list[int] = []
        self.outliers = 0
        self.restarts = 0

    @staticmethod
    def _ahead(number: int, reference: int) -> int:
        """How far ``number`` is ahead of ``reference`` in int32 arithmetic (negative: behind)."""
        step = (number - reference) & 0xFFFFFFFF
        return step - (1 << 32) if step >= 1 << 31 else step

    def accept(self, number: int) -> bool:
        if self.last is None or 0 < self._ahead(number, self.last) <= self.max_gap:
            self.last = number
            self._candidates.clear()
            return True
        self.outliers += 1
        if self._candidates and 0 < self._ahead(number, self._candidates[-1]) <= self.max_gap:
            self._candidates.append(number)
        else:
            self._candidates = [number]
        if len(self._candidates) >= self.confirm:
            self.last = number
            self._candidates.clear()
            self.restarts += 1
            return True
        return False


@dataclass(frozen=True)
class BodyPosition:
    """Where another rigid body of the stream (a pointer) was: its pivot on the floor plane."""

    x: float
    y: float
    frame: int
    received: float


class MocapSource:
    """Latest head pose from a NatNet stream (start with :meth:`connect`, end with :meth:`close`)."""

    def __init__(self, config: MocapClientConfig, clock: Clock | None = None,
                 on_frame: Callable[[int, float], None] | None = None) -> None:
        """``on_frame(frame_number, arrival time)`` is called for every frame of the body (diagnostics)."""
        from natnet.version import Version

        self.config = config
        self.clock = clock or WallClock()
        self._listener = on_frame
        self._version_type = Version
        self._lock = threading.Lock()
        self._sequence = FrameSequence()
        self._w: FloatArray | None = None
        self._frame = -1
        self._timestamp = float("nan")
        self._received = float("-inf")
        self._frames = 0
        self._invalid = 0
        self._repeated = 0
        self.rejected = 0
        #: the other rigid bodies of the stream (a pointer): ID -> their latest tracked position
        self._others: dict[int, BodyPosition] = {}
        self.server_info: Any = None
        self.descriptions: Any = None
        self.server_address: tuple[str, int] | None = None
        self.local_address: str | None = None
        self._frame_port: int | None = None  # unicast: SERVERINFO's data port
        self._frame_source: int | None = None  # unicast: the port the first decoded frame came from
        self._warned_frame_port = False
        self._version: Any = None
        self._command: socket.socket | None = None
        self._group: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._heard = time.monotonic()

    # --- lifecycle ---------------------------------------------------------------------------
    def connect(self) -> MocapSource:
        """Handshake (TimeoutError if the host does not answer), then receive on a daemon thread."""
        cfg = self.config
        server_ip = resolve_host(cfg.server)
        local = cfg.local or local_address_for(server_ip, cfg.command_port)
        self.server_address = (server_ip, cfg.command_port)
        self.local_address = local
        try:
            self._command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self._command.bind((local, 0))
            if cfg.multicast:
                self._group = self._join_group(local)
        except OSError as err:
            self._close_sockets()
            raise MocapConnectError(f"cannot open the mocap sockets on {local}: {err.strerror}") from None
        try:
            self._handshake()
        except BaseException:
            self._close_sockets()
            raise
        self._send(NAT_REQUEST_MODELDEF, b"\0")
        self._stop.clear()
        self._thread = threading.Thread(target=self._receive_loop, name=f"mocap {cfg.server}", daemon=True)
        self._thread.start()
        return self

    def _join_group(self, local: str) -> socket.socket:
        cfg = self.config
        group = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            group.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # other clients on this host
            group.bind((cfg.multicast_group, cfg.data_port))
            group.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                             socket.inet_aton(cfg.multicast_group) + socket.inet_aton(local))
        except OSError:
            group.close()
            raise
        return group

    def _handshake(self) -> None:
        cfg = self.config
        deadline = time.monotonic() + cfg.connect_timeout
        next_connect = 0.0
        while self.server_info is None:
            now = time.monotonic()
            if now >= deadline:
                raise TimeoutError(f"no NatNet server answered at {cfg.server}:{cfg.command_port} "
                                   f"within {cfg.connect_timeout} s")
            if now >= next_connect:  # UDP may lose the first NAT_CONNECT
                self._send(NAT_CONNECT, b"Ping\0")
                next_connect = now + 0.5
            self._receive_ready(min(0.05, deadline - now))

    def close(self) -> None:
        """Stop receiving (the thread is joined with a timeout) and close the sockets."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            if self._thread.is_alive():
                log.warning("mocap: the receive thread did not stop within 1 s (it is a daemon)")
            self._thread = None
        if self._command is not None and self.server_info is not None and not self.config.multicast:
            self._send(NAT_DISCONNECT, b"\0")
        self._close_sockets()

    def _close_sockets(self) -> None:
        for sock in (self._command, self._group):
            if sock is not None:
                with contextlib.suppress(OSError):
                    sock.close()
        self._command = self._group = None

    def __enter__(self) -> MocapSource:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- transport ---------------------------------------------------------------------------
    def _send(self, message: int, payload: bytes) -> None:
        if self._command is None or self.server_address is None:
            return
        try:
            self._command.sendto(natnet.datagram(message, payload), self.server_address)
        except OSError as err:  # e.g. the host's route vanished; the stream goes stale and says so
            log.warning("mocap: cannot send to %s:%d: %s", *self.server_address, err)

    def _receive_ready(self, timeout: float) -> None:
        sockets = [s for s in (self._command, self._group) if s is not None]
        if not sockets:
            return
        try:
            ready, _, _ = select.select(sockets, [], [], max(0.0, timeout))
        except (OSError, ValueError):  # closed under us
            return
        for sock in ready:
            try:
                data, sender = sock.recvfrom(65536)
            except OSError:
                continue
            self.feed(data, sender)

    def _receive_loop(self) -> None:
        cfg = self.config
        next_keepalive = time.monotonic()
        while not self._stop.is_set():
            self._receive_ready(0.05)
            if cfg.multicast:
                continue
            now = time.monotonic()
            if now >= next_keepalive:
                self._send(NAT_KEEPALIVE, b"\0")
                next_keepalive = now + cfg.keepalive_period
            if now - self._heard > cfg.reconnect_after:  # the server restarted or forgot us
                self._send(NAT_CONNECT, b"Ping\0")
                self._heard = now

    # --- decoding ----------------------------------------------------------------------------
    def _from_server(self, sender: tuple[str, int], message: int) -> bool:
        if self.server_address is None:
            return False
        if sender == IN_PROCESS:
            return self.server_address == IN_PROCESS
        if sender[0] != self.server_address[0]:
            return False
        if self.config.multicast:
            return True
        if message == NAT_FRAMEOFDATA:
            if self._frame_source is not None:  # frames have come: from that one port only
                return sender[1] == self._frame_source
            if self.config.frame_port == "first" or self._frame_port in (None, 0) or sender[1] == self._frame_port:
                return True  # the first one that decodes fixes the port
            if not self._warned_frame_port:
                self._warned_frame_port = True
                log.warning("mocap: frames from %s:%d, not the data port %d that SERVERINFO announced: refused (a "
                            "snake-hil emulator with --unicast-to both or data sends from another port: start it "
                            "with --unicast-to command, or accept them with --mocap-frame-port first)",
                            sender[0], sender[1], self._frame_port)
            return False
        return sender[1] == self.server_address[1]

    def feed(self, data: bytes, sender: tuple[str, int]) -> None:
        """Handle one datagram that arrived from ``sender``; anything else than the server's is refused."""
        from natnet.packet_buffer import PacketBuffer

        if len(data) < 4:
            self.rejected += 1
            return
        message, size = struct.unpack_from("<HH", data)
        if not self._from_server(sender, message) or size != len(data) - 4:
            self.rejected += 1
            return
        self._heard = time.monotonic()
        buffer = PacketBuffer(data)
        buffer.pointer = 4
        try:
            if message == NAT_SERVERINFO:
                self._on_server_info(buffer, data)
            elif self._version is None:
                return  # nothing is decodable before SERVERINFO
            elif message == NAT_FRAMEOFDATA:
                self._on_frame(buffer)
                if self._frame_source is None and sender != IN_PROCESS:
                    self._frame_source = sender[1]  # decoded: from now on frames from there only
            elif message == NAT_MODELDEF:
                from natnet.data_descriptions import DataDescriptions

                self.descriptions = DataDescriptions.read_from_buffer(buffer, self._version)
        except Exception as err:  # a malformed datagram is dropped, never fatal
            self.rejected += 1
            log.debug("mocap: malformed datagram (message %d) from %s: %s", message, sender, err)

    def _on_server_info(self, buffer: Any, data: bytes) -> None:
        from natnet.server_info import ServerInfo

        info = ServerInfo.read_from_buffer(buffer, None)
        port_at = natnet.SERVERINFO_DATA_PORT_OFFSET
        self._frame_port = struct.unpack_from("<H", data, port_at)[0] if len(data) >= port_at + 2 else None
        self._frame_source = None
        self._version = info.nat_net_protocol_version
        self.server_info = info

    def _on_frame(self, buffer: Any) -> None:
        from natnet.data_frame import DataFrame

        frame = DataFrame.read_from_buffer(buffer, self._version)
        now = self.clock.now()
        for body in frame.rigid_bodies:  # the other bodies first: the head's branch returns
            if body.id_num != self.config.rigid_body_id and body.tracking_valid:
                number = int(frame.prefix.frame_number)
                world, _ = from_stream(np.array(body.pos), np.array(body.rot), self.config.up_axis)
                with self._lock:
                    self._others[int(body.id_num)] = BodyPosition(float(world[0]), float(world[1]), number, now)
        for body in frame.rigid_bodies:
            if body.id_num != self.config.rigid_body_id:
                continue
            number = int(frame.prefix.frame_number)
            number = number - (1 << 32) if number >= 1 << 31 else number
            if self._listener is not None:
                self._listener(number, now)
            with self._lock:
                self._frames += 1
                if not self._sequence.accept(number):
                    self._repeated += 1  # frozen, replayed or out of sequence: no news, the sample ages
                    return
                if not body.tracking_valid:
                    self._invalid += 1
                    return
                self._w = planar_head_pose(np.array(body.pos), np.array(body.rot), self.config.up_axis,
                                           np.array(self.config.offset))
                self._frame = number
                self._timestamp = frame.suffix.timestamp
                self._received = now
            return

    # --- the in-process feed -------------------------------------------------------------------
    def attach_in_process(self) -> MocapSource:
        """Receive datagrams handed to :meth:`feed` with sender :data:`IN_PROCESS` (lockstep runs)."""
        self.server_address = IN_PROCESS
        return self

    # --- output ------------------------------------------------------------------------------
    def latest(self) -> MocapSample:
        now = self.clock.now()
        with self._lock:
            age = now - self._received
            return MocapSample(
                None if self._w is None else self._w.copy(), self._frame, self._timestamp, self._received, age,
                self._w is None or age > self.config.stale_after, self._frames, self._invalid, self.rejected,
            )

    def body(self, rigid_body_id: int) -> BodyPosition | None:
        """The latest tracked floor position of another rigid body of the stream, None if never seen."""
        with self._lock:
            return self._others.get(rigid_body_id)

    @property
    def sequence(self) -> FrameSequence:
        return self._sequence

    @property
    def endpoint(self) -> tuple[str, int] | None:
        """The local (address, port) the server sends replies and unicast frames to."""
        if self._command is None:
            return None
        host, port = self._command.getsockname()[:2]
        return str(host), int(port)
