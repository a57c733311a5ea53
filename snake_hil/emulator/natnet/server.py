"""A NatNet server that streams the snake's head as one rigid body, like OptiTrack Motive.

Sockets: command (default 1510) and data, bound to 127.0.0.1 unless configured otherwise; the
data port (default 1511) is the one SERVERINFO announces. Unicast: a client's NAT_CONNECT
registers the datagram's source endpoint; SERVERINFO and command replies go there from the
command socket, and frames go, from the data socket, to (``unicast_to``):

- ``command``: the NAT_CONNECT endpoint -- where natnet 0.3.0, OptiTrack's SDK 4.x Python sample
  and PacketClient (frames on their command socket) and libNatNet 4.4 (one socket) read them. The
  data socket is bound to the data port, as Motive's is: libNatNet takes a frame only from the
  announced port. A client that binds the data port itself cannot then start on this host;
- ``data``: the client's host at the data port -- where clients that bind the announced port
  (libmotioncapture's unicast mode, jeguzzi/natnet_py, older Python samples) read them;
- ``both`` (the default): each frame to both. The data socket then takes an ephemeral port, so
  that a data-port client on the same host can bind the data port; frames come from that port,
  not the announced one, which libNatNet refuses (use ``command`` for it) and MocapSource takes
  only with ``frame_port = "first"``.

A client host's data port that refuses frames is tried again after ``DATA_PORT_RETRY``; one that
takes them keeps that host's clients that never sent a keepalive from expiring.

A data port of 0 announces the data socket's own ephemeral port and sends frames to the NAT_CONNECT
endpoints only. Multicast: frames go to the group at the data port on the loopback interface (TTL
1). No frame is sent before a handshake: in multicast, streaming starts with the first NAT_CONNECT.

Client table (unicast): any datagram from a registered endpoint (keepalive, request, even a
malformed one) refreshes it; a client not heard from for ``client_timeout`` seconds is forgotten
(natnet clients send keepalives constantly, the controller's MocapSource once a second); at most
``max_clients`` are kept, a new one evicting the client heard from least recently; and a client
whose port is closed (ICMP port unreachable, which loopback answers at once) is dropped as soon
as the error comes back -- the endpoint that refused only: with ``both``, a client that sent
NAT_CONNECT from a short-lived socket and reads on the data port (a common C++ client pattern)
keeps its frames there; it is dropped when its data port refuses them too. On Linux the error is
read from the socket's error queue (``IP_RECVERR``), which names the datagram's destination: the
kernel reports it on whichever send or receive comes next, usually one addressed to another
client, so the failing call alone would blame the wrong one. Elsewhere an unreachable client is
left to ``client_timeout``. In multicast the table only records who asked (bounded, never expired:
multicast clients send no keepalives), and streaming to the group, once started, goes on.

Realism (each configurable, seeded): frame rate; latency = OptiTrack's camera latency at that
rate plus software time (frames are sampled at mid-exposure and sent that much later, with
consistent high-resolution stamps); Gaussian position and yaw noise; random dropouts and scripted
ones (tracking-valid cleared, last pose held); Y-up or Z-up; a rigid-body pivot offset from the
head tip. Requests: FrameRate, UnitsToMillimeters, CurrentMode; others -> UNRECOGNIZED.
Keepalives are ignored, echo requests answered; malformed datagrams are counted and dropped.
A second rigid body can be streamed beside the head: a pointer the operator moves, scripted along a
path (:class:`~snake_hil.emulator.natnet.sources.ScriptedPointer`; ``[reference] live_source =
"natnet"``). Not modelled: markers, skeletons, more rigid bodies, Motive's discovery broadcast.
"""

from __future__ import annotations

import errno
import logging
import math
import select
import socket
import struct
import sys
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from snake_hil.clock import Clock, WallClock
from snake_hil.config import ConfigError, require_choice, require_positive
from snake_hil.emulator.natnet.sources import ScriptedPointer
from snake_hil.model.frames import UP_AXES, pivot_from_tip, quat_multiply, to_stream, yaw_quaternion
from snake_hil.model.geometry import FloatArray
from snake_hil.wire import natnet

log = logging.getLogger(__name__)

#: a pose source: time [s] -> (head tip position (3,), orientation (x, y, z, w)) in the world (z up)
PoseSource = Callable[[float], tuple[FloatArray, FloatArray]]

CLOCK_FREQUENCY = 10_000_000  # high-resolution ticks per second
#: where unicast frames go: the NAT_CONNECT endpoint, the client host's data port, or both
UNICAST_TARGETS = ("command", "data", "both")
#: a data port that refused a frame (nobody bound there) is tried again after this long [s]
DATA_PORT_RETRY = 1.0

# Linux extended socket errors (ip(7)): IP_RECVERR queues ICMP errors with the destination of the
# datagram that caused them; Python 3.11 names MSG_ERRQUEUE but not IP_RECVERR (11 on Linux)
_IP_RECVERR: int | None = getattr(socket, "IP_RECVERR", 11 if sys.platform.startswith("linux") else None)
_MSG_ERRQUEUE: int = getattr(socket, "MSG_ERRQUEUE", 0)
_MSG_DONTWAIT: int = getattr(socket, "MSG_DONTWAIT", 0)
#: struct sock_extended_err: ee_errno, ee_origin, ee_type, ee_code, ee_pad, ee_info, ee_data
_SOCK_EXTENDED_ERR = struct.Struct("=IBBBBII")
#: errors an ICMP message for an earlier datagram can raise on a later, unrelated call
_ASYNC_ERRORS = frozenset({errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH})


def camera_latency(rate: float) -> float:
    """OptiTrack's camera latency at a frame rate (latency-measurements table)."""
    if rate <= 180:
        return 5.56e-3
    if rate <= 240:
        return 4.17e-3
    if rate <= 360:
        return 2.78e-3
    if rate <= 500:
        return 2.0e-3
    return 1.0e-3


@dataclass(frozen=True)
class MocapConfig:
    """The emulated Motive host and its measurement quality."""

    host: str = "127.0.0.1"
    command_port: int = natnet.COMMAND_PORT
    data_port: int = natnet.DATA_PORT
    multicast: bool = False
    multicast_group: str = natnet.MULTICAST_GROUP
    #: unicast frames go to each client's NAT_CONNECT endpoint, its host's data port, or both
    unicast_to: str = "both"
    version: str = "4.0"
    #: frames per second
    rate: float = 120.0
    #: capture to transmission [s]; unset = camera latency at the rate + 1 ms software
    latency: float | None = None
    #: frame-to-frame variation of that latency: a half-normal sigma, drawn per frame [s]
    jitter: float = 0.0
    #: Gaussian noise: position sigma [m], yaw sigma [rad]
    position_noise: float = 5e-5
    yaw_noise: float = math.radians(0.05)
    #: probability that a frame is a dropout (tracking valid cleared, last pose held)
    dropout_probability: float = 0.0
    up_axis: str = "y"
    #: rigid-body pivot in the head link's frame (x forward, y left, z up) [m]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rigid_body_id: int = 1
    rigid_body_name: str = "snake_head"
    seed: int = 0
    #: unicast: forget a client that sent no datagram at all for this long [s]
    client_timeout: float = 10.0
    #: clients kept at once; a new one evicts the client heard from least recently
    max_clients: int = 32

    def __post_init__(self) -> None:
        require_positive(self, "rate", "client_timeout")
        if isinstance(self.max_clients, bool) or not isinstance(self.max_clients, int) or self.max_clients < 1:
            raise ConfigError("max_clients", self.max_clients, "must be an integer >= 1")
        require_choice(self, "up_axis", UP_AXES)
        require_choice(self, "unicast_to", UNICAST_TARGETS)
        try:
            natnet.parse_version(self.version)
        except ValueError as err:
            raise ConfigError("version", self.version, str(err)) from None
        for name in ("position_noise", "yaw_noise"):
            if getattr(self, name) < 0:
                raise ConfigError(name, getattr(self, name), "must be >= 0")
        if not 0 <= self.dropout_probability < 1:
            raise ConfigError("dropout_probability", self.dropout_probability, "must be in [0, 1)")
        if self.latency is not None and self.latency < 0:
            raise ConfigError("latency", self.latency, "must be >= 0")
        if not 0 <= self.jitter <= 0.05:
            raise ConfigError("jitter", self.jitter, "must be in [0, 0.05] s")

    @property
    def protocol_version(self) -> tuple[int, int]:
        return natnet.parse_version(self.version)

    @property
    def total_latency(self) -> float:
        return self.latency if self.latency is not None else camera_latency(self.rate) + 1e-3


@dataclass
class _Pending:
    send_time: float
    packet: bytes


@dataclass
class ServerStats:
    frames_sent: int = 0
    malformed: int = 0
    keepalives: int = 0
    requests: int = 0
    #: the endpoints frames go to now (unicast), or that asked for the stream (multicast), sorted
    clients: list[tuple[str, int]] = field(default_factory=list)
    #: most clients in the table at once
    peak_clients: int = 0
    #: clients forgotten: silent for client_timeout / pushed out of a full table / port closed
    clients_expired: int = 0
    clients_evicted: int = 0
    clients_refused: int = 0
    #: datagrams the last frame was sent as (one per unicast client, or one to the group)
    frame_targets: int = 0


class NatNetServer:
    """Streams the head pose from ``pose_source`` until stopped; thread-safe handle methods."""

    def __init__(self, config: MocapConfig, pose_source: PoseSource, clock: Clock | None = None,
                 pointer: ScriptedPointer | None = None) -> None:
        """``pointer``: a second rigid body streamed in every frame (a pointer the operator moves,
        scripted: :class:`~snake_hil.emulator.natnet.sources.ScriptedPointer`)."""
        self.config = config
        self.pose_source = pose_source
        self.pointer = pointer
        self.clock = clock or WallClock()
        self.version = config.protocol_version
        self.stats = ServerStats()
        self.maker = FrameMaker(config, self.clock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        #: client endpoint -> clock time it was last heard from
        self._clients: dict[tuple[str, int], float] = {}
        #: clients whose NAT_CONNECT endpoint refused a frame while their host's data port may still
        #: take them (unicast_to = both): no frames to the endpoint, the client kept
        self._closed_endpoints: dict[tuple[str, int], float] = {}  # -> when it refused
        self._pending: deque[_Pending] = deque()
        self._start = 0.0
        #: clock time at which each recent frame's pose was sampled (mid-exposure), by frame number
        self.capture_times: dict[int, float] = {}
        self.command = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.data = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.command.bind((config.host, config.command_port))
            self.data.bind((config.host, config.data_port if self._data_socket_on_data_port else 0))
        except OSError:
            self.command.close()
            self.data.close()
            raise
        if config.multicast:
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(config.host))
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        self._error_queue = all(_enable_error_queue(sock) for sock in (self.command, self.data))
        #: client hosts whose data port refused a frame -> when (tried again after DATA_PORT_RETRY)
        self._refused_data_ports: dict[str, float] = {}
        #: clients that sent keepalives: they prove they are alive themselves
        self._keepalive_senders: set[tuple[str, int]] = set()

    @property
    def _data_socket_on_data_port(self) -> bool:
        """Unicast to the command endpoints only: the data socket sits on the data port, as Motive's."""
        return not self.config.multicast and self.config.unicast_to == "command"

    @property
    def _to_data_ports(self) -> bool:
        cfg = self.config
        return not cfg.multicast and cfg.unicast_to != "command" and cfg.data_port != 0

    @property
    def _to_endpoints(self) -> bool:
        return self.config.unicast_to != "data" or self.config.data_port == 0

    # --- lifecycle ---------------------------------------------------------------------------
    @property
    def command_port(self) -> int:
        return int(self.command.getsockname()[1])

    @property
    def data_port(self) -> int:
        """The data port SERVERINFO announces: the configured one (the multicast port, the port a
        data-port client binds), or the data socket's own when configured as 0."""
        return self.config.data_port or int(self.data.getsockname()[1])

    @property
    def data_source_port(self) -> int:
        """The port frames come from (the data socket's)."""
        return int(self.data.getsockname()[1])

    def start(self) -> NatNetServer:
        self._start = self.clock.now()
        self._thread = threading.Thread(target=self._serve, name="natnet-server", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self.command.close()
        self.data.close()

    def __enter__(self) -> NatNetServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- handle for tests and fault injection ---------------------------------------------------
    def drop_frames(self, count: int) -> None:
        """The next ``count`` frames report the body as not tracked (last pose held)."""
        self.maker.drop_frames(count)

    def set_tracking(self, valid: bool) -> None:
        """Lose (False) or regain (True) the rigid body until told otherwise."""
        self.maker.set_tracking(valid)

    def set_noise(self, position: float, yaw: float) -> None:
        self.maker.set_noise(position, yaw)

    # --- serving ---------------------------------------------------------------------------
    def _serve(self) -> None:
        period = 1.0 / self.config.rate
        next_capture = self._start
        while not self._stop.is_set():
            now = self.clock.now()
            wait = next_capture - now
            if self._pending:
                wait = min(wait, self._pending[0].send_time - now)
            try:
                ready, _, _ = select.select([self.command, self.data], [], [], max(0.0, min(wait, 0.05)))
            except (OSError, ValueError):
                return
            for sock in ready:
                self._receive(sock)
            now = self.clock.now()
            self._expire(now)
            if now >= next_capture:
                if self._streaming():
                    self._capture(next_capture)
                next_capture += period
                if now - next_capture > 10 * period:  # fell far behind (paused): resynchronise
                    next_capture = now
            while self._pending and self._pending[0].send_time <= self.clock.now():
                self._send_frame(self._pending.popleft().packet)

    def _streaming(self) -> bool:
        return bool(self._clients)

    # --- client table ------------------------------------------------------------------------
    def _publish_clients(self) -> None:
        self.stats.clients = sorted(self._clients)
        self.stats.peak_clients = max(self.stats.peak_clients, len(self._clients))

    def _register(self, address: tuple[str, int]) -> None:
        """A NAT_CONNECT: (re)register the endpoint, evicting the least recent one if full."""
        if address not in self._clients:
            if len(self._clients) >= self.config.max_clients:
                oldest = min(self._clients, key=self._clients.__getitem__)
                del self._clients[oldest]
                self.stats.clients_evicted += 1
                log.info("natnet server: client table full (%d); forgot %s, heard from least recently",
                         self.config.max_clients, oldest)
            log.debug("natnet server: client %s connected", address)
        self._clients[address] = self.clock.now()
        self._publish_clients()

    def _forget(self, address: tuple[str, int], why: str) -> None:
        self._keepalive_senders.discard(address)
        self._closed_endpoints.pop(address, None)
        if self._clients.pop(address, None) is not None:
            log.info("natnet server: forgot client %s (%s)", address, why)
            self._publish_clients()

    def _expire(self, now: float) -> None:
        """Forget unicast clients silent for longer than client_timeout."""
        if self.config.multicast or not self._clients:
            return
        limit = now - self.config.client_timeout
        for address in [a for a, heard in self._clients.items() if heard < limit]:
            self.stats.clients_expired += 1
            self._forget(address, f"silent for more than {self.config.client_timeout:g} s")

    def _read_errors(self, sock: socket.socket) -> set[tuple[str, int]]:
        """Drain the socket's error queue: the destinations that failed (a closed port drops the client)."""
        failed: set[tuple[str, int]] = set()
        if not self._error_queue:
            return failed
        while True:
            try:
                _data, ancillary, _flags, address = sock.recvmsg(1, 512, _MSG_ERRQUEUE | _MSG_DONTWAIT)
            except OSError:  # BlockingIOError: the queue is empty
                return failed
            for level, kind, payload in ancillary:
                if level != socket.IPPROTO_IP or kind != _IP_RECVERR or len(payload) < _SOCK_EXTENDED_ERR.size:
                    continue
                code = _SOCK_EXTENDED_ERR.unpack_from(payload)[0]
                endpoint = (str(address[0]), int(address[1]))
                failed.add(endpoint)
                if self._to_data_ports and endpoint[1] == self.config.data_port and endpoint not in self._clients:
                    # nobody binds the data port there (yet), or the host cannot be reached; a client
                    # there whose own endpoint is closed too has nowhere left to read frames
                    self._refused_data_ports[endpoint[0]] = self.clock.now()
                    # (one that closed within DATA_PORT_RETRY may be binding the data port right now)
                    now = self.clock.now()
                    for closed in [a for a, at in self._closed_endpoints.items()
                                   if a[0] == endpoint[0] and now - at >= DATA_PORT_RETRY]:
                        self.stats.clients_refused += 1
                        self._forget(closed, "its port and its host's data port are closed")
                    continue
                if code != errno.ECONNREFUSED:  # host/network unreachable may pass: left to client_timeout
                    log.debug("natnet server: %s for a datagram to %s", errno.errorcode.get(code, code), endpoint)
                elif not self.config.multicast and endpoint in self._clients:
                    if self._to_data_ports:  # its host's data port may still be read: that endpoint only
                        if endpoint not in self._closed_endpoints:
                            self._closed_endpoints[endpoint] = self.clock.now()
                            log.info("natnet server: client %s's port is closed; frames go on to its host's data "
                                     "port", endpoint)
                        continue
                    self.stats.clients_refused += 1
                    self._forget(endpoint, "its port is closed")

    def _send_to(self, sock: socket.socket, packet: bytes, target: tuple[str, int]) -> bool:
        """sendto, surviving an ICMP error reported for an earlier datagram; True if sent."""
        for _attempt in range(3):
            try:
                sock.sendto(packet, target)
                return True
            except OSError as err:
                if not (self._error_queue and err.errno in _ASYNC_ERRORS):
                    log.warning("natnet server: cannot send to %s: %s", target, err)
                    return False
                # most likely an ICMP error for an earlier datagram (to another client) surfaced
                # here, and ours was not sent: learn whose it was from the error queue, then retry
                if target in self._read_errors(sock):
                    return False
        log.debug("natnet server: repeated errors while sending to %s; datagram dropped", target)
        return False

    # --- datagrams ---------------------------------------------------------------------------
    def _receive(self, sock: socket.socket) -> None:
        self._read_errors(sock)  # an error queue makes the socket readable: always drain it first
        try:
            data, address = sock.recvfrom(65536, _MSG_DONTWAIT)
        except OSError:
            return
        if address in self._clients:  # any datagram from a client is a sign of life
            self._clients[address] = self.clock.now()
            self._closed_endpoints.pop(address, None)  # its port is open again
        try:
            self._handle(sock, data, address)
        except Exception:  # a malformed datagram must never stop the server
            self.stats.malformed += 1
            log.exception("natnet server: error handling a datagram from %s", address)

    def _reply(self, packet: bytes, address: tuple[str, int]) -> None:
        self._send_to(self.command, packet, address)

    def _handle(self, sock: socket.socket, data: bytes, address: tuple[str, int]) -> None:
        parsed = natnet.parse_header(data)
        if parsed is None:
            self.stats.malformed += 1
            return
        message, payload = parsed
        if message == natnet.Message.KEEPALIVE:
            self.stats.keepalives += 1
            if address in self._clients:
                self._keepalive_senders.add(address)
            return
        self.stats.requests += 1
        if message == natnet.Message.CONNECT:
            self._register(address)
            self._reply(natnet.server_info(self.version, CLOCK_FREQUENCY, self.data_port, self.config.multicast,
                                           self.config.multicast_group), address)
        elif message == natnet.Message.DISCONNECT:
            self._forget(address, "disconnected")
        elif message == natnet.Message.REQUEST_MODELDEF:
            bodies = [natnet.RigidBodyDefinition(self.config.rigid_body_id, self.config.rigid_body_name)]
            if self.pointer is not None:
                bodies.append(natnet.RigidBodyDefinition(self.pointer.rigid_body_id, self.pointer.name))
            self._reply(natnet.model_definitions(self.version, tuple(bodies)), address)
        elif message == natnet.Message.REQUEST:
            self._reply(self._answer(natnet.command_string(payload)), address)
        elif message == natnet.Message.ECHOREQUEST:
            self._reply(natnet.echo_response(payload, _ticks(self.clock.now())), address)
        else:
            self.stats.malformed += 1  # unknown or server-side message IDs are not requests

    def _answer(self, command: str) -> bytes:
        name = command.split(",", 1)[0].strip().lower()
        if name == "framerate":
            return natnet.response(float(self.config.rate))
        if name == "unitstomillimeters":
            return natnet.response(1000.0)
        if name == "currentmode":
            return natnet.response(0)  # live
        return natnet.unrecognized()

    def _capture(self, capture_time: float) -> None:
        tip, quaternion = self.pose_source(capture_time - self._start)
        others = self.pointer.bodies(capture_time - self._start) if self.pointer is not None else ()
        packet, number = self.maker.make(tip, quaternion, capture_time, others)
        self.capture_times.setdefault(number, capture_time)
        self.capture_times.pop(number - 100_000, None)
        self._pending.append(_Pending(capture_time + self.maker.delay() + self.maker.extra_latency, packet))

    def _send_frame(self, packet: bytes) -> None:
        cfg = self.config
        if cfg.multicast:
            sent = int(self._send_to(self.data, packet, (cfg.multicast_group, cfg.data_port)))
        else:  # a client found dead while sending this frame is skipped
            sent = 0
            if self._to_endpoints:
                sent += sum(self._send_to(self.data, packet, target) for target in list(self._clients)
                            if target in self._clients and target not in self._closed_endpoints)
            if self._to_data_ports:
                sent += self._send_to_data_ports(packet)
        self.stats.frame_targets = sent
        self.stats.frames_sent += 1


    def _send_to_data_ports(self, packet: bytes) -> int:
        """A frame to the data port of every client host (once per host, not where that port is itself
        a client's endpoint), but to a host whose port refused one within DATA_PORT_RETRY. A host
        whose data port takes frames keeps its clients that never sent a keepalive alive: data-port
        clients such as libmotioncapture send none (on loopback a closed port refuses at once,
        elsewhere only if the host answers with ICMP)."""
        now = self.clock.now()
        port = self.config.data_port
        reached: list[str] = []
        for host in sorted({address[0] for address in self._clients}):
            refused = self._refused_data_ports.get(host)
            if (refused is not None and now - refused < DATA_PORT_RETRY) or (host, port) in self._clients:
                continue
            self._refused_data_ports.pop(host, None)
            if self._send_to(self.data, packet, (host, port)):
                reached.append(host)
        if reached:
            self._read_errors(self.data)  # a refusal of these datagrams is queued by now on loopback
        alive = {host for host in reached if host not in self._refused_data_ports}
        for address in self._clients:
            if address[0] in alive and address not in self._keepalive_senders:
                self._clients[address] = now
        return len(alive)


class FrameMaker:
    """Turns head poses into NAT_FRAMEOFDATA datagrams: noise, dropouts, held pose, axes, stamps.

    Shared by the UDP server and the in-process frame feed of lockstep runs
    (:class:`~snake_hil.emulator.natnet.feed.InProcessFrameFeed`), which hands the same datagrams
    to the controller's mocap source instead of sending them.
    """

    def __init__(self, config: MocapConfig, clock: Clock) -> None:
        self.config = config
        self.clock = clock
        self.version = config.protocol_version
        self._rng = np.random.default_rng(config.seed)
        self._lock = threading.Lock()
        self._scripted_drops = 0
        self._forced_invalid = False
        self._held: tuple[FloatArray, FloatArray] | None = None
        self.frame = 0
        #: fault hooks: repeat the last datagram as it was (frozen stream), extra transmission delay [s]
        self.frozen = False
        self.extra_latency = 0.0
        self._last_packet: tuple[bytes, int] | None = None
        self._jitter_rng = np.random.default_rng([config.seed, 1])  # its own stream: noise draws unchanged

    def delay(self) -> float:
        """Capture to transmission of the next frame [s]: the configured latency and a draw of its jitter
        (a fault's ``extra_latency`` comes on top)."""
        jitter = abs(float(self._jitter_rng.normal(0.0, self.config.jitter))) if self.config.jitter else 0.0
        return self.config.total_latency + jitter

    def drop_frames(self, count: int) -> None:
        with self._lock:
            self._scripted_drops += count

    def set_tracking(self, valid: bool) -> None:
        with self._lock:
            self._forced_invalid = not valid

    def set_noise(self, position: float, yaw: float) -> None:
        with self._lock:
            self.config = _replace(self.config, position_noise=position, yaw_noise=yaw)

    def make(self, tip: FloatArray, quaternion: FloatArray, capture_time: float,
             others: tuple[tuple[int, FloatArray, FloatArray], ...] = ()) -> tuple[bytes, int]:
        """The datagram for a pose sampled at ``capture_time`` and its frame number. ``others``: more
        rigid bodies in the same frame, (ID, position, quaternion) in the world (a pointer; they get
        the same position noise, no dropouts)."""
        if self.frozen and self._last_packet is not None:
            return self._last_packet
        with self._lock:
            cfg = self.config
            drop = self._forced_invalid or self._scripted_drops > 0 or self._rng.random() < cfg.dropout_probability
            if self._scripted_drops > 0:
                self._scripted_drops -= 1
        if drop and self._held is not None:
            position, q = self._held
            valid = False
        else:
            noise = np.array([0.0, 0.0, 0.0, 1.0])
            if cfg.yaw_noise:
                noise = yaw_quaternion(float(self._rng.normal(0.0, cfg.yaw_noise)))
            q = quat_multiply(noise, np.asarray(quaternion, dtype=float))
            pivot = pivot_from_tip(np.asarray(tip, dtype=float), q, np.asarray(cfg.offset, dtype=float))
            position = pivot + self._rng.normal(0.0, cfg.position_noise, 3) if cfg.position_noise else pivot
            valid = not drop
            if valid:
                self._held = (position, q)
        stream_position, stream_quaternion = to_stream(position, q, cfg.up_axis)
        body = natnet.RigidBodySample(cfg.rigid_body_id, tuple(float(v) for v in stream_position),  # type: ignore[arg-type]
                                      tuple(float(v) for v in stream_quaternion), tracking_valid=valid)  # type: ignore[arg-type]
        bodies = [body]
        for number_id, other_position, other_quaternion in others:
            noisy = np.asarray(other_position, dtype=float)
            if cfg.position_noise:
                noisy = noisy + self._rng.normal(0.0, cfg.position_noise, 3)
            p_stream, q_stream = to_stream(noisy, np.asarray(other_quaternion, dtype=float), cfg.up_axis)
            bodies.append(natnet.RigidBodySample(number_id, tuple(float(v) for v in p_stream),  # type: ignore[arg-type]
                                                 tuple(float(v) for v in q_stream)))  # type: ignore[arg-type]
        stamps = natnet.FrameStamps(
            timestamp=self.frame / cfg.rate,
            mid_exposure=_ticks(capture_time),
            data_received=_ticks(capture_time + camera_latency(cfg.rate)),
            transmit=_ticks(capture_time + cfg.total_latency),
        )
        number = self.frame
        self.frame += 1
        self._last_packet = (natnet.frame_of_data(self.version, number, tuple(bodies), stamps), number)
        return self._last_packet


def _enable_error_queue(sock: socket.socket) -> bool:
    """Ask for ICMP errors with the datagram's destination (Linux IP_RECVERR); False if unavailable."""
    if _IP_RECVERR is None or not _MSG_ERRQUEUE:
        return False
    try:
        sock.setsockopt(socket.IPPROTO_IP, _IP_RECVERR, 1)
    except OSError:
        return False
    return True


def _ticks(t: float) -> int:
    return max(0, round(t * CLOCK_FREQUENCY))


def _replace(config: MocapConfig, **changes: object) -> MocapConfig:
    import dataclasses

    return dataclasses.replace(config, **changes)  # type: ignore[arg-type]


