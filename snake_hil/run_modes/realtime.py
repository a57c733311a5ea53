"""``realtime``: the controller against a robot on the wire -- a port and a NatNet host -- on the
wall clock. Usually the plant process of ``snake-hil hil`` (PyBullet, the emulated chain on a
pty, the NatNet server on loopback), but any port URL and mocap host will do."""

from __future__ import annotations

from pathlib import Path

from snake_hil.loop import ProgressCallback, RunResult, RunSteps, loop_steps, run_to_end
from snake_hil.model.geometry import PAPER_L_B, PAPER_L_F, PAPER_L_G, PAPER_L_W
from snake_hil.robot.io import on_the_wire
from snake_hil.run_modes import RunOptions
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.scenario import Scenario
from snake_hil.wire.wiring import AnyWiring


def run_on_wire(scenario: Scenario, out_root: str | Path, port: str, mocap: str, wiring: AnyWiring, *,
                mode: str = "realtime", progress: ProgressCallback | None = None, setup: RunSetup | None = None,
                mocap_interface: str | None = None, mocap_frame_port: str = "announced",
                can_trace: str = "asc", record: bool = True) -> RunResult:
    """Everything that can fail before torque is checked first; then the run loop on the wall clock."""
    options = RunOptions(Path(out_root), wiring, port, mocap, mocap_interface, progress, mocap_frame_port,
                         can_trace, record)
    return run_to_end(steps_with(scenario, setup or prepare(scenario), options, mode))


def steps_with(scenario: Scenario, setup: RunSetup, options: RunOptions, mode: str = "realtime") -> RunSteps:
    """The run loop on the wall clock against ``options.port`` and ``options.mocap`` (``mode``: the
    name the run folder records), one tick at a time (:func:`snake_hil.loop.loop_steps`)."""
    if options.port is None:
        raise ValueError(f"the {mode} mode needs a port (--port)")
    if mode == "robot" and not options.mocap:
        raise ValueError("the robot mode needs the Motive host (--mocap HOST[:PORT])")
    robot = on_the_wire(mode, scenario, setup, options.wiring, options.port, options.mocap or "127.0.0.1",
                        options.mocap_interface, options.mocap_frame_port)
    robot.can_trace = options.can_trace
    robot.on_start = options.on_start
    robot.faults = options.faults
    robot.urdf = committed_urdf(scenario)  # the model the recording shows the robot with
    return loop_steps(scenario, setup, robot, options.out, options.progress, options.record)


def committed_urdf(scenario: Scenario) -> str | None:
    """The repository's URDF of the scenario's robot (``urdf/snake{n}.urdf``), if its dimensions are
    the paper's, which those files are generated with; else None (the recording has no model). A
    controller process loads nothing of the simulator, its URDF generator included."""
    r = scenario.robot
    paper = (PAPER_L_F, PAPER_L_B, PAPER_L_G, PAPER_L_W)
    if any(abs(a - b) > 1e-12 for a, b in zip((r.l_f, r.l_b, r.l_g, r.l_w), paper, strict=True)):
        return None
    path = Path(__file__).resolve().parents[2] / "urdf" / f"snake{r.n}.urdf"
    return path.read_text(encoding="utf-8") if path.is_file() else None


def steps(scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunSteps:
    """The ``realtime`` run mode (see :mod:`snake_hil.run_modes`)."""
    return steps_with(scenario, setup, options, "realtime")
