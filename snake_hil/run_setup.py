"""What a run derives from its scenario before the first tick: the path and the reference.

The paper's offline step: the head's path (serpenoid or points) and the look-up table of the
desired posture (every tracked point on the path at its chord distance), built by bisection. With
``[reference] online = true`` the same path feeds the online reference instead (no table), and with
``path = "live"`` the path grows while running from a live source (:mod:`snake_hil.robot.live`,
opened by the run loop when the run starts).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from snake_hil.control.controller import PathTrackingController
from snake_hil.control.pitch import PitchController
from snake_hil.model.geometry import ChainGeometry, FloatArray
from snake_hil.model.modes import ModeSet
from snake_hil.reference.online import ConstantSpeed, GrowingPath, LiveLimits, LivePath, OnlineReference
from snake_hil.reference.paths import (
    DEFAULT_NODE_SPACING,
    ArcLengthPath,
    PlacementError,
    SerpenoidParams,
    path_from_points,
    serpenoid_path,
    serpenoid_range,
)
from snake_hil.reference.placement import Reference, minimum_head_arc, reference_table
from snake_hil.scenario import Scenario, reference_end
from snake_hil.scenario.obstacles import CORRIDOR_MARGIN, Solid, obstacle_solids


@dataclass(frozen=True)
class RunSetup:
    """Everything a run derives from its scenario before the first tick."""

    scenario: Scenario
    geom: ChainGeometry
    #: the path (a live path: the one that grows while running)
    path: ArcLengthPath | GrowingPath
    head_start: float
    reference: Reference
    #: path = "live": the path and schedule the live source feeds
    live: LivePath | None = None
    #: path = "live", keyboard: what reads the keys, run time -> {key code: state bits} (the PyBullet
    #: GUI's, or a script: :mod:`snake_hil.robot.live`)
    key_reader: Callable[[float], Mapping[int, int]] | None = None

    def with_keys(self, reader: Callable[[float], Mapping[int, int]]) -> RunSetup:
        """This setup with the keyboard that steers a ``live_source = "keyboard"`` path."""
        return dataclasses.replace(self, key_reader=reader)

    def controller(self) -> PathTrackingController:
        scenario = self.scenario
        return PathTrackingController(self.geom, scenario.controller.with_plant(scenario.plant), self.reference,
                                      scenario.pitch)

    def start_posture(self) -> tuple[FloatArray, FloatArray, tuple[int, ...]]:
        """Where a simulated robot is placed at t = 0: q on the path, the pitch set-points of the
        mode in force at t = 0, and that mode's grounded links."""
        q0 = self.reference.sample(0.0).q_d
        grounded = ModeSet.for_robot(self.geom.n).by_number(self.scenario.controller.start_mode).grounded
        psi0 = PitchController(self.geom.n, self.scenario.pitch).setpoints(self.geom, q0, grounded)
        return q0, psi0, grounded

    def obstacle_solids(self) -> list[Solid]:
        """The solids of the scenario's obstacles; a corridor that follows the reference runs from
        ``CORRIDOR_MARGIN`` behind the tail at t = 0 to as far ahead of the head at the end of the run."""
        if not self.scenario.obstacles:
            return []
        if not isinstance(self.path, ArcLengthPath):  # a live path: no corridor follows it
            return obstacle_solids(self.scenario.obstacles)
        s_tail = float(self.reference.start_arcs[-1])
        s_head = self.head_start + self.scenario.reference.speed * self.scenario.run.duration
        return obstacle_solids(self.scenario.obstacles,
                               (self.path, s_tail - CORRIDOR_MARGIN, s_head + CORRIDOR_MARGIN))

    def reference_curve(self, duration: float | None = None) -> FloatArray:
        """Points of the path from the tail at t = 0 to the head at ``duration`` (for figures). A
        live path as far as it is known in this process: all of it after the run, only the start
        before (the figures add the log's desired head trajectory where the curve ends short)."""
        end = self.scenario.run.duration if duration is None else duration
        if self.live is not None:
            s_tail = float(self.reference.start_arcs[-1])
            s_head = min(self.live.schedule.at(end)[0], self.live.path.s_max)
            curve: FloatArray = self.live.path.position(np.linspace(s_tail, s_head, 2000))
            return curve
        s_tail = float(self.reference.start_arcs[-1])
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
    """Build the path and the reference: the look-up table (the paper's offline bisection), or the
    online reference (``online = true``, ``path = "live"``).

    Raises PlacementError naming the scenario file when the body does not fit the path."""
    ref, n, link_length = scenario.reference, scenario.robot.n, scenario.robot.link_length
    t_end = scenario.run.duration + scenario.controller.switch_period
    if ref.path == "live":  # the body starts on the paper's serpenoid behind (x0, y0), as in every run
        params = SerpenoidParams(ref.alpha, ref.period, ref.x0, ref.y0, ref.nu0)
        behind, _ = serpenoid_range(n, link_length, 0.0)
        start = GrowingPath.from_path(serpenoid_path(params, behind, DEFAULT_NODE_SPACING), s_to=0.0)
        live = LivePath(start, LiveLimits(ref.live_spacing, ref.live_max_speed, ref.live_delay))
        online = OnlineReference(live.path, live.schedule, n, link_length, t_end)
        return RunSetup(scenario, scenario.robot, live.path, 0.0, online, live)
    try:
        path, head_start = build_path(scenario)
        reference: Reference
        if ref.online:
            reference = OnlineReference(GrowingPath.from_path(path), ConstantSpeed(head_start, ref.speed), n,
                                        link_length, t_end)
        else:
            table_dt = ref.table_dt or scenario.run.control_period
            reference = reference_table(path, n, link_length, head_start, ref.speed, t_end, table_dt)
    except PlacementError as err:
        raise PlacementError(f"{scenario.source}: {err}" if scenario.source else str(err)) from None
    return RunSetup(scenario, scenario.robot, path, head_start, reference)
