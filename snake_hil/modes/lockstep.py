"""``lockstep``: the robot on the wire, in one process, on a virtual clock, as fast as it goes.

The PyBullet plant's servos answer the Dynamixel protocol from an emulated chain behind an
in-process port (the unmodified SDK's packet code runs over it), and NatNet datagrams of the
plant's head, made by the emulator's frame maker, are handed to the controller's mocap source
(:class:`~snake_hil.emulator.natnet.feed.InProcessFrameFeed`). The controller side is
:class:`~snake_hil.robot.io.RobotIO` exactly as against the robot; declared faults act on the
emulated transports.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.clock import VirtualClock
from snake_hil.emulator.dynamixel.bus import EmulatedBus
from snake_hil.emulator.dynamixel.ports import in_process_url
from snake_hil.emulator.faults import FaultInjector
from snake_hil.emulator.natnet.feed import InProcessFrameFeed
from snake_hil.emulator.natnet.server import MocapConfig
from snake_hil.emulator.natnet.sources import ScriptedPointer
from snake_hil.ground_truth import add_ground_truth
from snake_hil.loop import ProgressCallback, RunResult, run_loop
from snake_hil.modes import RunOptions, plant_truth
from snake_hil.recording.mcap_run import PlantTruth
from snake_hil.robot.io import InstantPacer, Pacer, RobotIO, chain_for, check_wiring
from snake_hil.robot.mocap import MocapClientConfig, MocapSource
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.runs import GROUND_TRUTH_NAME
from snake_hil.scenario import Scenario
from snake_hil.scenario.draw import draw
from snake_hil.wire.canopen.wiring import CanWiring
from snake_hil.wire.wiring import AnyWiring


class LockstepIO(RobotIO):
    """RobotIO on the in-process emulated robot, which also records the plant's ground truth."""

    def __init__(self, *args: Any, plant: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.plant = plant
        self.recorder: Any = None

    def open_records(self, run_dir: Path) -> None:
        from snake_hil.sim.ground_truth import GroundTruthRecorder

        super().open_records(run_dir)
        self.recorder = GroundTruthRecorder(self.plant, run_dir / GROUND_TRUTH_NAME)

    def truth(self) -> PlantTruth | None:
        """The plant's state the controller measured this tick, for the run's recording."""
        return plant_truth(self.recorder)

    def deactivate(self) -> None:
        super().deactivate()
        if self.recorder is not None:
            self.recorder.close()


def lockstep_io(scenario: Scenario, setup: RunSetup, wiring: AnyWiring, pacer: Pacer | None = None) -> LockstepIO:
    """The emulated robot and the controller's RobotIO on it, sharing one virtual clock.

    ``pacer``: as fast as it goes by default; a :class:`~snake_hil.robot.io.WallPacer` paces the
    ticks to the wall clock (``snake-hil drive``: a person steers it)."""
    from snake_hil.sim.world import plant_for  # the simulator only where a mode simulates

    check_wiring(scenario, wiring)
    if isinstance(wiring, CanWiring):
        return _canopen_lockstep_io(scenario, setup, wiring, pacer)
    run = draw(scenario)
    plant = plant_for(scenario, run, setup.obstacle_solids())
    try:
        q0, psi0, _ = setup.start_posture()
        plant.put_down(q0 + np.asarray(run.start_offset), psi0)
        clock = VirtualClock()
        backends = {name: plant.servos.handle(name) for name in plant.servos.names}
        bus = EmulatedBus(wiring, backends=backends)
        chain = chain_for(scenario, wiring, in_process_url(bus.chain, clock, wiring.baud, "lockstep"))
        source, feed = _mocap(scenario, run, plant, clock)
    except BaseException:
        plant.close()
        raise
    injector = FaultInjector(scenario.faults, bus, feed.maker, seeds=run.fault_seeds)

    def advance(t: float) -> None:
        if robot.recorder is not None:
            robot.recorder.record(plant.time)  # the state the controller measured, before the step
        injector.tick(t)
        plant.advance(t - plant.time)
        clock.advance_to(t)
        bus.chain.tick(t)
        feed.capture()

    robot = LockstepIO("lockstep", scenario, setup, chain, source, pacer or InstantPacer(), advance=advance,
                       on_close=plant.close, extra_summary={"draw": run.as_dict()}, plant=plant)
    injector.events = lambda t, kind, **data: robot.event(kind, **data)
    return robot


def _canopen_lockstep_io(scenario: Scenario, setup: RunSetup, wiring: CanWiring, pacer: Pacer | None) -> LockstepIO:
    """The lockstep robot on CiA 402 drives: the emulated drives and the controller's canopen client
    on one python-can virtual bus of this run's own, the drives' thread on the virtual clock. Each
    tick's RPDOs are handled before the physics steps (:meth:`CanDriveChain.settle`), so a run is
    as repeatable as on the Dynamixel chain."""
    import uuid

    import can

    from snake_hil.emulator.canopen.chain import CanDriveChain
    from snake_hil.emulator.canopen.drive import DriveConfig
    from snake_hil.sim.world import plant_for

    run = draw(scenario)
    plant = plant_for(scenario, run, setup.obstacle_solids())
    channel = f"snake_hil-lockstep-{uuid.uuid4().hex[:12]}"
    device_bus = controller_bus = None
    drives: CanDriveChain | None = None
    try:
        q0, psi0, _ = setup.start_posture()
        plant.put_down(q0 + np.asarray(run.start_offset), psi0)
        clock = VirtualClock()
        device_bus = can.Bus(interface="virtual", channel=channel)
        controller_bus = can.Bus(interface="virtual", channel=channel)
        configs = [DriveConfig.of(d) for d in wiring.servos]
        handles = {d.id: plant.servos.handle(d.joint) for d in wiring.servos}
        drives = CanDriveChain(device_bus, configs, handles, clock, tick_in_thread=False).start()
        chain = chain_for(scenario, wiring, "", transport=controller_bus)
        source, feed = _mocap(scenario, run, plant, clock)
    except BaseException:
        _close_can(drives, device_bus, controller_bus)
        plant.close()
        raise
    injector = FaultInjector(scenario.faults, None, feed.maker, seeds=run.fault_seeds, drives=drives)

    def advance(t: float) -> None:
        if robot.recorder is not None:
            robot.recorder.record(plant.time)
        if not drives.settle():  # this tick's RPDOs are in force before the physics steps
            raise RuntimeError("lockstep: the emulated drives did not take the tick's frames within 1 s")
        injector.tick(t)
        plant.advance(t - plant.time)
        clock.advance_to(t)
        drives.tick(t)  # the drives' own transitions on the virtual clock, the physics at rest
        feed.capture()

    def close() -> None:
        _close_can(drives, device_bus, controller_bus)
        plant.close()

    robot = LockstepIO("lockstep", scenario, setup, chain, source, pacer or InstantPacer(), advance=advance,
                       on_close=close, extra_summary={"draw": run.as_dict(), "bus": "canopen"}, plant=plant)
    injector.events = lambda t, kind, **data: robot.event(kind, **data)
    return robot


def _mocap(scenario: Scenario, run: Any, plant: Any, clock: VirtualClock) -> tuple[MocapSource, InProcessFrameFeed]:
    """The controller's mocap source fed in-process with the plant's head, the first frame captured."""
    config = MocapConfig(position_noise=run.mocap_position_noise, yaw_noise=run.mocap_yaw_noise, seed=run.mocap_seed)
    source = MocapSource(MocapClientConfig(up_axis=config.up_axis, offset=config.offset), clock)
    feed = InProcessFrameFeed(plant.head_pose_3d, config, clock, source.attach_in_process(),
                              pointer=ScriptedPointer.for_scenario(scenario))
    feed.capture()
    return source, feed


def _close_can(drives: Any, *buses: Any) -> None:
    if drives is not None:
        drives.stop()
    for bus in buses:
        if bus is not None:
            bus.shutdown()


def run_lockstep(scenario: Scenario, out_root: str | Path, wiring: AnyWiring, progress: ProgressCallback | None = None,
                 setup: RunSetup | None = None, can_trace: str = "asc", record: bool = True) -> RunResult:
    setup = setup or prepare(scenario)
    robot = lockstep_io(scenario, setup, wiring)
    robot.can_trace = can_trace
    robot.urdf = robot.plant.urdf_path.read_text(encoding="utf-8")
    result = run_loop(scenario, setup, robot, out_root, progress, record)
    add_ground_truth(result, scenario)
    return result


def run(scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunResult:
    """The ``lockstep`` run mode (see :mod:`snake_hil.modes`)."""
    return run_lockstep(scenario, options.out, options.wiring, options.progress, setup, options.can_trace,
                        options.record)
