"""``kinematic``: the paper's kinematic model (Sec. IV) as the plant, on a virtual clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from snake_hil.control.controller import ControlOutput
from snake_hil.loop import ProgressCallback, RunResult, RunSteps, loop_steps, run_to_end
from snake_hil.model.geometry import FloatArray
from snake_hil.model.kernels import TickKernels
from snake_hil.robot.actuation import ActuationStage
from snake_hil.robot.interface import RobotInterface
from snake_hil.run_modes import RunOptions
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.scenario import Scenario


class KinematicRobot(RobotInterface):
    """The paper's model as a simulated robot: the no-sideslip constraints of the mode in force
    integrated over each control period (zero-order hold). psi is 0: the model has no pitch."""

    run_mode = "kinematic"

    def __init__(self, setup: RunSetup) -> None:
        self.geom = setup.geom
        self._kernels = TickKernels(setup.geom)
        self.q = setup.reference.sample(0.0).q_d.copy()
        self._psi = np.zeros(self.geom.n - 1)
        #: the same limits as every mode; the model has no pitch joints
        self.actuation = ActuationStage(setup.scenario, setup.geom, pitch_joints=False)
        self.actuation.restart_goals(self.q[3:])

    def measure(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        return self.q[:3], self.q[3:], self._psi

    def apply(self, t: float, dt: float, out: ControlOutput) -> None:
        command = self.actuation.command(t, dt, self.q[:3], self.q[3:], self._psi, out)
        self.q = self._kernels.step_zoh(self.q, command.yaw_rate, out.mask, dt)



def run_kinematic(scenario: Scenario, out_root: str | Path, progress: ProgressCallback | None = None,
                  setup: RunSetup | None = None, record: bool = True) -> RunResult:
    """Integrate the closed loop with the paper's kinematic model as the plant."""
    return run_to_end(kinematic_steps(scenario, out_root, progress, setup, record))


def kinematic_steps(scenario: Scenario, out_root: str | Path, progress: ProgressCallback | None = None,
                    setup: RunSetup | None = None, record: bool = True) -> RunSteps:
    """:func:`run_kinematic` one tick at a time (:func:`snake_hil.loop.loop_steps`)."""
    from snake_hil.sim.urdf import urdf_of  # text only, and not in a robot-mode process

    setup = setup or prepare(scenario)
    plant = KinematicRobot(setup)
    r = scenario.robot
    plant.urdf = urdf_of(r.n, r.l_f, r.l_b, r.l_g, r.l_w)  # the model run.mcap shows the robot with
    return loop_steps(scenario, setup, plant, out_root, progress, record)


def steps(scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunSteps:
    """The ``kinematic`` run mode (see :mod:`snake_hil.run_modes`)."""
    return kinematic_steps(scenario, options.out, options.progress, setup, options.record)
