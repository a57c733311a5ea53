"""The ways to run a scenario, by name: kinematic, direct, lockstep, realtime, robot.

Each mode is one module of this package with a ``steps(scenario, setup, options)`` function giving
the run one tick at a time (:class:`snake_hil.loop.RunSteps`: the loop of
:func:`snake_hil.loop.loop_steps` and what the mode does after it), and
one line of :data:`_MODES` naming it (``"module:function"``), imported only when the mode runs --
as pyserial's URL handlers and python-can's ``BACKENDS`` are -- so a controller process on the
robot loads no emulator or simulator code by listing the modes. The command line's ``--mode``
and the help text come from here; :func:`register` adds one at run time (a test's own). A mode
builds the robot the run loop talks to (a :class:`~snake_hil.loop.ControlIO`) and runs the loop.

This is the top layer: a mode may compose anything -- the controller and the robot I/O on one
side, the emulators and the simulator on the other.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # listing the modes (the CLI's parser) imports none of these
    from snake_hil.loop import ProgressCallback, RunResult, RunSteps
    from snake_hil.recording.mcap_run import PlantTruth
    from snake_hil.run_setup import RunSetup
    from snake_hil.scenario import Scenario
    from snake_hil.scenario.faults import FaultPort
    from snake_hil.wire.wiring import AnyWiring


def plant_truth(recorder: Any) -> PlantTruth | None:
    """The last state a plant's ground-truth recorder (:mod:`snake_hil.sim.ground_truth`) wrote, for
    the run's recording; None before its first row."""
    from snake_hil.recording.mcap_run import PlantTruth

    last = None if recorder is None else recorder.last
    return None if last is None else PlantTruth(**last)


@dataclass(frozen=True)
class RunOptions:
    """What a run needs beyond its scenario: where to write, and the wire for modes that use one."""

    out: Path
    wiring: AnyWiring
    port: str | None = None
    mocap: str | None = None
    mocap_interface: str | None = None
    progress: ProgressCallback | None = None
    #: unicast frames from the announced data port, or from the first frame's (MocapClientConfig.frame_port)
    mocap_frame_port: str = "announced"
    #: the CAN trace's format on a CANopen chain: "asc" or "blf" (CanopenChain.trace_formats)
    can_trace: str = "asc"
    #: write run.mcap (snake_hil.recording)
    record: bool = True
    #: where a mode says what it started (hil: the plant process's ready line); None: the log only
    announce: Callable[[str], None] | None = None
    #: called when the run's clock starts, t = 0, torque on (hil: the plant's faults count from it)
    on_start: Callable[[], None] | None = None
    #: where a script's faults go on a robot emulated in another process (hil: the plant process)
    faults: FaultPort | None = None


@dataclass(frozen=True)
class RunMode:
    """One way to run a scenario."""

    name: str
    #: one line for ``snake-hil run --help``
    summary: str
    #: ``steps(scenario, setup, options)``, or ``"module:function"`` naming it (imported on use): a
    #: generator of the loop's progress (:data:`~snake_hil.loop.RunSteps`), or a plain function
    #: returning the result (a mode no script can step)
    target: Callable[[Scenario, RunSetup, RunOptions], RunSteps | RunResult] | str
    #: needs ``--port`` and ``--mocap`` (a robot on the wire, emulated in another process or real)
    on_the_wire: bool = False
    #: simulates the robot with PyBullet in this process (a GUI plant needs a display here)
    physics: bool = False
    #: the order modes are listed in
    order: int = 100
    #: runs its plant in a process of its own (``snake-hil hil``'s default; never a ``sweep`` or ``hil --mode``)
    plant_process: bool = False
    #: the target returns :class:`~snake_hil.loop.RunSteps` (a script can step it), not a whole run
    steppable: bool = False


    def _function(self) -> Callable[[Scenario, RunSetup, RunOptions], RunSteps | RunResult]:
        target = self.target
        if isinstance(target, str):
            module, _, function = target.partition(":")
            target = getattr(importlib.import_module(module), function)
        assert callable(target)
        return target

    def run(self, scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunResult:
        """Run ``scenario`` in this mode to its end (its module imported now, if named)."""
        from snake_hil.loop import RunResult, run_to_end

        outcome = self._function()(scenario, setup, options)
        return outcome if isinstance(outcome, RunResult) else run_to_end(outcome)

    def steps(self, scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunSteps:
        """The run in this mode one tick at a time (a script's session steps it); TypeError for a
        mode whose function runs it whole."""
        if not self.steppable:
            raise TypeError(f"the {self.name} run mode runs whole: a script cannot step it")
        from snake_hil.loop import RunSteps

        steps = self._function()(scenario, setup, options)
        assert isinstance(steps, RunSteps), f"the {self.name} run mode's steps gave {type(steps).__name__}"
        return steps


_MODES: dict[str, RunMode] = {mode.name: mode for mode in (
    RunMode("kinematic", "the paper's kinematic model as the plant, virtual clock",
            "snake_hil.run_modes.kinematic:steps", order=0, steppable=True),
    RunMode("direct", "PyBullet with the controller on its servo model (ground-truth head pose), virtual clock",
            "snake_hil.run_modes.direct:steps", physics=True, order=10, steppable=True),
    RunMode("lockstep", "PyBullet + emulated chain (real SDK packet code) + NatNet datagrams, one process, "
            "virtual clock", "snake_hil.run_modes.lockstep:steps", physics=True, order=20, steppable=True),
    RunMode("realtime", "against --port and --mocap (the plant process of `hil`), wall clock",
            "snake_hil.run_modes.realtime:steps", on_the_wire=True, order=30, steppable=True),
    RunMode("robot", "the physical robot at --port with the Motive host at --mocap, wall clock",
            "snake_hil.run_modes.robot:steps", on_the_wire=True, order=40, steppable=True),
    RunMode("hil", "the plant in a process of its own (a pty or a loopback CAN group, NatNet on loopback) and "
            "the controller in real time against it, wall clock", "snake_hil.run_modes.hil:steps", physics=True,
            order=50, plant_process=True, steppable=True),
)}


def register(mode: RunMode) -> RunMode:
    if mode.name in _MODES and _MODES[mode.name] is not mode:
        raise ValueError(f"two run modes named {mode.name!r}")
    _MODES[mode.name] = mode
    return mode


def modes() -> dict[str, RunMode]:
    """Every run mode, by name, in their listing order (none of their modules imported)."""
    return dict(sorted(_MODES.items(), key=lambda item: (item[1].order, item[0])))


def get(name: str) -> RunMode:
    known = modes()
    if name not in known:
        raise KeyError(f"no run mode {name!r} (known: {', '.join(known)})")
    return known[name]
