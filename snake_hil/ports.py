"""Dynamixel ports by URL, in the manner of pyserial's ``serial_for_url``.

Every command that talks to a bus opens it here, by one string:

==============================  ==========================================================
``/dev/ttyUSB0``, ``/dev/pts/4``  a serial device (the SDK's ``PortHandler``, its reads blocking:
                                  :mod:`snake_hil.serial_port`), locked for this
                                  process: a second controller, a scan or Dynamixel Wizard on
                                  the same bus would interleave packets, so a port another
                                  process holds is refused as busy
``spy:<url>``                    any other port, with every byte written and read logged as hex
                                  (logger ``snake_hil.port.spy``, level INFO; ``snake-hil -v``)
``<scheme>:<rest>``              a scheme of :data:`SCHEME_HANDLERS` (``emulated:<wiring.toml>``:
                                  a chain in this process; ``inproc:<name>``: a live in-process
                                  chain), or one registered with :func:`register_scheme`
==============================  ==========================================================

A path (anything starting with ``/`` or ``.``, or without a ``scheme:`` prefix) is a device.
Shared by both sides, like the clock: the controller's chain client opens ports here. The
emulators' schemes are names of their modules, imported when a URL of theirs is opened (as
pyserial's URL handlers are), so a controller on a real port never loads emulator code.
"""

from __future__ import annotations

import contextlib
import fcntl
import importlib
import logging
import os
import re
import termios
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)
spy_log = logging.getLogger("snake_hil.port.spy")


class PortError(RuntimeError):
    """A port cannot be opened or used; the message names the port."""


class LinkPathError(ValueError):
    """The path asked for an emulated port's symlink holds something that must not be replaced
    (here, not in the emulator, so the command line can name it without loading emulator code)."""

    def __init__(self, path: Path, reason: str) -> None:
        super().__init__(f"{path}: {reason} (choose another link path)")
        self.path = path
        self.reason = reason


class PortBusyError(PortError):
    """Another process holds the port (a running controller, a scan, Dynamixel Wizard)."""


#: exceptions a serial port raises when its device vanishes or misbehaves (pyserial's
#: SerialException is an OSError; a pty whose other end closed raises termios.error)
PORT_FAILURES: tuple[type[BaseException], ...] = (OSError, termios.error)

#: ``factory(rest of the URL, baud) -> an unopened port`` (a dynamixel_sdk PortHandler or alike)
PortFactory = Callable[[str, int], Any]
_SCHEMES: dict[str, PortFactory] = {}
#: scheme -> ``"module:factory"``, imported on first use: the one place a transport is named
SCHEME_HANDLERS: dict[str, str] = {
    "emulated": "snake_hil.emulator.dynamixel.ports:emulated_port",
    "inproc": "snake_hil.emulator.dynamixel.ports:in_process_port",
}
_SCHEME = re.compile(r"([a-z][a-z0-9+.-]*):(.*)", re.DOTALL)


def register_scheme(scheme: str, factory: PortFactory) -> None:
    """Open URLs ``<scheme>:<rest>`` with ``factory`` (a transport: emulated, network, ...)."""
    if not _SCHEME.fullmatch(f"{scheme}:") or scheme == "spy":
        raise ValueError(f"port scheme {scheme!r}: must be lower-case letters, digits, + . - (and not 'spy')")
    _SCHEMES[scheme] = factory


def schemes() -> list[str]:
    return sorted({"spy", *_SCHEMES, *SCHEME_HANDLERS})


def port_name(port: Any) -> str:
    name = getattr(port, "getPortName", None)
    return str(name()) if callable(name) else str(port)


def port_for_url(url: str, baud: int) -> Any:
    """The port a URL names, not yet opened (see the module docstring)."""
    match = None if url.startswith(("/", ".")) else _SCHEME.fullmatch(url)
    if match is None:
        from snake_hil.serial_port import BlockingSerialPort

        return BlockingSerialPort(url)
    scheme, rest = match.groups()
    if scheme == "spy":
        return SpyPort(port_for_url(rest, baud), rest)
    factory = _SCHEMES.get(scheme) or _handler(scheme)
    if factory is None:
        raise PortError(f"port {url!r}: unknown scheme {scheme!r} (known: {', '.join(schemes())}; "
                        "a device is given by its path)")
    return factory(rest, baud)


def _handler(scheme: str) -> PortFactory | None:
    """The factory :data:`SCHEME_HANDLERS` names for ``scheme``, imported now (None: no such scheme)."""
    target = SCHEME_HANDLERS.get(scheme)
    if target is None:
        return None
    module, _, name = target.partition(":")
    factory: PortFactory = getattr(importlib.import_module(module), name)
    return factory


def open_port(url: str, baud: int) -> Any:
    """Open the port ``url`` names at ``baud`` and, if it is a serial device, lock it.

    Returns the opened port; raises :class:`PortBusyError` or :class:`PortError` naming it.
    """
    handler = port_for_url(url, baud)
    name = port_name(handler)
    try:
        opened = handler.openPort()
    except PORT_FAILURES as err:  # a missing device, or one that refuses to open
        number = getattr(err, "errno", None)
        why = os.strerror(number) if isinstance(number, int) else str(err)
        raise PortError(f"cannot open port {name}: {why}") from None
    if not opened or not handler.setBaudRate(baud):
        _close_quietly(handler)
        raise PortError(f"cannot open port {name} at {baud} bps")
    serial_port = getattr(handler, "ser", None)
    if serial_port is not None and hasattr(serial_port, "fileno"):
        try:
            fcntl.flock(serial_port.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            _close_quietly(handler)
            raise PortBusyError(f"port {name} is busy: another process holds it "
                                "(a running controller, scan or Dynamixel Wizard?)") from None
    return handler


def _close_quietly(handler: Any) -> None:
    with contextlib.suppress(*PORT_FAILURES):
        handler.closePort()


class TapPort:
    """Any port, with every byte the SDK writes and reads handed to ``tap(direction, data)``
    (direction "tx" or "rx"), as pyserial's ``spy://`` does with its log. Everything else -- the
    SDK's timeouts, its in-use flag, the serial device -- is the inner port's: attribute reads and
    writes go through."""

    def __init__(self, inner: Any, tap: Callable[[str, bytes], None], label: str = "tap") -> None:
        object.__setattr__(self, "_inner", inner)
        object.__setattr__(self, "_tap", tap)
        object.__setattr__(self, "_label", label)
        object.__setattr__(self, "tx_bytes", 0)
        object.__setattr__(self, "rx_bytes", 0)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("tx_bytes", "rx_bytes"):
            object.__setattr__(self, name, value)
        else:
            setattr(self._inner, name, value)

    def getPortName(self) -> str:  # noqa: N802 - SDK API
        return f"{self._label}:{port_name(self._inner)}"

    def writePort(self, packet: Any) -> int:  # noqa: N802
        data = bytes(packet)
        self.tx_bytes += len(data)
        self._tap("tx", data)
        return int(self._inner.writePort(packet))

    def readPort(self, length: int) -> Any:  # noqa: N802
        data = self._inner.readPort(length)
        if data:
            self.rx_bytes += len(data)
            self._tap("rx", bytes(data))
        return data


class SpyPort(TapPort):
    """Any port, with every byte the SDK writes and reads logged as hex (logger
    ``snake_hil.port.spy``, level INFO)."""

    def __init__(self, inner: Any, label: str) -> None:
        super().__init__(inner, lambda direction, data: spy_log.info("%s %s %3d: %s", label, direction, len(data),
                                                                     data.hex(" ")), "spy")


# --- CAN buses (python-can) ---------------------------------------------------------------------

#: python-can's IPv4 group for udp_multicast (its IPv6 default is not used: loopback only)
CAN_MULTICAST_GROUP = "239.74.163.2"


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that nobody uses now (the kernel's pick; a loopback CAN group's own)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


#: the python-can interface a ``udp_multicast`` URL opens (snake_hil.can_loopback, by entry point)
LOOPBACK_INTERFACE = "snake_hil_loopback"


def can_url(interface: str, channel: str, port: int | None = None) -> str:
    """``interface:channel`` (``udp_multicast:GROUP:PORT``): a CAN bus by one string, like a port."""
    return f"{interface}:{channel}" + (f":{port}" if port is not None else "")


def parse_can_url(url: str) -> tuple[str, str, int | None]:
    """(interface, channel, udp port or None) of :func:`can_url`'s string (PortError naming it)."""
    interface, _, rest = url.partition(":")
    if not interface or not rest:
        raise PortError(f"CAN bus {url!r}: expected interface:channel (udp_multicast:GROUP:PORT)")
    if interface != "udp_multicast":
        return interface, rest, None
    group, _, port = rest.rpartition(":")
    if not group or not port.isdigit() or not 0 < int(port) < 65536:
        raise PortError(f"CAN bus {url!r}: udp_multicast needs GROUP:PORT (an IPv4 group, a UDP port)")
    return interface, group, int(port)


def open_can_bus(interface: str, channel: str, bitrate: int = 1_000_000, port: int | None = None) -> Any:
    """A python-can bus. ``udp_multicast`` stays on this machine: it is the ``snake_hil_loopback``
    interface (:mod:`snake_hil.can_loopback`, registered through python-can's ``can.interface``
    entry point: an IPv4 group on the loopback interface only, in udp_multicast's encoding);
    ``virtual`` is in-process; any other interface is hardware (``socketcan`` can0, ``pcan``...)."""
    import ipaddress

    import can

    try:
        if interface == "virtual":
            return can.Bus(interface="virtual", channel=channel)
        if interface != "udp_multicast":
            return can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        try:
            multicast = ipaddress.IPv4Address(channel).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            raise PortError(f"CAN bus udp_multicast:{channel}: {channel!r} is not an IPv4 multicast group "
                            f"(224.0.0.0/4, e.g. {CAN_MULTICAST_GROUP}); the bus stays on loopback")
        return can.Bus(interface=LOOPBACK_INTERFACE, channel=channel, port=port or 43113)
    except can.CanError as err:
        raise PortError(f"CAN bus {can_url(interface, channel, port)}: {err}") from None
