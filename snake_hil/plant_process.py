"""The plant process of real-time HIL (``snake-hil plant``): the emulated robot, paced to the wall
clock -- PyBullet, its servos answering the Dynamixel protocol on a pty, its head streamed by a
NatNet server on loopback, and the scenario's faults injected on those transports.

Started by ``snake-hil hil`` it is *managed*: it ignores SIGINT (a terminal's Ctrl-C reaches the
whole process group, and the controller's safe stop needs a robot to talk to), stops when its
parent closes its stdin, and dies with its parent (``PR_SET_PDEATHSIG`` on Linux) if that is
killed. Managed, its fault times count from the run's t = 0, which the controller sends as the
line :data:`RUN_START` on that stdin (before it, no fault acts); standalone, from the plant's
start. Injections are logged on its stderr.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import logging
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from snake_hil.clock import Clock, WallClock
from snake_hil.emulator.devices import EmulatedDevices
from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
from snake_hil.emulator.natnet.sources import PlantHeadSource, ScriptedPointer
from snake_hil.emulator.robot import EmulatedRobot
from snake_hil.run_setup import RunSetup
from snake_hil.runs import GROUND_TRUTH_NAME, write_text_atomically
from snake_hil.scenario import Scenario
from snake_hil.scenario.faults import FaultPort, FaultSpec
from snake_hil.scheduling import (
    PLANT_PRIORITY,
    Scheduling,
    collector_frozen,
    release,
    request_realtime,
    short_gil_slices,
)
from snake_hil.sim.ground_truth import GroundTruthRecorder
from snake_hil.wire.wiring import AnyWiring

log = logging.getLogger(__name__)

#: how long the plant process may take to say it is ready [s]
START_TIMEOUT = 120.0
READY = "plant ready"
#: the line the controller sends the plant when its run's clock starts
RUN_START = "run_start"
#: the lines a script's faults come as (:class:`PlantProcessFaults`): ``inject <number> <FaultSpec
#: as JSON>`` and ``clear <number>``
INJECT, CLEAR = "inject", "clear"


class PlantStartError(RuntimeError):
    """The plant process did not come up (it exited, or said nothing in time)."""


class PlantProcess:
    """``snake-hil plant --managed`` as a child process, for ``snake-hil hil``.

    :meth:`start` waits for its ready line and returns the port and the mocap address it serves;
    :meth:`stop` closes its stdin (it stops) and waits, then terminates and kills it if need be.
    """

    def __init__(self, scenario_file: Path, bus: Path | None = None, ground_truth: Path | None = None) -> None:
        """``ground_truth``: where the plant process records its ground truth (wall-clock stamped)."""
        self.command = [sys.executable, "-m", "snake_hil.cli", "plant", "--scenario", str(scenario_file.resolve()),
                        "--mocap-port", "0", "--managed"] + (["--bus", str(bus.resolve())] if bus else [])
        self.ground_truth = ground_truth
        if ground_truth is not None:
            self.command += ["--ground-truth", str(ground_truth)]
        self.process: subprocess.Popen[str] | None = None
        self.ready_line = ""
        #: the plant's scheduling as its ready line says (``plant ready (SCHED_FIFO:41): ...``)
        self.scheduling: Scheduling | None = None

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def start(self, timeout: float = START_TIMEOUT) -> tuple[str, str]:
        """Start it and wait until it serves; (port, mocap host:port)."""
        self.process = subprocess.Popen(self.command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert self.process.stdout is not None
        ready, _, _ = select.select([self.process.stdout], [], [], timeout)
        line = self.process.stdout.readline() if ready else ""
        if not line.startswith(READY):
            code = self.process.poll()
            why = f"exit status {code}" if code is not None else line.strip() or f"no ready line within {timeout:g} s"
            raise PlantStartError(f"the plant process did not start ({why})")
        self.ready_line = line.strip()
        head = line.partition("): ")[0] if line.startswith(READY + " (") else ""
        self.scheduling = Scheduling.parse(head.removeprefix(READY + " (")) if head else None
        port = line.split("port ", 1)[1].split(" mocap ", 1)[0].strip()
        return port, line.split("mocap ", 1)[1].strip()

    def hand_over_ground_truth(self, result: Any, scenario: Scenario) -> None:
        """Put the plant's record into the run folder on the run's time axis (t = 0 when torque
        came on: ``monotonic_start`` of the controller's summary) and summarise it."""
        from snake_hil.ground_truth import add_ground_truth

        start = result.summary.get("monotonic_start")
        if self.ground_truth is None or start is None or not self.ground_truth.exists():
            return
        lines = self.ground_truth.read_text(encoding="utf-8").splitlines()
        end = result.summary["duration_s"] + 1e-6
        rows = [lines[0]]
        for line in lines[1:]:
            stamp, _, rest = line.partition(",")
            try:
                t = float(stamp) - start
            except ValueError:
                continue  # a line cut by the plant's stop
            if -1e-3 <= t <= end and rest.count(",") == lines[0].count(",") - 1:
                rows.append(f"{max(t, 0.0):.6f},{rest}")
        write_text_atomically(Path(result.run_dir) / GROUND_TRUTH_NAME, "\n".join(rows) + "\n")
        add_ground_truth(result, scenario)

    def run_started(self) -> None:
        """Tell the plant the run's clock started (t = 0): its faults count from now, as the
        controller's events do. A plant already gone hears nothing (the run finds it lost)."""
        self.send(RUN_START)

    def fault_port(self) -> PlantProcessFaults:
        """Where a script's faults go: this plant's injector, by lines on its stdin."""
        return PlantProcessFaults(self)

    def send(self, line: str) -> bool:
        """One line to the plant's stdin; False if it is gone."""
        process = self.process
        if process is None or process.stdin is None:
            return False
        try:
            process.stdin.write(line + "\n")
            process.stdin.flush()
            return True
        except (OSError, ValueError):
            return False

    def stop(self) -> None:
        process = self.process
        if process is None:
            return
        with contextlib.suppress(OSError):
            if process.stdin is not None:
                process.stdin.close()
        for action in (None, process.terminate, process.kill):
            if action is not None:
                action()
            try:
                process.wait(timeout=5)
                break
            except subprocess.TimeoutExpired:
                continue
        if process.stdout is not None:
            process.stdout.close()


class PlantProcessFaults(FaultPort):
    """The fault port of ``hil``: a script's faults go to the plant process's injector as lines on
    its stdin, taken in at its next physics step after they arrive (the plant logs each on its
    stderr). When they began is not known here."""

    def __init__(self, plant: PlantProcess) -> None:
        self.plant = plant
        self._count = 0

    def inject(self, spec: FaultSpec) -> int:
        self._count += 1
        # a fault until cleared lasts math.inf: JSON's Infinity, which json reads back
        if not self.plant.send(f"{INJECT} {self._count} {json.dumps(dataclasses.asdict(spec))}"):
            raise RuntimeError("the plant process is gone: the fault cannot be injected")
        return self._count

    def clear(self, number: int) -> None:
        self.plant.send(f"{CLEAR} {number}")


def die_with_parent() -> None:
    """Linux: this process gets SIGTERM when its parent dies (PR_SET_PDEATHSIG), even by SIGKILL."""
    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        log.warning("cannot ask to die with the parent process (prctl unavailable)")
    if os.getppid() != parent:  # the parent died before the request took effect
        os.kill(os.getpid(), signal.SIGTERM)


class RunStart:
    """What the managing controller says: when its run started (its t = 0), on the plant's clock,
    set once by the line :data:`RUN_START` (:meth:`PlantProcess.run_started`); and its script's
    faults (:class:`PlantProcessFaults`), handed to the injector once there is one."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.at: float | None = None
        self._lock = threading.Lock()
        self._injector: Any = None
        self._backlog: list[str] = []
        #: the parent's fault numbers -> the injector's
        self._numbers: dict[int, int] = {}

    def mark(self) -> None:
        if self.at is None:
            self.at = self.clock.now()

    def attach(self, injector: Any) -> None:
        """The plant's fault injector: the fault lines that came before it are taken now."""
        with self._lock:
            self._injector = injector
            backlog, self._backlog = self._backlog, []
        for line in backlog:
            self.command(line)

    def command(self, line: str) -> None:
        """One fault line from the parent; one that cannot be read is logged and ignored."""
        with self._lock:
            if self._injector is None:
                self._backlog.append(line)
                return
        verb, _, rest = line.partition(" ")
        try:
            if verb == INJECT:
                number, _, text = rest.partition(" ")
                fields = json.loads(text)
                if not isinstance(fields, dict):
                    raise ValueError("not a JSON object")
                self._numbers[int(number)] = self._injector.inject(FaultSpec(**fields))
            elif verb == CLEAR:
                if int(rest) in self._numbers:
                    self._injector.clear(self._numbers[int(rest)])
            else:
                raise ValueError(f"unknown command {verb!r}")
        except (ValueError, TypeError) as err:
            log.warning("plant: the controller's line %r is not a fault command: %s", line[:200], err)


def watch_parent(stop: threading.Event, stream: Any, run_start: RunStart | None = None) -> threading.Thread:
    """Set ``stop`` when ``stream`` (a pipe from the parent) reaches end of file: the parent
    closed it or died; mark ``run_start`` when the parent says its run started. A daemon thread."""

    def wait() -> None:
        with contextlib.suppress(Exception):
            while line := stream.readline():
                text = line.decode("utf-8", "replace").strip()
                if run_start is not None and text == RUN_START:
                    run_start.mark()
                elif run_start is not None and text:
                    run_start.command(text)
        stop.set()

    thread = threading.Thread(target=wait, name="parent-watch", daemon=True)
    thread.start()
    return thread


def serve_plant(scenario: Scenario, setup: RunSetup, wiring: AnyWiring, link: str | None, mocap_port: int,
                ready: Callable[[str, int, Scheduling], None] | None = None, stop: threading.Event | None = None,
                ground_truth: Path | None = None, run_start: RunStart | None = None) -> None:
    """The emulated robot (:class:`~snake_hil.emulator.robot.EmulatedRobot`, served to another
    process: a pty or a loopback CAN group) + NatNet server, paced to the wall clock, until stopped.

    Once the plant is loaded the process asks for real-time priority
    (:func:`snake_hil.scheduling.request_realtime`): its bus and NatNet threads, started after,
    share it. ``ready(port, mocap port, scheduling)`` is called once the chain has answered from
    outside (:func:`answered_from_inside`). ``ground_truth``: record the plant's truth there once
    per control period, stamped with the wall clock (``time.monotonic``, the clock the
    controller's run also reads). ``run_start``: the scenario's faults count from the controller's
    t = 0 (none acts before it: a slow start-up is not a fault's time); None: from the plant's start."""
    server: NatNetServer | None = None
    recorder: GroundTruthRecorder | None = None
    granted: list[Scheduling] = []
    lock = threading.RLock()  # re-entrant: the bus thread holds it over a request, its servo handles take it too

    def prioritise() -> None:  # after the loading (seconds of work without blocking), before the threads that serve
        granted.append(request_realtime(PLANT_PRIORITY, "plant process"))

    emulated: EmulatedRobot | None = None
    try:
        emulated = EmulatedRobot(scenario, setup, wiring, "served", lock=lock, before_serving=prioritise,
                                 symlink=link)
        plant, devices, run = emulated.plant, emulated.devices, emulated.run
        assert devices is not None
        scheduling = granted[0]
        source = PlantHeadSource(plant, lock)  # sampled under the same lock as the physics step
        server = NatNetServer(MocapConfig(command_port=mocap_port, data_port=0, seed=run.mocap_seed,
                                          position_noise=run.mocap_position_noise,
                                          yaw_noise=run.mocap_yaw_noise, latency=run.physics.mocap_latency,
                                          jitter=run.physics.mocap_jitter), source,
                               pointer=ScriptedPointer.for_scenario(scenario))

        def injected(t: float, kind: str, **data: Any) -> None:
            log.warning("plant t=%.3f s: %s %s", t, kind, data)

        injector = emulated.fault_injector(server.maker, events=injected)
        if run_start is not None:
            run_start.attach(injector)
        stop = stop or threading.Event()
        server.start()
        if ready is not None:  # only once the chain answers from the outside of its transport
            answered_from_inside(devices, wiring.servos[0].id)
            ready(devices.url, server.command_port, scheduling)
        recorder = GroundTruthRecorder(plant, ground_truth) if ground_truth is not None else None
        clock = WallClock()
        start = clock.now()
        dt = plant.physics.time_step
        per_record = max(1, round(scenario.run.control_period / dt))
        outside_lock = devices.faults_outside_physics_lock
        steps = 0
        # no full collection walks the simulator's objects mid-run; the bus and NatNet threads get
        # the GIL back within 0.5 ms of the physics loop's Python code
        with collector_frozen(), short_gil_slices():
            while not stop.is_set():
                remaining = start + steps * dt - clock.now()
                # behind the clock, the loop still leaves the lock free for a moment: the bus thread
                # waits for it (and a plain lock lets the thread that releases it take it again first)
                time.sleep(remaining if remaining > 0 else CATCH_UP_PAUSE)
                # fault times count from the plant's start on the wall clock, as the drives' and the
                # chain's time: a plant catching up after a stall steps faster than that, and a 0.4 s
                # bus-off counted in its steps lasted 0.1 s
                now = clock.now()
                began = start if run_start is None else run_start.at
                elapsed = None if began is None else now - began
                with lock:
                    plant.step()
                    if not outside_lock and elapsed is not None:
                        injector.tick(elapsed)
                    if recorder is not None and steps % per_record == 0:
                        recorder.record(clock.now())
                if outside_lock and elapsed is not None:  # the devices' thread takes the physics lock inside theirs
                    injector.tick(elapsed)
                steps += 1
    finally:
        for grant in granted:
            release(grant)
        if recorder is not None:
            recorder.close()
        if server is not None:
            server.stop()
        if emulated is not None:
            emulated.close()


#: the physics loop's pause between steps while it catches up with the wall clock [s]
CATCH_UP_PAUSE = 1e-4
#: how long the plant's own check of its chain may take before it gives up [s]
SELF_CHECK_TIMEOUT = 60.0


def answered_from_inside(devices: EmulatedDevices, servo_id: int, timeout: float = SELF_CHECK_TIMEOUT) -> None:
    """Ask the devices just served, through their own transport, until ``servo_id`` answers (a PING
    on the pty, an SDO upload of the device type over the CAN bus). The ready line is printed only
    after that, so a controller that starts then finds a chain that is serving. PlantStartError if
    nothing answered within ``timeout``."""
    deadline = time.monotonic() + timeout
    while not devices.answers(servo_id):
        if time.monotonic() > deadline:
            raise PlantStartError(f"the plant's own chain did not answer within {timeout:g} s")
        time.sleep(0.05)


