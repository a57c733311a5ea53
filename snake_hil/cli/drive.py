"""``snake-hil drive``: steer the head with the keyboard in the PyBullet GUI; the body follows.

The scenario's robot, controller and obstacles are kept; its path is replaced by a live path from
the keyboard (``[reference] path = "live"``, ``live_source = "keyboard"``: arrow keys steer a target
ahead of the head, up/down change its speed, space stops it) and the run is the lockstep robot (the
emulated chain behind the real SDK packet code, NatNet frames) paced to the wall clock. A corridor
that followed the scenario's path keeps its walls where they were (its centre line becomes points).
Needs a display; where none is reachable it says so and exits before anything starts.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

from snake_hil.cli.common import (
    CommandError,
    Progress,
    add_run_flags,
    preflight,
    report,
    stop_runs_on_sigterm,
    wiring_for_run,
    with_duration,
)

if TYPE_CHECKING:
    from snake_hil.robot.io import Pacer
    from snake_hil.robot.live import KeyReader
    from snake_hil.scenario import Scenario

#: spacing of the points a followed corridor's centre line becomes [m]
CENTRE_LINE_SPACING = 0.01
#: how often the GUI's camera is moved to the head [s of run time]
CAMERA_PERIOD = 0.2


def register(sub: Any) -> None:
    drive = sub.add_parser(
        "drive", help="steer the head with the arrow keys in the PyBullet GUI; the body follows (needs a display)",
        description="Runs the scenario's robot, controller and obstacles with the head's path given live by the "
                    "keyboard: left/right turn the target ahead of the head, up/down change its speed, space stops "
                    "it. The lockstep robot, paced to the wall clock, in the PyBullet GUI.")
    drive.add_argument("scenario", type=Path, help="scenario TOML file (its path is replaced by the keyboard's)")
    drive.add_argument("--speed", type=float, help="the target's starting speed [m/s] (default: [reference] speed)")
    add_run_flags(drive)
    drive.set_defaults(handler=cmd_drive)


def keyboard_scenario(scenario: Scenario, speed: float | None = None) -> Scenario:
    """``scenario`` with its head path given by the keyboard, the GUI on, and a corridor that
    followed the scenario's path turned into one through points on that path."""
    import numpy as np

    from snake_hil.run_setup import prepare
    from snake_hil.scenario.obstacles import CORRIDOR_MARGIN

    setup = prepare(scenario)
    obstacles = []
    for spec in scenario.obstacles:
        if spec.follow_reference:
            s_tail = float(setup.reference.start_arcs[-1]) - CORRIDOR_MARGIN
            s_head = setup.head_start + scenario.reference.speed * scenario.run.duration + CORRIDOR_MARGIN
            count = max(3, int(np.ceil((s_head - s_tail) / CENTRE_LINE_SPACING)) + 1)
            centre = setup.path.position(np.linspace(s_tail, s_head, count))
            spec = dataclasses.replace(spec, follow_reference=False,
                                       points=tuple((round(float(x), 6), round(float(y), 6)) for x, y in centre))
        obstacles.append(spec)
    ref = scenario.reference
    live = dataclasses.replace(
        ref, path="live", live_source="keyboard", points=None, head_start=None, table_dt=None, online=False,
        speed=ref.speed if speed is None else speed,
    )
    if ref.path != "serpenoid":  # the body starts on the serpenoid behind the first point, heading along the path
        start = setup.path.position(np.array([setup.head_start]))[0]
        tangent = setup.path.tangent(np.array([setup.head_start]))[0]
        live = dataclasses.replace(live, x0=float(start[0]), y0=float(start[1]),
                                   nu0=float(np.arctan2(tangent[1], tangent[0])))
    return dataclasses.replace(scenario, reference=live, obstacles=tuple(obstacles),
                               plant=dataclasses.replace(scenario.plant, gui=True),
                               name=f"{scenario.name}-drive"[:100])


def cmd_drive(args: argparse.Namespace) -> int:
    from snake_hil.scenario import load_scenario
    from snake_hil.sim.world import display_problem

    scenario = with_duration(load_scenario(args.scenario), args.duration)
    limit = 0.9 * scenario.reference.live_max_speed
    if args.speed is not None and not 0 < args.speed <= limit:
        raise CommandError(f"--speed {args.speed}: must be in (0, {limit:g}] m/s (0.9 [reference] live_max_speed)")
    problem = display_problem()
    if problem is not None:
        raise CommandError(
            f"snake-hil drive opens the PyBullet GUI and needs a display: {problem}. Without one, give the head "
            'a live path over UDP instead: [reference] path = "live", live_source = "udp" (README "Narrow spaces '
            'and live steering")'
        )
    driven = keyboard_scenario(scenario, args.speed)
    wiring = wiring_for_run(driven, args.bus)
    preflight(driven, True, not args.no_plots)
    stop_runs_on_sigterm()
    return drive(driven, wiring, args.out, args.no_plots, can_trace=args.can_trace, record=not args.no_recording)


def drive(scenario: Scenario, wiring: Any, out: Path, no_plots: bool, keys: KeyReader | None = None,
          pacer: Pacer | None = None, can_trace: str = "asc", record: bool = True) -> int:
    """Run the keyboard-driven scenario, paced to the wall clock, with the GUI's keyboard; the run's
    report. ``keys`` and ``pacer`` replace the GUI's keyboard and the wall clock (headless tests:
    :class:`~snake_hil.robot.live.ScriptedKeys` and the lockstep pacer)."""
    from snake_hil.ground_truth import add_ground_truth
    from snake_hil.loop import run_loop
    from snake_hil.robot.io import WallPacer
    from snake_hil.run_modes.lockstep import lockstep_io
    from snake_hil.run_setup import prepare

    setup = prepare(scenario)
    robot = lockstep_io(scenario, setup, wiring, pacer=pacer or WallPacer())
    robot.can_trace = can_trace
    plant = robot.plant
    setup = setup.with_keys(keys or (lambda now: plant.keyboard_events()))
    print(f"{scenario.name}: n={scenario.robot.n}, case {scenario.controller.case}, up to {scenario.run.duration:g} s; "
          "arrow keys steer the head (left/right turn, up/down speed), space stops it; Ctrl-C ends the run",
          flush=True)
    status = Progress(scenario.run.duration)
    next_camera = [0.0]

    def progress(t: float, output: Any) -> None:
        if t >= next_camera[0]:
            plant.follow_camera()
            next_camera[0] = t + CAMERA_PERIOD
        status(t, output)

    plant.follow_camera()
    try:
        result = run_loop(scenario, setup, robot, out, progress, record)
    finally:
        status.done()
    add_ground_truth(result, scenario)
    return report(result, scenario, setup, no_plots)


__all__ = ["cmd_drive", "drive", "keyboard_scenario", "register"]
