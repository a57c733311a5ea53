"""Transports for an emulated chain: a pty the unmodified SDK opens like /dev/ttyUSB0, and an
in-process ``PortHandler`` whose timeouts run on a virtual clock.

The pty link holds the slave end open itself (so the master never sees EIO between clients),
puts it in raw mode with mode 0600, optionally publishes a stable symlink, and serves the chain
from one thread: bytes from the host go to :meth:`ChainEmulator.receive`, and each reply is written when
its last byte would have crossed the wire. The port speed the host configured is read from the
pty's termios, so a servo whose Baud Rate register does not match stays silent.

The symlink never replaces anything but a stale link of its own kind: a path that does not
exist is created (with its missing parent folders), a symlink to a pty device (``/dev/pts/N``,
left by an earlier run that was killed) is replaced, and anything else -- a regular file, a
directory, a symlink to something else -- is refused with :class:`LinkPathError` before the pty
is opened. On stop the link is removed only if it still points at this link's pty.
"""

from __future__ import annotations

import contextlib
import logging
import operator
import os
import re
import select
import termios
import threading
import time
import tty
from collections.abc import Callable
from pathlib import Path
from typing import Any

from snake_hil.clock import Clock, VirtualClock, WallClock
from snake_hil.emulator.dynamixel.chain import ChainEmulator, Reply
from snake_hil.emulator.dynamixel.usb import usb_delivery
from snake_hil.ports import LinkPathError

log = logging.getLogger(__name__)

_SPEEDS = {getattr(termios, name): int(name[1:]) for name in dir(termios)
           if name.startswith("B") and name[1:].isdigit()}

#: what ``os.ttyname`` gives for a pty slave: /dev/pts/N (Linux), /dev/ttysNNN (macOS)
_PTY_DEVICE = re.compile(r"/dev/(pts/\d+|ttys\d+)")


_REFUSE = "refusing to replace it with the pty link"


def check_link_path(path: Path) -> bool:
    """May the pty's symlink be published at ``path``? True if a stale pty link must be removed first.

    Raises :class:`LinkPathError` for anything that is not ours to replace.
    """
    if path.is_symlink():
        target = os.readlink(path)
        if _PTY_DEVICE.fullmatch(target):
            return True
        raise LinkPathError(path, f"{_REFUSE}: it is a symlink to {target!r}, not to a pty device")
    if path.is_dir():
        raise LinkPathError(path, f"{_REFUSE}: it is a directory")
    if path.exists():
        kind = "regular file" if path.is_file() else "special file"
        raise LinkPathError(path, f"{_REFUSE}: it is an existing {kind}")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise LinkPathError(path, f"cannot create the pty link there: {parent} is not a directory")
    return False


def termios_baud(fd: int) -> int | None:
    """The output speed set on a tty, in bits per second (None if not a standard rate)."""
    try:
        speed = termios.tcgetattr(fd)[5]
    except termios.error:
        return None
    return _SPEEDS.get(speed)


class PtyLink:
    """Serve a chain on a pseudo-terminal until stopped."""

    def __init__(self, chain: ChainEmulator, symlink: str | Path | None = None, clock: Clock | None = None,
                 poll_interval: float = 0.002, hold: contextlib.AbstractContextManager[Any] | None = None,
                 latency_timer: float = 0.0) -> None:
        """``hold``: a lock held from a request's arrival to its last reply (a plant's physics lock,
        re-entrant: the servos' handles take it too), so that no physics step starts between the
        replies of a sync read -- in the plant process a step holds the GIL for milliseconds, and
        each reply waited for one. ``latency_timer``: the emulated USB adapter's [s]
        (:mod:`~snake_hil.emulator.dynamixel.usb`)."""
        self.chain = chain
        self.latency_timer = latency_timer
        self.hold = hold
        self.clock = clock or WallClock()
        self.symlink = Path(symlink) if symlink else None
        self.poll_interval = poll_interval
        stale = check_link_path(self.symlink) if self.symlink is not None else False  # before any fd
        self._master, self._slave = os.openpty()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.errors = 0
        try:
            self.device_path = os.ttyname(self._slave)
            tty.setraw(self._slave)
            os.chmod(self.device_path, 0o600)
            if self.symlink is not None:
                self._publish(self.symlink, stale)
        except BaseException:
            self._close_fds()
            raise

    def _publish(self, link: Path, stale: bool) -> None:
        if stale:
            log.info("pty link: replacing the stale link %s -> %s", link, os.readlink(link))
            with contextlib.suppress(FileNotFoundError):
                link.unlink()
        try:
            link.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(self.device_path, link)
        except FileExistsError:  # something appeared there since the check: still not ours
            raise LinkPathError(link, f"{_REFUSE}: it appeared while the link was being made") from None
        except OSError as err:
            raise LinkPathError(link, f"cannot create the pty link there: {err.strerror}") from None

    def _close_fds(self) -> None:
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)
        self._master = self._slave = -1

    def _owns_link(self) -> bool:
        """Is the symlink still the one we made (pointing at our pty)?"""
        if self.symlink is None or not self.symlink.is_symlink():
            return False
        try:
            return os.readlink(self.symlink) == self.device_path
        except OSError:
            return False

    @property
    def path(self) -> str:
        """What a client passes as its port: the symlink if one was asked for."""
        return str(self.symlink) if self.symlink is not None else self.device_path

    def start(self) -> PtyLink:
        self._thread = threading.Thread(target=self._serve, name=f"dxl-pty {self.device_path}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close_fds()
        link = self.symlink
        if link is not None and self._owns_link():
            with contextlib.suppress(FileNotFoundError):
                link.unlink()
        elif link is not None and link.is_symlink():
            log.warning("pty link: %s no longer points at %s; left in place", link, self.device_path)

    def __enter__(self) -> PtyLink:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _write_all(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            written = os.write(self._master, view)
            view = view[written:]

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], self.poll_interval)
                now = self.clock.now()
                self.chain.tick(now, min_interval=0.001)
                if not ready:
                    # the line is idle: a packet left incomplete for longer than the timeout is dropped
                    self.chain.expire_partial(now)
                    continue
                data = os.read(self._master, 4096)
                baud = termios_baud(self._slave)
                if baud:
                    self.chain.port_baud = baud
                # bytes are read when this thread gets to them, not when they arrived: the packet
                # timeout is judged on observed silence above, never on the read time
                with self.hold if self.hold is not None else contextlib.nullcontext():
                    for reply in usb_delivery(self.chain.receive(data, now, expire=False), self.latency_timer):
                        delay = reply.time - self.clock.now()
                        if delay > 0:
                            time.sleep(delay)
                        self._write_all(reply.data)
            except OSError as err:
                if self._stop.is_set():
                    return
                self.errors += 1
                log.warning("pty link %s: %s", self.device_path, err)
                time.sleep(self.poll_interval)
            except Exception:  # never let one bad exchange stop the bus
                self.errors += 1
                log.exception("pty link %s: error while serving", self.device_path)


_reply_time = operator.attrgetter("time")


def _port_handler_base() -> Any:
    from dynamixel_sdk import PortHandler

    return PortHandler


class InProcessPort(_port_handler_base()):  # type: ignore[misc]
    """A ``dynamixel_sdk.PortHandler`` over an in-process byte pipe with a virtual clock.

    The SDK's packet handlers and group classes run unchanged; their timeouts are measured on
    ``clock`` (milliseconds), which advances to each reply's arrival as the SDK polls, or by
    ``idle_step`` when nothing is on the way, so a missing reply times out in simulated time.
    ``latency_timer``: the emulated USB adapter's [s] (:mod:`~snake_hil.emulator.dynamixel.usb`).
    ``on_write(t)``: called with the virtual time before the chain takes each packet (a lockstep
    run advances its physics there, so that a command acts from the time it was sent).
    """

    def __init__(self, chain: ChainEmulator, clock: VirtualClock | None = None, baudrate: int = 1_000_000,
                 idle_step: float = 0.0005, latency_timer: float = 0.0,
                 on_write: Callable[[float], None] | None = None) -> None:
        super().__init__("inproc://dynamixel")
        self.chain = chain
        self.latency_timer = latency_timer
        self.on_write = on_write
        self.clock = clock or VirtualClock()
        self.baudrate = baudrate
        self.idle_step = idle_step
        self._arrived = bytearray()
        self._pending: list[Reply] = []

    # port setup: no serial device behind it
    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 - SDK API
        self.is_open = True
        self.chain.port_baud = self.baudrate
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        self._arrived.clear()
        return True

    def closePort(self) -> None:  # noqa: N802
        self.is_open = False

    def clearPort(self) -> None:  # noqa: N802
        self._collect()
        self._arrived.clear()

    def getBytesAvailable(self) -> int:  # noqa: N802
        self._collect()
        return len(self._arrived)

    def getCurrentTime(self) -> float:  # noqa: N802
        return self.clock.now() * 1000.0

    def _collect(self) -> None:
        pending = self._pending
        if pending:
            now = self.clock.now()
            while pending and pending[0].time <= now + 1e-12:
                self._arrived.extend(pending.pop(0).data)

    def readPort(self, length: int) -> bytes:  # noqa: N802
        # the SDK polls this in a loop: called about twice per status packet, so kept lean
        arrived, pending, clock = self._arrived, self._pending, self.clock
        if pending:
            now = clock.now() + 1e-12
            while pending and pending[0].time <= now:
                arrived.extend(pending.pop(0).data)
        if not arrived:
            # wait as a real port would: in small steps, so the SDK's timeout can expire first
            step_to = clock.now() + self.idle_step
            if pending and pending[0].time < step_to:
                step_to = pending[0].time
            clock.advance_to(step_to)
            now = clock.now()
            self.chain.tick(now)
            now += 1e-12
            while pending and pending[0].time <= now:  # as :meth:`_collect`
                arrived.extend(pending.pop(0).data)
        if len(arrived) <= length:
            out = bytes(arrived)
            arrived.clear()
            return out
        out = bytes(arrived[:length])
        del arrived[:length]
        return out

    def writePort(self, packet: Any) -> int:  # noqa: N802
        data = bytes(packet)
        now = self.clock.now()
        if self.on_write is not None:
            self.on_write(now)
        self.chain.tick(now)
        replies = self.chain.receive(data, now)
        if replies:
            self._pending.extend(usb_delivery(replies, self.latency_timer))
            self._pending.sort(key=_reply_time)
        # the host's own transmission occupies the wire
        self.clock.advance(self.chain.timing.wire_time(len(data), self.baudrate))
        return len(data)
