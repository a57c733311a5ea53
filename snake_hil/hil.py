"""Hardware-in-the-loop runs: the controller on the wire, against the emulated robot or the real one.

``RigPlant`` is the controller side and is the same in every mode: it measures w from a mocap
source and (phi, psi) from the Dynamixel chain, and applies the controller's output -- yaw rates
(Goal Velocity or integrated Goal Position) and the pitch PI law (16) towards Table I -- as one
group write per tick. What differs is the far side and the clock:

- ``realtime``: the plant process (``snake-hil plant``: PyBullet, the emulated chain on a pty, the
  NatNet server on UDP) runs on the wall clock; the controller paces itself to the control rate
  and counts deadline misses.
- ``robot``: the same controller against ``/dev/ttyUSB0`` and a Motive host.
- ``lockstep``: one process on a virtual clock; the SDK's packet code runs over the in-process
  port, and NatNet frames made by the emulator's frame maker go through the natnet client's parser.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from snake_hil.clock import Clock, VirtualClock, WallClock
from snake_hil.control.controller import ControlOutput
from snake_hil.control.pitch import PitchController
from snake_hil.model.geometry import FloatArray
from snake_hil.model.modes import ModeSet
from snake_hil.rig.chain import DynamixelChain
from snake_hil.runner import RunSetup, SafeStopError
from snake_hil.scenario import Scenario

log = logging.getLogger(__name__)


class PoseInput(Protocol):
    def latest(self) -> Any: ...
    def close(self) -> None: ...


class Pacer(Protocol):
    """Waits until the next tick; returns True if the tick's deadline was already missed."""

    def wait_until(self, t: float) -> bool: ...


class WallPacer:
    """Real-time pacing: sleep to the start + t; a tick that starts late is a deadline miss."""

    def __init__(self, clock: Clock | None = None, tolerance: float = 0.002) -> None:
        self.clock = clock or WallClock()
        self.start = self.clock.now()
        self.tolerance = tolerance

    def wait_until(self, t: float) -> bool:
        remaining = self.start + t - self.clock.now()
        if remaining > 0:
            time.sleep(remaining)
            return False
        return -remaining > self.tolerance


@dataclass
class LoopCounters:
    ticks: int = 0
    deadline_misses: int = 0
    stale_mocap_ticks: int = 0


class RigPlant:
    """The controller's I/O for the shared run loop (see :func:`snake_hil.runner.run_loop`)."""

    def __init__(self, mode: str, scenario: Scenario, setup: RunSetup, chain: DynamixelChain, mocap: PoseInput,
                 pacer: Pacer, advance: Any = None, wall: Clock | None = None,
                 on_close: Any = None) -> None:
        self.mode = mode
        self.scenario = scenario
        self.setup = setup
        self.chain = chain
        self.mocap = mocap
        self.pacer = pacer
        self._advance = advance  # lockstep: steps the in-process plant by dt
        self._on_close = on_close  # lockstep: closes the in-process plant after the chain
        self.pitch = PitchController(setup.geom.n, scenario.pitch)
        self.counters = LoopCounters()
        self._grounded: tuple[int, ...] | None = None
        self._psi_d = np.zeros(setup.geom.n - 1)
        self._last_w: FloatArray | None = None
        self._wall = wall or WallClock()
        self._wall_start = self._wall.now()
        self._reading = chain.start()
        self.safety = scenario.safety
        chain.arm_watchdog(self.safety.bus_watchdog)
        self._t = 0.0
        self._next_hw_poll = 0.0
        self._fault_since: dict[str, float] = {}
        self._events: Any = None
        self._controller: Any = None
        self._previous_w: FloatArray | None = None
        self.detected: list[tuple[float, str]] = []

    def attach(self, events: Any, controller: Any) -> None:
        """Called by the run loop: where to log events, and the controller to degrade."""
        self._events = events
        self._controller = controller

    def _event(self, kind: str, **data: Any) -> None:
        if self._events is not None:
            self._events(self._t, kind, **data)

    def _fault(self, name: str, present: bool, **data: Any) -> None:
        """Track a detected fault; hold/degrade while present; safe stop beyond the bound."""
        if present and name not in self._fault_since:
            self._fault_since[name] = self._t
            self.detected.append((self._t, name))
            self._event("fault_detected", fault=name, **data)
        elif not present and name in self._fault_since:
            since = self._fault_since.pop(name)
            self._event("fault_recovered", fault=name, lasted=round(self._t - since, 6))
        if self._controller is not None:
            self._controller.hold_mode = bool(self._fault_since)
        for fault, since in self._fault_since.items():
            if self._t - since > self.safety.safe_stop_after:
                self._event("safe_stop", fault=fault, lasted=round(self._t - since, 6))
                raise SafeStopError(f"{fault} for more than {self.safety.safe_stop_after} s")

    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        sample = self.mocap.latest()
        stale = sample.stale or sample.w is None
        if stale:
            self.counters.stale_mocap_ticks += 1
        w = sample.w if sample.w is not None else self._last_w
        if w is None:
            raise RuntimeError("no valid head pose from the motion capture yet")
        self._last_w = w
        self._reading = self.chain.read()
        if self._reading.ok and self._t >= self._next_hw_poll - 1e-9:  # not while reads time out
            self._next_hw_poll = self._t + self.safety.hardware_poll
            errors = self.chain.hardware_errors()
            if errors:
                self.detected.append((self._t, "hardware_error"))
                self._event("fault_detected", fault="hardware_error", servos=errors)
                self._event("safe_stop", fault="hardware_error")
                raise SafeStopError(f"hardware error on servo(s) {sorted(errors)}")
            expired = self.chain.expired_watchdogs()
            if expired:  # the bus was silent too long: the servos stopped; re-arm them and go on
                self._fault("watchdog_expired", True, servos=expired)
                self.chain.rearm_watchdog(expired)
                self._fault("watchdog_expired", False)
        self._fault("mocap_stale", stale, age=round(sample.age, 6) if sample.w is not None else None)
        step = float(np.hypot(*(w[:2] - self._previous_w[:2]))) if self._previous_w is not None else 0.0
        jump = step > self.safety.mocap_jump
        self._previous_w = w
        self._fault("mocap_jump", jump)
        self._fault("bus_read", not self._reading.ok, failed=self._reading.failures)
        return w, self._reading.phi, self._reading.psi

    def apply(self, t: float, dt: float, out: ControlOutput) -> None:
        if out.grounded != self._grounded or self.pitch.config.pattern == "geometric":
            q = np.concatenate([self._last_w if self._last_w is not None else np.zeros(3), self._reading.phi])
            self._psi_d = self.pitch.setpoints(self.setup.geom, q, out.grounded)
            self._grounded = out.grounded
        pitch_rate = self.pitch.step(dt, self._reading.psi, self._psi_d)
        if self._fault_since:  # hold: do not act on stale data
            self.chain.write(np.zeros_like(out.u), np.zeros_like(pitch_rate), dt)
        else:
            self.chain.write(out.u, pitch_rate, dt)
        self.counters.ticks += 1
        self._t = t + dt
        if self._advance is not None:
            self._advance(t + dt)
        if self.pacer.wait_until(t + dt):
            self.counters.deadline_misses += 1

    def summary(self) -> dict[str, Any]:
        wall = self._wall.now() - self._wall_start
        return {
            "loop_hz": self.counters.ticks / wall if wall > 0 else None,
            "deadline_misses": self.counters.deadline_misses,
            "stale_mocap_ticks": self.counters.stale_mocap_ticks,
            "bus_read_failures": self.chain.read_failures,
            "bus_write_failures": self.chain.write_failures,
            "yaw_command": self.chain.yaw_command,
            "faults_detected": [{"t": round(t, 6), "fault": name} for t, name in self.detected],
        }

    def close(self) -> None:
        try:
            self.chain.stop()
            self.chain.close()
            self.mocap.close()
        finally:
            if self._on_close is not None:
                self._on_close()


# --- lockstep ----------------------------------------------------------------------------------

class LockstepMocap:
    """Frames of the plant's head made by the emulator's FrameMaker, read with natnet's parser."""

    def __init__(self, plant: Any, config: Any, clock: VirtualClock) -> None:
        from natnet.version import Version

        from snake_hil.mocap.server import FrameMaker

        self.plant = plant
        self.config = config
        self.clock = clock
        self.maker = FrameMaker(config, clock)
        self._version = Version(*config.protocol_version)
        self._w: FloatArray | None = None
        self._received = -math.inf
        self._last_number = -1
        self._queue: list[tuple[float, bytes]] = []

    def capture(self) -> None:
        from natnet.data_frame import DataFrame
        from natnet.packet_buffer import PacketBuffer

        from snake_hil.model.frames import planar_head_pose

        tip, quaternion = self.plant.head_pose_3d()
        now = self.clock.now()
        packet, _ = self.maker.make(tip, quaternion, now)
        self._queue.append((now + self.maker.extra_latency, packet))
        arrived = [p for t, p in self._queue if t <= now + 1e-12]
        self._queue = [(t, p) for t, p in self._queue if t > now + 1e-12]
        for packet in arrived:
            self._decode(packet, DataFrame, PacketBuffer, planar_head_pose)

    def _decode(self, packet: bytes, data_frame: Any, packet_buffer: Any, planar: Any) -> None:
        buffer = packet_buffer(packet)
        buffer.read_uint16()
        buffer.read_uint16()
        frame = data_frame.read_from_buffer(buffer, self._version)
        body = frame.rigid_bodies[0]
        if frame.prefix.frame_number <= self._last_number:
            return  # frozen stream: no news
        self._last_number = frame.prefix.frame_number
        if body.tracking_valid:
            self._w = planar(np.array(body.pos), np.array(body.rot), self.config.up_axis, np.array(self.config.offset))
            self._received = self.clock.now()

    def latest(self) -> Any:
        from snake_hil.rig.mocap import MocapSample

        age = self.clock.now() - self._received
        return MocapSample(self._w, 0, 0.0, self._received, age, self._w is None or age > 0.1, 0, 0)

    def close(self) -> None:
        pass


def lockstep_plant(scenario: Scenario, setup: RunSetup, wiring: Any) -> RigPlant:
    """Everything in one process on a virtual clock, through the SDK's packet code."""
    from snake_hil.direct import plant_for
    from snake_hil.dynamixel.emulator import EmulatedBus
    from snake_hil.dynamixel.link import InProcessPort
    from snake_hil.mocap.server import MocapConfig

    plant = plant_for(scenario)
    q0 = setup.reference.sample(0.0).q_d
    grounded = ModeSet.for_robot(setup.geom.n).by_number(
        scenario.controller.fixed_mode if scenario.controller.case == 1 else scenario.controller.initial_mode).grounded
    plant.reset(q0, PitchController(setup.geom.n, scenario.pitch).setpoints(setup.geom, q0, grounded))
    clock = VirtualClock()
    backends = {name: plant.servos.handle(name) for name in plant.servos.names}
    bus = EmulatedBus(wiring, backends=backends)
    port = InProcessPort(bus.chain, clock, baudrate=wiring.baud)
    chain = DynamixelChain(wiring, port, setup.geom.n, scenario.run.yaw_command)
    chain.open()
    chain.check()
    mocap = LockstepMocap(plant, MocapConfig(), clock)
    mocap.capture()
    from snake_hil.faults import FaultInjector

    injector = FaultInjector(scenario.faults, bus, mocap.maker)

    def advance(t: float) -> None:
        injector.tick(t)
        plant.advance(t - plant.time)
        clock.advance_to(t)
        bus.chain.tick(t)
        mocap.capture()

    class _Instant:
        def wait_until(self, t: float) -> bool:
            return False

    rig = RigPlant("lockstep", scenario, setup, chain, mocap, _Instant(), advance=advance, on_close=plant.close)
    injector.events = lambda t, kind, **data: rig._event(kind, **data)
    return rig


# --- the plant process ------------------------------------------------------------------------

def serve_plant(scenario: Scenario, setup: RunSetup, wiring: Any, link: str | None, mocap_port: int,
                ready: Any = None, stop: threading.Event | None = None) -> None:
    """PyBullet + emulated chain on a pty + NatNet server, paced to the wall clock, until stopped."""
    from snake_hil.direct import plant_for
    from snake_hil.dynamixel.emulator import EmulatedBus
    from snake_hil.mocap.server import MocapConfig, NatNetServer
    from snake_hil.mocap.sources import PlantHeadSource

    plant = plant_for(scenario)
    q0 = setup.reference.sample(0.0).q_d
    grounded = ModeSet.for_robot(setup.geom.n).by_number(
        scenario.controller.fixed_mode if scenario.controller.case == 1 else scenario.controller.initial_mode).grounded
    plant.reset(q0, PitchController(setup.geom.n, scenario.pitch).setpoints(setup.geom, q0, grounded))
    plant.advance(0.3)  # settle on the wheels
    lock = threading.Lock()
    backends = {name: _Locked(plant.servos.handle(name), lock) for name in plant.servos.names}
    bus = EmulatedBus(wiring, backends=backends)
    source = PlantHeadSource(plant)
    source._lock = lock  # the server samples the head under the same lock as the physics step
    server = NatNetServer(MocapConfig(command_port=mocap_port, data_port=0), source)
    from snake_hil.faults import FaultInjector

    def injected(t: float, kind: str, **data: Any) -> None:
        log.warning("plant t=%.3f s: %s %s", t, kind, data)

    injector = FaultInjector(scenario.faults, bus, server.maker, events=injected)
    stop = stop or threading.Event()
    try:
        port = bus.start(symlink=link)
        server.start()
        if ready is not None:
            ready(port, server.command_port)
        clock = WallClock()
        start = clock.now()
        dt = plant.physics.time_step
        steps = 0
        while not stop.is_set():
            target = start + steps * dt
            remaining = target - clock.now()
            if remaining > 0:
                time.sleep(remaining)
            with lock:
                plant.step()
                injector.tick(steps * dt)  # fault times count from the plant's start
            steps += 1
    finally:
        server.stop()
        bus.stop()
        plant.close()


class _Locked:
    """A servo handle whose calls hold the plant's lock (the bus thread vs the physics loop)."""

    def __init__(self, handle: Any, lock: threading.Lock) -> None:
        self._handle = handle
        self._lock = lock

    def __getattr__(self, name: str) -> Any:
        attribute = getattr(self._handle, name)
        if not callable(attribute):
            with self._lock:
                return getattr(self._handle, name)

        def locked(*args: Any, **kwargs: Any) -> Any:
            with self._lock:
                return attribute(*args, **kwargs)

        return locked
# --- entry points ------------------------------------------------------------------------------

def default_wiring_for(scenario: Scenario, path: str | None) -> Any:
    """The wiring file given, else ``bus/sim{n}.toml`` if present, else the built-in n-link chain."""
    from pathlib import Path

    from snake_hil.dynamixel.emulator import default_wiring
    from snake_hil.wiring import load_wiring

    if path:
        return load_wiring(path)
    candidate = Path("bus") / f"sim{scenario.robot.n}.toml"
    return load_wiring(candidate) if candidate.exists() else default_wiring(scenario.robot.n)


def parse_mocap_address(text: str) -> tuple[str, int]:
    host, _, port = text.partition(":")
    return host or "127.0.0.1", int(port) if port else 1510


def run_on_wire(scenario: Scenario, out_root: Any, port: str, mocap: str, wiring: Any, mode: str = "realtime",
                progress: Any = None, setup: RunSetup | None = None) -> Any:
    """The controller against any port and mocap host (emulated or physical), on the wall clock."""
    from snake_hil.rig.chain import wiring_for
    from snake_hil.rig.mocap import MocapClientConfig, MocapSource
    from snake_hil.runner import prepare, run_loop

    setup = setup or prepare(scenario)
    wiring_for(scenario.robot.n, wiring)
    chain = DynamixelChain(wiring, port, scenario.robot.n, scenario.run.yaw_command)
    chain.open()
    try:
        chain.check()
        host, command_port = parse_mocap_address(mocap)
        config = MocapClientConfig(server=host, command_port=command_port)
        source = MocapSource(config).connect()
    except Exception:
        chain.close()
        raise
    deadline = time.monotonic() + 2.0
    while source.latest().w is None and time.monotonic() < deadline:
        time.sleep(0.01)
    if source.latest().w is None:  # before torque is enabled
        source.close()
        chain.close()
        raise TimeoutError(f"the NatNet server at {mocap} answers but sent no tracked pose of rigid body "
                           f"{config.rigid_body_id} within 2 s")
    rig = RigPlant(mode, scenario, setup, chain, source, WallPacer())
    return run_loop(scenario, setup, rig, out_root, progress)


def run_lockstep(scenario: Scenario, out_root: Any, wiring: Any, progress: Any = None,
                 setup: RunSetup | None = None) -> Any:
    from snake_hil.rig.chain import wiring_for
    from snake_hil.runner import prepare, run_loop

    setup = setup or prepare(scenario)
    wiring_for(scenario.robot.n, wiring)
    return run_loop(scenario, setup, lockstep_plant(scenario, setup, wiring), out_root, progress)


def dry_run(port: str, wiring: Any, n: int) -> list[str]:
    """Connect, check every servo's model and read positions without enabling torque."""
    from snake_hil.rig.chain import wiring_for

    wiring_for(n, wiring)
    chain = DynamixelChain(wiring, port, n)
    chain.open()
    try:
        models = chain.check()
        reading = chain.read()
        lines = [f"{len(models)} servos answer with the models of {wiring.source}"]
        for servo, angle in zip(chain.yaw + chain.pitch, [*reading.phi, *reading.psi], strict=True):
            lines.append(f"  ID {servo.id:>3} {servo.joint:<7} model {models[servo.id]}  angle {angle:+.4f} rad")
        return lines
    finally:
        chain.close()
