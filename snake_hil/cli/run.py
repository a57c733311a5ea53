"""``snake-hil run``, ``hil`` and ``compare``: running scenarios and reading their results."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from snake_hil import run_modes
from snake_hil.cli.common import (
    EXIT_USAGE,
    CommandError,
    Progress,
    add_run_flags,
    add_wire_flags,
    preflight,
    report,
    stop_runs_on_sigterm,
    wiring_for_run,
    with_duration,
)

#: --mocap when a realtime run names none: the plant process's or an emulator's on this machine
DEFAULT_EMULATED_MOCAP = "127.0.0.1:1510"


def register(sub: Any) -> None:
    known = run_modes.modes()
    mode_help = "; ".join(f"{name}: {mode.summary}" for name, mode in known.items())
    run = sub.add_parser("run", help="run a scenario and write a run folder")
    run.add_argument("scenario", type=Path, help="scenario TOML file (see scenarios/)")
    run.add_argument("--mode", choices=list(known), default=None,
                     help=f"{mode_help} (default: realtime when --port is given, else kinematic)")
    add_wire_flags(run)
    run.add_argument("--dry-run", action="store_true",
                     help="connect, check every servo's model and read the positions without enabling torque, and "
                          "with --mocap check the Motive stream (handshake and a tracked head pose), then exit")
    add_run_flags(run)
    run.set_defaults(handler=cmd_run)

    hil = sub.add_parser("hil", help="start the plant process and the controller together (real-time HIL)")
    hil.add_argument("scenario", type=Path)
    local = [name for name, mode in known.items() if not mode.on_the_wire and not mode.plant_process]
    hil.add_argument("--mode", choices=["realtime", *local], default="realtime",
                     help="realtime: the plant in its own process on a pty and UDP; the others run in this process")
    add_run_flags(hil)
    hil.set_defaults(handler=cmd_hil)

    compare = sub.add_parser("compare", help="print two runs' max and mean f_i side by side")
    compare.add_argument("run_a", type=Path)
    compare.add_argument("run_b", type=Path)
    compare.set_defaults(handler=cmd_compare)


def cmd_run(args: argparse.Namespace) -> int:
    from snake_hil.robot.chain import chain_class
    from snake_hil.robot.io import dry_run
    from snake_hil.robot.live import check_live_source
    from snake_hil.scenario import load_scenario

    scenario = with_duration(load_scenario(args.scenario), args.duration)
    mode = run_modes.get(args.mode or ("realtime" if args.port else "kinematic"))
    wiring = wiring_for_run(scenario, args.bus)
    if not args.port:  # the robot's port or bus, as its wiring file names it
        args.port = chain_class(wiring.bus).url_in_wiring(wiring) or None
        if args.port and (args.dry_run or mode.on_the_wire):
            print(f"port {args.port} (from {wiring.source})", flush=True)
    if args.dry_run:
        if not args.port:
            raise CommandError("--dry-run needs --port (or a wiring file that names the robot's port)")
        for line in dry_run(args.port, wiring, scenario.robot.n, args.mocap, args.mocap_interface,
                            args.mocap_frame_port):
            print(line)
        print("dry run: torque was not enabled")
        return 0
    if mode.on_the_wire and not args.port:
        raise CommandError(f"--mode {mode.name} needs --port (or a wiring file that names the robot's port) and "
                           "--mocap")
    if mode.name == "robot" and not args.mocap:
        raise CommandError("--mode robot needs --mocap HOST[:PORT]: the Motive host that streams the head")
    if mode.on_the_wire and not args.mocap:
        args.mocap = DEFAULT_EMULATED_MOCAP
        print(f"mocap {args.mocap} (the default: an emulator on this machine; name the host with --mocap)",
              flush=True)
    check_live_source(scenario, mode.name)
    preflight(scenario, mode.physics, not args.no_plots)
    stop_runs_on_sigterm()
    return execute(scenario, mode, args, wiring, args.port, args.mocap, args.mocap_interface)


def _announce(line: str) -> None:
    print(line, flush=True)


def execute(scenario: Any, mode: run_modes.RunMode, args: argparse.Namespace, wiring: Any, port: str | None = None,
            mocap: str | None = None, interface: str | None = None,
            after: Callable[[Any], None] | None = None) -> int:
    """Run ``scenario`` in ``mode`` with a progress line, then ``after(result)``, then the report."""
    from snake_hil.run_setup import prepare

    setup = prepare(scenario)
    print(f"{scenario.name}: n={scenario.robot.n}, case {scenario.controller.case}, "
          f"{scenario.run.duration:g} s at {scenario.run.control_rate:g} Hz, mode {mode.name}", flush=True)
    progress = Progress(scenario.run.duration)
    options = run_modes.RunOptions(args.out, wiring, port, mocap, interface, progress,
                               getattr(args, "mocap_frame_port", "announced"), getattr(args, "can_trace", "asc"),
                               not getattr(args, "no_recording", False), announce=_announce)
    try:
        result = mode.run(scenario, setup, options)
    finally:
        progress.done()
    if after is not None:
        after(result)
    return report(result, scenario, setup, args.no_plots)


def cmd_hil(args: argparse.Namespace) -> int:
    from snake_hil.plant_process import PlantStartError
    from snake_hil.robot.io import check_wiring
    from snake_hil.robot.live import check_live_source
    from snake_hil.scenario import load_scenario

    scenario = with_duration(load_scenario(args.scenario), args.duration)  # refused here, before any process
    wiring = wiring_for_run(scenario, args.bus)
    check_live_source(scenario, "hil" if args.mode == "realtime" else args.mode)
    mode = run_modes.get("hil" if args.mode == "realtime" else args.mode)  # realtime: the hil mode's plant process
    if mode.plant_process:
        check_wiring(scenario, wiring)  # before the plant process starts
    preflight(scenario, mode.physics, not args.no_plots)
    stop_runs_on_sigterm()
    try:
        return execute(scenario, mode, args, wiring)
    except PlantStartError as err:
        print(f"snake-hil: error: {err}", file=sys.stderr)
        return 1


def cmd_compare(args: argparse.Namespace) -> int:
    runs = []
    for run_dir in (args.run_a, args.run_b):
        path = run_dir / "summary.json"
        if not path.is_file():
            raise CommandError(f"{run_dir} has no summary.json")
        runs.append(json.loads(path.read_text()))
    a, b = runs
    print(f"{'':8}{args.run_a.name[:30]:>32}{args.run_b.name[:30]:>32}")
    print(f"{'mode':8}{a.get('mode', '?'):>32}{b.get('mode', '?'):>32}")
    for i in range(max(len(a["max_f"]), len(b["max_f"]))):
        cells = []
        for run in (a, b):
            if i < len(run["max_f"]):
                cells.append(f"max {run['max_f'][i]:.4f} mean {run['mean_f'][i]:.4f}")
            else:
                cells.append("-")
        print(f"{'f_' + str(i + 1):8}{cells[0]:>32}{cells[1]:>32}")
    print(f"{'worst':8}{max(a['max_f']):>32.4f}{max(b['max_f']):>32.4f}")
    return 0


__all__ = ["EXIT_USAGE", "register"]
