"""``snake-hil scan``, ``check``, ``modes``, ``urdf`` and ``plot``: looking at buses, scenarios,
mode numbers, robot descriptions and run folders."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from snake_hil.cli.common import CommandError, check_links
from snake_hil.config import ConfigError
from snake_hil.run_setup import prepare
from snake_hil.scenario import load_scenario


def register(sub: Any) -> None:
    scan = sub.add_parser("scan", help="list every servo on a port (emulated or real), like a Wizard scan")
    scan.add_argument("--port", required=True, help="a device (/dev/ttyUSB0, the emulator's pty) or a port URL")
    scan.add_argument("--protocol", type=int, choices=(1, 2), default=2)
    scan.add_argument("--baud", type=int, default=1_000_000)
    scan.add_argument("--ids", default="0-252", help="Protocol 1.0 ID range to ping (default 0-252)")
    scan.set_defaults(handler=cmd_scan)

    check = sub.add_parser("check", help="validate scenario files without running them")
    check.add_argument("scenarios", type=Path, nargs="+")
    check.set_defaults(handler=cmd_check)

    modes = sub.add_parser("modes", help="list the contact modes and their numbers")
    modes.add_argument("n", type=int, help="number of links")
    modes.add_argument("--lift-limit", action="store_true",
                       help="exclude modes with three or more consecutive wheel-less links")
    modes.set_defaults(handler=cmd_modes)

    urdf = sub.add_parser("urdf", help="write the generated robot URDF (paper geometry)")
    urdf.add_argument("n", type=int, help="number of links")
    urdf.add_argument("--out", type=Path, help="file to write (default: print to stdout)")
    urdf.set_defaults(handler=cmd_urdf)

    plot = sub.add_parser("plot", help="(re)draw the figures of a run folder")
    plot.add_argument("run_dir", type=Path)
    plot.set_defaults(handler=cmd_plot)


def _parse_ids(text: str) -> list[int]:
    ids: list[int] = []
    try:
        for part in text.split(","):
            low, _, high = part.partition("-")
            ids.extend(range(int(low), int(high or low) + 1))
    except ValueError:
        raise CommandError(f"--ids {text!r}: give IDs like 1-20 or 1,3,5") from None
    return ids


def cmd_scan(args: argparse.Namespace) -> int:
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler

    from snake_hil.ports import open_port
    from snake_hil.wire.dynamixel.control_table import MODELS

    ids = _parse_ids(args.ids)
    port = open_port(args.port, args.baud)  # the same exclusive lock as a controller: "busy" if one runs
    handler = PacketHandler(float(args.protocol))
    found: dict[int, tuple[int, int]] = {}
    try:
        if args.protocol == 2:
            replies, result = handler.broadcastPing(port)
            if result == COMM_SUCCESS:
                found = {i: (model, fw) for i, (model, fw) in replies.items()}
        else:
            for servo_id in ids:
                model, result, _ = handler.ping(port, servo_id)
                if result == COMM_SUCCESS:
                    firmware, _, _ = handler.read1ByteTxRx(port, servo_id, 2)
                    found[servo_id] = (model, firmware)
    finally:
        port.closePort()
    print(f"{args.port}: Protocol {args.protocol}.0 at {args.baud} bps: {len(found)} servo(s)")
    if found:
        print("  ID  model  name          firmware")
        for servo_id in sorted(found):
            model, firmware = found[servo_id]
            name = MODELS[model].name if model in MODELS else "unknown"
            print(f"{servo_id:>4}  {model:>5}  {name:<12}  {firmware:>8}")
    return 0 if found else 1


def cmd_check(args: argparse.Namespace) -> int:
    for path in args.scenarios:
        scenario = load_scenario(path)
        prepare(scenario)  # the path must fit the body for the whole run
        print(f"{path}: ok ({scenario.name}, n={scenario.robot.n}, case {scenario.controller.case})")
    return 0


def cmd_modes(args: argparse.Namespace) -> int:
    from snake_hil.model.modes import enumerate_modes

    check_links(args.n)
    modes = enumerate_modes(args.n, args.lift_limit)
    print(f"n = {args.n}: {len(modes)} modes" + (" (lift limit)" if args.lift_limit else ""))
    print("mode  grounded links      lifted links")
    for mode in modes:
        grounded = ",".join(map(str, mode.grounded))
        lifted = ",".join(map(str, mode.lifted(args.n))) or "-"
        print(f"{mode.number:>4}  {grounded:<18}  {lifted}")
    return 0


def cmd_urdf(args: argparse.Namespace) -> int:
    from snake_hil.sim.urdf import SnakeUrdfParams, generate_urdf

    check_links(args.n)
    try:
        text = generate_urdf(SnakeUrdfParams(args.n))
    except ConfigError as err:
        raise CommandError(str(err)) from None
    if args.out is None:
        sys.stdout.write(text)
        return 0
    try:
        args.out.write_text(text, encoding="utf-8")
    except OSError as err:
        raise CommandError(f"cannot write {args.out}: {err.strerror}") from None
    print(f"wrote {args.out}")
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from snake_hil.plots import plot_run

    scenario_file = args.run_dir / "scenario.toml"
    if not scenario_file.is_file():
        raise CommandError(f"{args.run_dir} is not a run folder (no scenario.toml)")
    scenario = load_scenario(scenario_file)
    setup = prepare(scenario)
    figures = plot_run(args.run_dir, scenario.robot, setup.reference_curve(), title=scenario.name,
                       obstacles=setup.obstacle_solids())
    for path in figures:
        print(path)
    return 0
