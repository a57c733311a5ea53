"""pytest plugin (entry point ``pytest11``): the emulated robot, or the real one, for protocol tests.

Fixtures that are the emulator by default and the lab's robot when the environment names it --
the same test checks both (a test that gets the robot is marked ``hardware``: with
``SNAKE_HIL_PORT`` set, a ``hil_session`` test too, whose sessions run on the robot unless it
names another mode):

- ``dxl_port``: a port path -- an emulated chain's pty, or ``SNAKE_HIL_PORT`` (e.g. /dev/ttyUSB0).
- ``dxl_wiring``: the chain the port should hold -- ``SNAKE_HIL_BUS`` (a wiring file, e.g.
  bus/mx64r_n6.toml) or the emulated chain's wiring. ``SNAKE_HIL_BUS`` without ``SNAKE_HIL_PORT``:
  that wiring's chain, emulated.
- ``natnet_host``: ``(address, command port)`` of a NatNet host -- an emulated Motive on loopback,
  or ``SNAKE_HIL_MOCAP`` (``host[:port]``, e.g. 192.168.1.10:1510), which must answer a NAT_CONNECT
  (the test fails naming it otherwise).

A wiring file that does not load, or a ``SNAKE_HIL_MOCAP`` that is not ``host[:port]``, stops
pytest before any test (a usage error naming the variable and the file).

Fixtures of the emulator only (they reach into the devices, which a real robot does not allow):

- ``dxl_bus``: an :class:`~snake_hil.emulator.dynamixel.bus.EmulatedBus` served on a fresh pty,
  always torn down. ``dxl_bus.port`` is the path to open with ``dynamixel_sdk.PortHandler``;
  ``dxl_bus.read_register(id, "Goal Velocity")``, ``dxl_bus.set_silent(id)`` and
  ``dxl_bus.raise_hardware_error(id, bits)`` reach into the servos.
- ``natnet_server``: an emulated Motive host streaming a scripted head pose on loopback
  (ephemeral ports). ``natnet_server.command_port`` / ``.data_port`` for the client;
  ``natnet_server.pose.set_pose((x, y, theta))``, ``.drop_frames(n)``, ``.set_tracking(False)``,
  ``.set_noise(position, yaw)``. Configure with ``@pytest.mark.snake_hil_mocap(rate=240, version="4.1")``.

CAN (CiA 402 drives over CANopen):

- ``canopen_bus``: emulated drives (ideal servos) on a python-can virtual bus of the test's own,
  always stopped. ``canopen_bus.url`` (``virtual:<channel>``) and ``.channel`` for the client;
  ``canopen_bus.wiring`` (its CANopen wiring, on that channel), ``.eds`` (the drives' EDS, for
  ``canopen.Network().add_node``), ``.drives`` (the emulated chain: ``.drive(node)``,
  ``.set_silent(node)``, ``.raise_fault(node, code)``) and ``.servos`` (node -> ideal servo).
  Choose the wiring with ``@pytest.mark.snake_hil_can(wiring="bus/sim8_canopen.toml")``.
- ``can_url``: ``interface:channel`` of a CAN bus with drives on it -- ``SNAKE_HIL_CAN`` (e.g.
  ``socketcan:can0``; the wiring from ``SNAKE_HIL_BUS``), else ``canopen_bus``'s.

Scenario scripts (:mod:`snake_hil.api.sessions`):

- ``hil_session``: opens sessions, ``s = hil_session("scenarios/paper_n6_case2.toml", duration=5)``
  (any :func:`snake_hil.session` option; lockstep by default, the run folder under the test's own
  temporary directory; with ``SNAKE_HIL_PORT`` set, ``robot`` mode against it, ``SNAKE_HIL_MOCAP``
  (a robot session refuses to start without it) and ``SNAKE_HIL_BUS``). Every session is closed
  after the test (the safe stop), and a
  measurement or expectation that failed fails the test, naming it with its value and limits.

Choose the emulated chain with ``@pytest.mark.snake_hil_bus(wiring="bus/sim8.toml")`` or
``@pytest.mark.snake_hil_bus(n=8, protocol=1, timing=False)``; the default is the n = 6 chain by
convention (the same as ``bus/sim6.toml``: Protocol 2.0, 1 Mbps, bus timing on).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.chain import TimingModel
from snake_hil.wire.wiring import BusWiring, default_wiring, load_wiring

PORT_VARIABLE, BUS_VARIABLE, MOCAP_VARIABLE = "SNAKE_HIL_PORT", "SNAKE_HIL_BUS", "SNAKE_HIL_MOCAP"
CAN_VARIABLE = "SNAKE_HIL_CAN"


def _environment_problem() -> str | None:
    """What is wrong with the lab's settings in the environment, before any test runs (None: nothing):
    a wiring file that does not load, a mocap address that is not ``host[:port]``."""
    wiring_file = os.environ.get(BUS_VARIABLE)
    if wiring_file:
        from snake_hil.wire.wiring import load_any_wiring

        try:
            load_any_wiring(wiring_file)
        except (ValueError, OSError) as err:  # a WiringError is a ValueError; it names the file's problem
            return f"{BUS_VARIABLE}: {err}"  # the error names the file
    mocap = os.environ.get(MOCAP_VARIABLE)
    if mocap:
        host, _, port = mocap.partition(":")
        if not host or (port and not (port.isdigit() and 1 <= int(port) <= 65535)):
            return f"{MOCAP_VARIABLE}={mocap}: must be host[:port] (e.g. 192.168.1.10:1510)"
    return None


def pytest_configure(config: pytest.Config) -> None:
    problem = _environment_problem()
    if problem is not None:
        raise pytest.UsageError(problem)
    config.addinivalue_line(
        "markers", "snake_hil_bus(wiring=None, n=6, protocol=2, timing=True): emulated Dynamixel chain for dxl_bus"
    )
    config.addinivalue_line("markers", "hardware: runs against the lab's robot (SNAKE_HIL_PORT / SNAKE_HIL_MOCAP), "
                                       "or needs it and is skipped without it")
    config.addinivalue_line("markers", "snake_hil_mocap(**MocapConfig fields, path='static'): emulated NatNet server")
    config.addinivalue_line("markers", "snake_hil_can(wiring='bus/sim6_canopen.toml'): emulated CiA 402 drives")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Tests that get the lab's robot from the environment are ``hardware`` (``-m hardware`` picks them)."""
    real = {"dxl_port": os.environ.get(PORT_VARIABLE), "dxl_wiring": os.environ.get(PORT_VARIABLE),
            "natnet_host": os.environ.get(MOCAP_VARIABLE), "can_url": os.environ.get(CAN_VARIABLE),
            "hil_session": os.environ.get(PORT_VARIABLE)}
    for item in items:
        if any(real.get(name) for name in getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.hardware)


#: the interpreter lock's hand-over while an emulated chain serves from a thread of the test's process
#: [s] (Python's default is 5 ms)
QUICK_SWITCH_INTERVAL = 0.0005


@contextlib.contextmanager
def _quick_handoff() -> Iterator[None]:
    """The interpreter lock handed over every 0.5 ms while an emulated chain is served from this
    process: the SDK's ``PortHandler`` polls its port holding the lock, and on a loaded machine the
    chain's thread waited for it past the SDK's packet timeout ("There is no status packet!").
    Separate processes, as in a real HIL run or on the robot, do not share it."""
    kept = sys.getswitchinterval()
    sys.setswitchinterval(min(kept, QUICK_SWITCH_INTERVAL))
    try:
        yield
    finally:
        sys.setswitchinterval(kept)


#: how long an emulated chain has to answer its first PING before a test gets it [s]
SERVING_TIMEOUT = 30.0


def _serving(devices: Any) -> Any:
    """The devices once their first servo answered a PING from outside (as the plant process waits
    before its ready line): a loaded machine's first exchange with a chain just started -- its
    thread, its first packet -- is the slowest, and a test of the protocol must not be the one
    that waits it out."""
    import time

    deadline = time.monotonic() + SERVING_TIMEOUT
    while not devices.answers(devices.wiring.servos[0].id):
        if time.monotonic() > deadline:
            devices.stop()
            pytest.fail(f"the emulated chain on {devices.url} did not answer a PING within {SERVING_TIMEOUT:g} s")
        time.sleep(0.01)
    return devices


def _devices_for(request: pytest.FixtureRequest, wiring_file: str | None = None) -> Any:
    """The marked (or default) chain's devices on ideal servos, served on a pty (the devices'
    builder); ``wiring_file`` (``SNAKE_HIL_BUS`` without a port): that wiring's chain, emulated."""
    from snake_hil.emulator.devices import devices_for

    marker = request.node.get_closest_marker("snake_hil_bus")
    options = dict(marker.kwargs) if marker else {}
    wiring_path = options.pop("wiring", None) or wiring_file
    timing = options.pop("timing", True)
    wiring = load_wiring(wiring_path) if wiring_path else default_wiring(**options)
    return _serving(devices_for(wiring, {}, "local", timing=TimingModel(enabled=bool(timing))))


@pytest.fixture
def dxl_bus(request: pytest.FixtureRequest) -> Iterator[EmulatedBus]:
    """An emulated chain on a pty; stopped (thread joined, fds closed) after the test."""
    devices = _devices_for(request)
    try:
        with _quick_handoff():
            yield devices.emulated
    finally:
        devices.stop()


@pytest.fixture
def _robot_or_emulated_chain(request: pytest.FixtureRequest) -> Iterator[tuple[str, BusWiring]]:
    real = os.environ.get(PORT_VARIABLE)
    if real:
        wiring_file = os.environ.get(BUS_VARIABLE)
        if not wiring_file:
            pytest.fail(f"{PORT_VARIABLE}={real} needs {BUS_VARIABLE}=<wiring file> to know which servos to expect")
        yield real, load_wiring(wiring_file)
        return
    devices = _devices_for(request, _dynamixel_wiring_file())
    try:
        with _quick_handoff():
            yield devices.url, devices.wiring
    finally:
        devices.stop()


@pytest.fixture
def dxl_port(_robot_or_emulated_chain: tuple[str, BusWiring]) -> str:
    """A port path: ``SNAKE_HIL_PORT`` if set (the lab's chain), else an emulated chain's pty."""
    return _robot_or_emulated_chain[0]


@pytest.fixture
def dxl_wiring(_robot_or_emulated_chain: tuple[str, BusWiring]) -> BusWiring:
    """The servos ``dxl_port`` should hold: ``SNAKE_HIL_BUS``, or the emulated chain's wiring."""
    return _robot_or_emulated_chain[1]


@pytest.fixture
def natnet_server(request: pytest.FixtureRequest) -> Iterator[Any]:
    """An emulated NatNet server with a scripted pose; stopped (thread joined, sockets closed) after."""
    from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
    from snake_hil.emulator.natnet.sources import ScriptedPose

    marker = request.node.get_closest_marker("snake_hil_mocap")
    options = dict(marker.kwargs) if marker else {}
    path = options.pop("path", "static")
    pose = ScriptedPose(path)
    server = NatNetServer(MocapConfig(command_port=0, data_port=0, **options), pose).start()
    server.pose = pose  # type: ignore[attr-defined]
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def natnet_host(request: pytest.FixtureRequest) -> Iterator[tuple[str, int]]:
    """(address, command port) of a NatNet host: ``SNAKE_HIL_MOCAP`` if set, else an emulated one."""
    real = os.environ.get(MOCAP_VARIABLE)
    if real:
        host, _, port = real.partition(":")
        address = (host, int(port or 1510))
        if not _natnet_answers(address):
            pytest.fail(f"{MOCAP_VARIABLE}={real}: no NatNet server answered a NAT_CONNECT at {address[0]}:"
                        f"{address[1]} within {_ANSWER_WAIT:g} s (is Motive streaming, unicast, on that address?)")
        yield address
        return
    server = request.getfixturevalue("natnet_server")
    yield "127.0.0.1", server.command_port


def _dynamixel_wiring_file() -> str | None:
    """``SNAKE_HIL_BUS`` where it is a Dynamixel wiring (a CANopen one is ``can_url``'s)."""
    from snake_hil.wire.wiring import load_any_wiring

    wiring_file = os.environ.get(BUS_VARIABLE)
    return wiring_file if wiring_file and load_any_wiring(wiring_file).bus == "dynamixel" else None


#: how long the lab's NatNet host has to answer a NAT_CONNECT [s]
_ANSWER_WAIT = 2.0


def _natnet_answers(address: tuple[str, int]) -> bool:
    """Whether a NatNet server at ``address`` answers a NAT_CONNECT with its SERVERINFO."""
    import socket
    import time

    from snake_hil.wire import natnet

    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.connect(address)  # only its answers; a refusal shows as an error here
            probe.send(natnet.datagram(natnet.Message.CONNECT, b"Ping\x00"))
            deadline = time.monotonic() + _ANSWER_WAIT
            while (left := deadline - time.monotonic()) > 0:
                probe.settimeout(left)
                parsed = natnet.parse_header(probe.recv(65536))
                if parsed is not None and parsed[0] == natnet.Message.SERVERINFO:
                    return True
    except OSError:  # timeout, refused, unreachable, a name that does not resolve
        return False
    return False


@dataclass
class EmulatedCanopenBus:
    """What ``canopen_bus`` yields: the emulated drives and how to reach them."""

    channel: str
    wiring: Any  # CanWiring, on ``channel``
    drives: Any  # CanDriveChain
    servos: dict[int, Any]
    eds: str

    @property
    def url(self) -> str:
        return f"virtual:{self.channel}"


@pytest.fixture
def canopen_bus(request: pytest.FixtureRequest) -> Iterator[EmulatedCanopenBus]:
    """Emulated CiA 402 drives on ideal servos, on a python-can virtual bus of this test's own."""
    import dataclasses
    from importlib import resources

    from snake_hil.emulator.backend import IdealServo
    from snake_hil.emulator.devices import devices_for
    from snake_hil.ports import parse_can_url
    from snake_hil.wire.canopen.wiring import CanWiring, default_can_wiring
    from snake_hil.wire.wiring import load_any_wiring

    marker = request.node.get_closest_marker("snake_hil_can")
    path = marker.kwargs.get("wiring") if marker else None
    wiring = load_any_wiring(path) if path else default_can_wiring(6)
    if not isinstance(wiring, CanWiring):
        pytest.fail(f"snake_hil_can(wiring={path!r}) is not a CANopen wiring (bus = \"canopen\")")
    servos = {d.id: IdealServo() for d in wiring.servos}
    devices = devices_for(wiring, {d.joint: servos[d.id] for d in wiring.servos}, "local")
    try:
        _, channel, _ = parse_can_url(devices.url)
        wiring = dataclasses.replace(wiring, interface="virtual", channel=channel)
        eds = str(resources.files("snake_hil.wire.canopen").joinpath("drive.eds"))
        yield EmulatedCanopenBus(channel, wiring, devices.injector_targets()["drives"], servos, eds)
    finally:
        devices.stop()


@pytest.fixture
def can_url(request: pytest.FixtureRequest) -> Iterator[str]:
    """``interface:channel`` of a CAN bus with the robot's drives: ``SNAKE_HIL_CAN`` if set, else emulated."""
    real = os.environ.get(CAN_VARIABLE)
    if real:
        yield real
        return
    yield request.getfixturevalue("canopen_bus").url


#: the sessions a test opened through ``hil_session``
_SESSIONS = pytest.StashKey[list[Any]]()


@pytest.fixture
def hil_session(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Callable[..., Any]]:
    """Start sessions: ``hil_session(scenario, **options)`` -> a started :class:`snake_hil.Session`,
    closed after the test; its failed measurements fail the test (see the module docstring)."""
    from snake_hil.api.sessions import Session

    opened: list[Session] = []
    request.node.stash[_SESSIONS] = opened

    def start(scenario: Any, **options: Any) -> Session:
        real = os.environ.get(PORT_VARIABLE)
        if real and "mode" not in options:
            options = {"mode": "robot", "port": real, "mocap": os.environ.get(MOCAP_VARIABLE),
                       "bus": os.environ.get(BUS_VARIABLE), **options}
        options.setdefault("out", tmp_path / "runs")
        session = Session(scenario, **options)
        opened.append(session)
        return session.start()

    try:
        yield start
    finally:
        for session in opened:
            if session.started:
                session.close()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Generator[None, Any, Any]:
    """A test whose sessions recorded a failed measurement or expectation fails, naming each."""
    outcome = yield
    failed = [text for session in item.stash.get(_SESSIONS, []) for text in session.failures]
    if failed:
        pytest.fail("hil_session: " + "; ".join(failed), pytrace=False)
    return outcome
