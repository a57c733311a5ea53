"""``direct``: the paper's controller on the PyBullet plant's servo interface, virtual clock.

No bus and no motion capture: the head pose comes from ground truth and the joint angles from
the servo model's (quantised) encoders; the yaw joints take the controller's u as Goal Velocity
(velocity mode) or integrated into Goal Position (position mode, ``[run] yaw_command``); the
pitch joints run in velocity mode driven by the PI law (16) towards the set-points of the mode
in force. The plant's ground truth (loads, wheel slip, contacts) is recorded every tick to
``plant.csv`` and summarised against the commanded modes (:mod:`snake_hil.ground_truth`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.control.controller import ControlOutput
from snake_hil.ground_truth import add_ground_truth
from snake_hil.loop import ProgressCallback, RunResult, RunSteps, loop_steps, run_to_end
from snake_hil.model.actuator import ActuatorMode
from snake_hil.model.geometry import FloatArray
from snake_hil.recording.mcap_run import PlantTruth
from snake_hil.robot.actuation import ActuationStage
from snake_hil.robot.interface import RobotInterface
from snake_hil.run_modes import RunOptions, plant_truth
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.runs import GROUND_TRUTH_NAME
from snake_hil.scenario import Scenario
from snake_hil.scenario.draw import draw


class DirectRobot(RobotInterface):
    """The run loop's view of the PyBullet plant: its servo bank and ground truth."""

    run_mode = "direct"

    def __init__(self, scenario: Scenario, setup: RunSetup) -> None:
        from snake_hil.sim.world import plant_for  # the simulator only where a mode simulates

        self.setup = setup
        self.n = setup.geom.n
        self.draw = draw(scenario)
        self.plant = plant_for(scenario, self.draw, setup.obstacle_solids())
        self.actuation = ActuationStage(scenario, setup.geom)
        q0, psi0, grounded = setup.start_posture()
        q0 = q0 + np.asarray(self.draw.start_offset)  # where this run puts the robot down
        self.plant.put_down(q0, psi0)
        self.actuation.schedule.start(grounded, psi0)
        bank = self.plant.servos
        self._yaw_by_position = scenario.run.yaw_command == "position"
        bank.set_mode(slice(None), ActuatorMode.VELOCITY)
        if self._yaw_by_position:
            bank.set_mode(slice(0, self.n - 1), ActuatorMode.POSITION)
        start = bank.present_position[: self.n - 1]  # goals = where the joints are, as at torque on
        self.actuation.restart_goals(start)
        bank.set_goal_position(slice(0, self.n - 1), start)
        bank.set_torque(slice(None), True)
        self.recorder: Any = None
        self._measured: tuple[FloatArray, FloatArray, FloatArray] | None = None

    def open_records(self, run_dir: Path) -> None:
        """Called by the run loop once the folder exists: the plant's ground truth goes to plant.csv."""
        from snake_hil.sim.ground_truth import GroundTruthRecorder

        self.recorder = GroundTruthRecorder(self.plant, run_dir / GROUND_TRUTH_NAME)

    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        positions = self.plant.servos.present_position
        self._measured = (self.plant.head_pose(), positions[: self.n - 1], positions[self.n - 1 :])
        return self._measured

    def apply(self, t: float, dt: float, out: ControlOutput) -> None:
        bank = self.plant.servos
        n = self.n
        assert self._measured is not None, "measure() before apply()"
        command = self.actuation.command(t, dt, *self._measured, out)
        if self._yaw_by_position:
            bank.set_goal_position(slice(0, n - 1), command.yaw_goal)
        else:
            bank.set_goal_velocity(slice(0, n - 1), command.yaw_rate)
        bank.set_goal_velocity(slice(n - 1, None), command.pitch_rate)
        if self.recorder is not None:
            self.recorder.record(t)  # the state the controller measured at t
        self.plant.advance(dt)

    def truth(self) -> PlantTruth | None:
        """The plant's state the controller measured this tick, for the run's recording."""
        return plant_truth(self.recorder)

    def summary(self) -> dict[str, Any]:
        return {
            "physics_time_step_s": self.plant.physics.time_step,
            "pitch_pattern": self.actuation.pitch.config.pattern,
            "pitch_setpoint_updates": self.actuation.schedule.updates,
            "yaw_command": "position" if self._yaw_by_position else "velocity",
            "draw": self.draw.as_dict(),
        }

    def deactivate(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self.plant.close()


def run_direct(scenario: Scenario, out_root: str | Path, progress: ProgressCallback | None = None,
               setup: RunSetup | None = None, record: bool = True) -> RunResult:
    """The controller on the PyBullet plant's servo interface, w from ground truth."""
    return run_to_end(direct_steps(scenario, out_root, progress, setup, record))


def direct_steps(scenario: Scenario, out_root: str | Path, progress: ProgressCallback | None = None,
                 setup: RunSetup | None = None, record: bool = True) -> RunSteps:
    """:func:`run_direct` one tick at a time (:func:`snake_hil.loop.loop_steps`)."""
    setup = setup or prepare(scenario)
    robot = DirectRobot(scenario, setup)
    robot.urdf = robot.plant.urdf_path.read_text(encoding="utf-8")
    return loop_steps(scenario, setup, robot, out_root, progress, record).then(
        lambda result: add_ground_truth(result, scenario))


def steps(scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunSteps:
    """The ``direct`` run mode (see :mod:`snake_hil.run_modes`)."""
    return direct_steps(scenario, options.out, options.progress, setup, options.record)
