"""What a run derives from its scenario before the first tick: the path and the reference table.

The paper's offline step: the head's path (serpenoid or points) and the look-up table of the
desired posture (every tracked point on the path at its chord distance), built by bisection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from snake_hil.control.controller import PathTrackingController
from snake_hil.control.pitch import PitchController
from snake_hil.model.geometry import ChainGeometry, FloatArray
from snake_hil.model.modes import ModeSet
from snake_hil.reference.paths import (
    ArcLengthPath,
    PlacementError,
    SerpenoidParams,
    path_from_points,
    serpenoid_path,
    serpenoid_range,
)
from snake_hil.reference.placement import ReferenceTable, minimum_head_arc, reference_table
from snake_hil.scenario import Scenario, reference_end


@dataclass(frozen=True)
class RunSetup:
    """Everything a run derives from its scenario before the first tick."""

    scenario: Scenario
    geom: ChainGeometry
    path: ArcLengthPath
    head_start: float
    reference: ReferenceTable

    def controller(self) -> PathTrackingController:
        return PathTrackingController(self.geom, self.scenario.controller, self.reference, self.scenario.pitch)

    def start_posture(self) -> tuple[FloatArray, FloatArray, tuple[int, ...]]:
        """Where a simulated robot is placed at t = 0: q on the path, the pitch set-points of the
        mode in force at t = 0, and that mode's grounded links."""
        q0 = self.reference.sample(0.0).q_d
        grounded = ModeSet.for_robot(self.geom.n).by_number(self.scenario.controller.start_mode).grounded
        psi0 = PitchController(self.geom.n, self.scenario.pitch).setpoints(self.geom, q0, grounded)
        return q0, psi0, grounded

    def reference_curve(self, duration: float | None = None) -> FloatArray:
        """Points of the path from the tail at t = 0 to the head at ``duration`` (for figures)."""
        end = self.scenario.run.duration if duration is None else duration
        s_tail = float(self.reference.posture.arc[0, -1])
        s_head = self.head_start + self.scenario.reference.speed * end
        out: FloatArray = self.path.position(np.linspace(s_tail, s_head, 2000))
        return out


def build_path(scenario: Scenario) -> tuple[ArcLengthPath, float]:
    """The reference path and the head's arc length on it at t = 0."""
    ref = scenario.reference
    geom = scenario.robot
    if ref.path == "serpenoid":
        params = SerpenoidParams(ref.alpha, ref.period, ref.x0, ref.y0, ref.nu0)
        s_min, s_max = serpenoid_range(geom.n, geom.link_length, ref.speed * reference_end(scenario))
        return serpenoid_path(params, s_min, s_max), 0.0
    assert ref.points is not None
    path = path_from_points(np.asarray(ref.points, dtype=float))
    start = ref.head_start if ref.head_start is not None else minimum_head_arc(path, geom.n, geom.link_length)
    return path, start


def prepare(scenario: Scenario) -> RunSetup:
    """Build the path and the reference look-up table (the paper's offline bisection).

    Raises PlacementError naming the scenario file when the body does not fit the path."""
    try:
        path, head_start = build_path(scenario)
        table_dt = scenario.reference.table_dt or scenario.run.control_period
        t_end = scenario.run.duration + scenario.controller.switch_period
        table = reference_table(
            path, scenario.robot.n, scenario.robot.link_length, head_start, scenario.reference.speed, t_end, table_dt
        )
    except PlacementError as err:
        raise PlacementError(f"{scenario.source}: {err}" if scenario.source else str(err)) from None
    return RunSetup(scenario, scenario.robot, path, head_start, table)
