"""``lockstep``: the robot on the wire, in one process, on a virtual clock, as fast as it goes.

The PyBullet plant's servos answer the Dynamixel protocol from an emulated chain behind an
in-process port (the unmodified SDK's packet code runs over it), and NatNet datagrams of the
plant's head, made by the emulator's frame maker, are handed to the controller's mocap source
(:class:`~snake_hil.emulator.natnet.feed.InProcessFrameFeed`). The controller side is
:class:`~snake_hil.robot.io.WiredRobot` exactly as against the robot; declared faults act on the
emulated transports.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from snake_hil.clock import VirtualClock
from snake_hil.emulator.natnet.feed import InProcessFrameFeed
from snake_hil.emulator.natnet.server import MocapConfig
from snake_hil.emulator.natnet.sources import ScriptedPointer
from snake_hil.ground_truth import add_ground_truth
from snake_hil.loop import ProgressCallback, RunResult, RunSteps, loop_steps, run_to_end
from snake_hil.recording.mcap_run import PlantTruth
from snake_hil.robot.io import InstantPacer, Pacer, WiredRobot, chain_for, check_wiring
from snake_hil.robot.mocap import MocapClientConfig, MocapSource
from snake_hil.run_modes import RunOptions, plant_truth
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.runs import GROUND_TRUTH_NAME
from snake_hil.scenario import Scenario
from snake_hil.wire.wiring import AnyWiring


class LockstepRobot(WiredRobot):
    """WiredRobot on the in-process emulated robot, which also records the plant's ground truth."""

    def __init__(self, *args: Any, plant: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.plant = plant
        self.recorder: Any = None
        #: called at the safe stop: the physics no longer follows the packets
        self.end_ticks: Any = None

    def open_records(self, run_dir: Path) -> None:
        from snake_hil.sim.ground_truth import GroundTruthRecorder

        super().open_records(run_dir)
        self.recorder = GroundTruthRecorder(self.plant, run_dir / GROUND_TRUTH_NAME)

    def truth(self) -> PlantTruth | None:
        """The plant's state the controller measured this tick, for the run's recording."""
        return plant_truth(self.recorder)

    def deactivate(self) -> None:
        if self.end_ticks is not None:
            self.end_ticks()  # the safe stop's writes do not move the physics (no tick is recorded)
        super().deactivate()
        if self.recorder is not None:
            self.recorder.close()


def lockstep_io(scenario: Scenario, setup: RunSetup, wiring: AnyWiring, pacer: Pacer | None = None) -> LockstepRobot:
    """The emulated robot (:class:`~snake_hil.emulator.robot.EmulatedRobot`, in process) and the
    controller's WiredRobot on it, sharing one virtual clock.

    On CiA 402 drives each tick's RPDOs are handled before the physics steps
    (:meth:`~snake_hil.emulator.devices.EmulatedDevices.settle`), so a run is as repeatable as on the
    Dynamixel chain. ``pacer``: as fast as it goes by default; a
    :class:`~snake_hil.robot.io.WallPacer` paces the ticks to the wall clock (``snake-hil drive``: a
    person steers it)."""
    from snake_hil.emulator.faults import InProcessFaults
    from snake_hil.emulator.robot import EmulatedRobot  # the emulator only where a mode emulates

    check_wiring(scenario, wiring)
    clock = VirtualClock()
    measured = [False]  # this tick's ground truth is recorded (before its first physics step)
    running = [False]  # the first tick has been advanced (configuration writes do not move the physics)
    tick = [0.0, 0.0]  # this tick's time and the clock when it began (the clock may run ahead of ticks)

    def record_measured() -> None:
        if not measured[0] and robot.recorder is not None:
            robot.recorder.record(plant.time)  # the state the controller measured, before the step
        measured[0] = True

    def catch_up(now: float) -> None:
        """A packet leaves the host at ``now``: the physics first runs the whole steps before it, so
        a command acts from when it was sent (behind a slow read: the USB latency timer)."""
        sent = tick[0] + now - tick[1]  # the tick's time plus how long after its start the packet left
        steps = math.floor((sent - plant.time) / plant.physics.time_step + 1e-9)
        if steps > 0 and running[0]:
            record_measured()
            plant.advance(steps * plant.physics.time_step)

    emulated = EmulatedRobot(scenario, setup, wiring, "in_process", clock, on_write=catch_up)
    plant, devices, run = emulated.plant, emulated.devices, emulated.run
    assert devices is not None
    try:
        chain = chain_for(scenario, wiring, devices.url, transport=devices.controller_transport, run_clock=clock)
        source, feed = _mocap(scenario, run, plant, clock)
    except BaseException:
        emulated.close()
        raise
    injector = emulated.fault_injector(feed.maker)

    def advance(t: float) -> None:
        record_measured()
        measured[0], running[0] = False, True
        if not devices.settle():  # this tick's commands are in force before the physics steps
            raise RuntimeError("lockstep: the emulated devices did not take the tick's frames within 1 s")
        injector.tick(t)
        plant.advance(t - plant.time)
        clock.advance_to(t)
        devices.tick(t)  # the devices' own time (watchdogs, heartbeats), the physics at rest
        feed.capture(plant.time)
        tick[:] = [t, clock.now()]

    extra = {"draw": run.as_dict(), **({"bus": wiring.bus} if wiring.bus != "dynamixel" else {})}
    robot = LockstepRobot("lockstep", scenario, setup, chain, source, pacer or InstantPacer(), advance=advance,
                       on_close=emulated.close, extra_summary=extra, plant=plant)
    robot.end_ticks = lambda: running.__setitem__(0, False)
    injector.events = lambda t, kind, **data: robot.event(kind, **data)
    robot.faults = InProcessFaults(injector)  # a script's faults: the same injector, from its next tick
    return robot


def _mocap(scenario: Scenario, run: Any, plant: Any, clock: VirtualClock) -> tuple[MocapSource, InProcessFrameFeed]:
    """The controller's mocap source fed in-process with the plant's head, the first frame captured."""
    config = MocapConfig(position_noise=run.mocap_position_noise, yaw_noise=run.mocap_yaw_noise, seed=run.mocap_seed,
                         latency=run.physics.mocap_latency, jitter=run.physics.mocap_jitter)
    source = MocapSource(MocapClientConfig(up_axis=config.up_axis, offset=config.offset), clock)
    feed = InProcessFrameFeed(plant.head_pose_3d_at, config, clock, source.attach_in_process(),
                              pointer=ScriptedPointer.for_scenario(scenario))
    feed.capture()
    return source, feed


def run_lockstep(scenario: Scenario, out_root: str | Path, wiring: AnyWiring, progress: ProgressCallback | None = None,
                 setup: RunSetup | None = None, can_trace: str = "asc", record: bool = True) -> RunResult:
    return run_to_end(lockstep_steps(scenario, out_root, wiring, progress, setup, can_trace, record))


def lockstep_steps(scenario: Scenario, out_root: str | Path, wiring: AnyWiring,
                   progress: ProgressCallback | None = None, setup: RunSetup | None = None, can_trace: str = "asc",
                   record: bool = True) -> RunSteps:
    """:func:`run_lockstep` one tick at a time (:func:`snake_hil.loop.loop_steps`)."""
    setup = setup or prepare(scenario)
    robot = lockstep_io(scenario, setup, wiring)
    robot.can_trace = can_trace
    robot.urdf = robot.plant.urdf_path.read_text(encoding="utf-8")
    return loop_steps(scenario, setup, robot, out_root, progress, record).then(
        lambda result: add_ground_truth(result, scenario))


def steps(scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunSteps:
    """The ``lockstep`` run mode (see :mod:`snake_hil.run_modes`)."""
    return lockstep_steps(scenario, options.out, options.wiring, options.progress, setup, options.can_trace,
                          options.record)
