"""Command line: ``snake-hil run | plot | modes | check``.

Usage::

    snake-hil run SCENARIO.toml --mode kinematic|direct [--duration S] [--out DIR] [--no-plots]
    snake-hil plot RUN_DIR
    snake-hil urdf N [--out FILE]
    snake-hil bus serve --bus bus/sim6.toml [--link PATH] [--no-timing]
    snake-hil scan --port P [--protocol 1|2] [--baud B]
    snake-hil mocap serve [--rate HZ] [--path circle|serpenoid|static] [--version 4.0] [--multicast]
    snake-hil modes N [--lift-limit]
    snake-hil check SCENARIO.toml [...]

Errors in the input (scenario keys, paths that do not fit the body) print one line naming the
problem and exit with status 2 before anything runs.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from snake_hil.dynamixel.wiring import WiringError
from snake_hil.reference.placement import PlacementError
from snake_hil.scenario import ScenarioError, load_scenario

RUN_MODES = ("kinematic", "direct")
EXIT_USAGE = 2


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="snake-hil",
        description="Hardware-in-the-loop testbed for the wheeled snake robot's path-tracking controller.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a scenario and write a run folder")
    run.add_argument("scenario", type=Path, help="scenario TOML file (see scenarios/)")
    run.add_argument("--mode", choices=RUN_MODES, default="kinematic",
                     help="kinematic: the paper's model as the plant; direct: the PyBullet plant with the "
                          "controller on its servo model (virtual clock, no bus yet)")
    run.add_argument("--duration", type=float, help="override [run] duration [s]")
    run.add_argument("--out", type=Path, default=Path("runs"),
                     help="folder that receives the run folder (default: runs)")
    run.add_argument("--no-plots", action="store_true", help="skip the PNG figures")

    plot = sub.add_parser("plot", help="(re)draw the figures of a run folder")
    plot.add_argument("run_dir", type=Path)

    modes = sub.add_parser("modes", help="list the contact modes and their numbers")
    modes.add_argument("n", type=int, help="number of links")
    modes.add_argument("--lift-limit", action="store_true",
                       help="exclude modes with three or more consecutive wheel-less links")

    urdf = sub.add_parser("urdf", help="write the generated robot URDF (paper geometry)")
    urdf.add_argument("n", type=int, help="number of links")
    urdf.add_argument("--out", type=Path, help="file to write (default: print to stdout)")

    bus = sub.add_parser("bus", help="emulated Dynamixel chains")
    bus_sub = bus.add_subparsers(dest="bus_command", required=True)
    serve = bus_sub.add_parser("serve", help="serve an emulated MX-64 chain on a pty until Ctrl-C")
    serve.add_argument("--bus", type=Path, required=True, help="wiring file, e.g. bus/sim6.toml")
    serve.add_argument("--link", type=Path, help="also publish the pty under this path (a symlink)")
    serve.add_argument("--no-timing", action="store_true", help="answer instantly (no bus timing model)")

    scan = sub.add_parser("scan", help="list every servo on a port (emulated or real), like a Wizard scan")
    scan.add_argument("--port", required=True, help="serial port, e.g. /dev/ttyUSB0 or the emulator's pty")
    scan.add_argument("--protocol", type=int, choices=(1, 2), default=2)
    scan.add_argument("--baud", type=int, default=1_000_000)
    scan.add_argument("--ids", default="0-252", help="Protocol 1.0 ID range to ping (default 0-252)")

    mocap = sub.add_parser("mocap", help="emulated OptiTrack Motive (NatNet)")
    mocap_sub = mocap.add_subparsers(dest="mocap_command", required=True)
    mserve = mocap_sub.add_parser("serve", help="stream a scripted head pose over NatNet until Ctrl-C")
    mserve.add_argument("--rate", type=float, default=120.0, help="frames per second (default 120)")
    mserve.add_argument("--path", choices=("circle", "serpenoid", "static"), default="circle")
    mserve.add_argument("--speed", type=float, default=0.05, help="head speed along the path [m/s]")
    mserve.add_argument("--version", default="4.0", help="NatNet version: 3.1, 4.0 or 4.1")
    mserve.add_argument("--multicast", action="store_true", help="stream to 239.255.42.99 on loopback")
    mserve.add_argument("--up", choices=("y", "z"), default="y", help="up axis of the stream (Motive default y)")
    mserve.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    mserve.add_argument("--command-port", type=int, default=1510)
    mserve.add_argument("--data-port", type=int, default=1511)

    check = sub.add_parser("check", help="validate scenario files without running them")
    check.add_argument("scenarios", type=Path, nargs="+")
    return parser


def _format_list(values: Sequence[float], digits: int = 4) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _cmd_run(args: argparse.Namespace) -> int:
    from snake_hil.runner import prepare, run_direct, run_kinematic

    scenario = load_scenario(args.scenario)
    if args.duration is not None:
        if not args.duration > 0:
            print(f"snake-hil: error: --duration {args.duration}: must be > 0", file=sys.stderr)
            return EXIT_USAGE
        scenario = scenario.with_duration(args.duration)
    setup = prepare(scenario)
    print(f"{scenario.name}: n={scenario.robot.n}, case {scenario.controller.case}, "
          f"{scenario.run.duration:g} s at {scenario.run.control_rate:g} Hz, mode {args.mode}")
    runner = run_direct if args.mode == "direct" else run_kinematic
    result = runner(scenario, args.out, setup=setup)
    summary: dict[str, Any] = result.summary
    print(f"run folder: {result.run_dir}")
    state = "completed" if summary["completed"] else f"stopped early ({summary['stop_reason']})"
    print(f"  {state}: {summary['duration_s']:.2f} s simulated in {summary['wall_time_s']:.2f} s "
          f"({summary['realtime_factor']:.0f}x real time)")
    print(f"  max f_i [m]:  {_format_list(summary['max_f'])}")
    print(f"  mean f_i [m]: {_format_list(summary['mean_f'])}")
    min_d, min_k = summary["min_d"], summary["min_k"]
    print(f"  min d = {min_d:.4f} m, min k = {min_k:.3g}, modes used: {summary['modes_used']} "
          f"({summary['mode_switches']} switches)")
    if "sideslip_mean_fraction_of_head_speed" in summary:
        print(f"  sideslip of loaded wheels: mean {100 * summary['sideslip_mean_fraction_of_head_speed']:.2f} %, "
              f"max {100 * summary['sideslip_max_fraction_of_head_speed']:.1f} % of head speed")
    if not args.no_plots:
        from snake_hil.plots import plot_run

        figures = plot_run(result.run_dir, scenario.robot, setup.reference_curve(summary["duration_s"]),
                           title=scenario.name)
        print(f"  figures: {result.run_dir}/{{{','.join(p.name for p in figures)}}}")
    return 0 if summary["completed"] else 130


def _cmd_plot(args: argparse.Namespace) -> int:
    from snake_hil.plots import plot_run
    from snake_hil.runner import prepare

    scenario_file = args.run_dir / "scenario.toml"
    if not scenario_file.is_file():
        print(f"snake-hil: error: {args.run_dir} is not a run folder (no scenario.toml)", file=sys.stderr)
        return EXIT_USAGE
    scenario = load_scenario(scenario_file)
    setup = prepare(scenario)
    figures = plot_run(args.run_dir, scenario.robot, setup.reference_curve(), title=scenario.name)
    for path in figures:
        print(path)
    return 0


def _cmd_modes(args: argparse.Namespace) -> int:
    from snake_hil.model.modes import enumerate_modes

    if args.n < 4:
        print(f"snake-hil: error: n = {args.n}: modes need n >= 4 links", file=sys.stderr)
        return EXIT_USAGE
    modes = enumerate_modes(args.n, args.lift_limit)
    print(f"n = {args.n}: {len(modes)} modes" + (" (lift limit)" if args.lift_limit else ""))
    print("mode  grounded links      lifted links")
    for mode in modes:
        grounded = ",".join(map(str, mode.grounded))
        lifted = ",".join(map(str, mode.lifted(args.n))) or "-"
        print(f"{mode.number:>4}  {grounded:<18}  {lifted}")
    return 0


def _cmd_urdf(args: argparse.Namespace) -> int:
    from snake_hil.config import ConfigError
    from snake_hil.sim.urdf import SnakeUrdfParams, generate_urdf

    try:
        text = generate_urdf(SnakeUrdfParams(args.n))
    except ConfigError as err:
        print(f"snake-hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text, encoding="utf-8")
        print(f"wrote {args.out}")
    return 0


def _cmd_bus(args: argparse.Namespace) -> int:
    import signal
    import threading

    from snake_hil.dynamixel.chain import TimingModel
    from snake_hil.dynamixel.emulator import EmulatedBus
    from snake_hil.dynamixel.wiring import load_wiring

    wiring = load_wiring(args.bus)
    bus = EmulatedBus(wiring, timing=TimingModel(enabled=not args.no_timing))
    path = bus.start(symlink=args.link)
    ids = ", ".join(f"{s.id}:{s.joint}" for s in wiring.servos)
    print(f"emulated chain of {len(wiring.servos)} servos (Protocol {wiring.protocol}.0, {wiring.baud} bps, "
          f"timing {'off' if args.no_timing else 'on'}) on {path}")
    print(f"  servos {ids}")
    print(f"  try: snake-hil scan --port {path} --protocol {wiring.protocol} --baud {wiring.baud}")
    print("  Ctrl-C stops", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        bus.stop()
        print(f"stopped after {bus.chain.requests} requests ({bus.chain.bad_packets} bad packets)")
    return 0


def _cmd_mocap(args: argparse.Namespace) -> int:
    import signal
    import threading

    from snake_hil.config import ConfigError
    from snake_hil.mocap.server import MocapConfig, NatNetServer
    from snake_hil.mocap.sources import ScriptedPose

    try:
        config = MocapConfig(host=args.host, command_port=args.command_port, data_port=args.data_port,
                             multicast=args.multicast, version=args.version, rate=args.rate, up_axis=args.up)
    except ConfigError as err:
        print(f"snake-hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    try:
        server = NatNetServer(config, ScriptedPose(args.path, speed=args.speed))
    except OSError as err:
        print(f"snake-hil: error: cannot bind {args.host}:{args.command_port}/{args.data_port}: {err.strerror}",
              file=sys.stderr)
        return EXIT_USAGE
    server.start()
    mode = f"multicast {config.multicast_group}:{config.data_port}" if args.multicast else "unicast"
    print(f"NatNet {args.version} server on {args.host} (command {server.command_port}, data {server.data_port}, "
          f"{mode}), {args.rate:g} Hz, {args.path} path, {args.up.upper()}-up")
    print("  rigid body 1 'snake_head'; Ctrl-C stops", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
        print(f"stopped after {server.stats.frames_sent} frames to {len(server.stats.clients)} client(s)")
    return 0


def _parse_ids(text: str) -> list[int]:
    ids: list[int] = []
    for part in text.split(","):
        low, _, high = part.partition("-")
        ids.extend(range(int(low), int(high or low) + 1))
    return ids


def _cmd_scan(args: argparse.Namespace) -> int:
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    from snake_hil.dynamixel.control_table import MODELS

    port = PortHandler(args.port)
    try:
        opened = port.openPort() and port.setBaudRate(args.baud)
    except Exception as err:  # pyserial raises SerialException for a missing or busy port
        print(f"snake-hil: error: cannot open {args.port}: {err}", file=sys.stderr)
        return EXIT_USAGE
    if not opened:
        print(f"snake-hil: error: cannot open {args.port} at {args.baud} bps", file=sys.stderr)
        return EXIT_USAGE
    handler = PacketHandler(float(args.protocol))
    found: dict[int, tuple[int, int]] = {}
    try:
        if args.protocol == 2:
            replies, result = handler.broadcastPing(port)
            if result == COMM_SUCCESS:
                found = {i: (model, fw) for i, (model, fw) in replies.items()}
        else:
            for servo_id in _parse_ids(args.ids):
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


def _cmd_check(args: argparse.Namespace) -> int:
    from snake_hil.runner import prepare

    for path in args.scenarios:
        scenario = load_scenario(path)
        prepare(scenario)  # the path must fit the body for the whole run
        print(f"{path}: ok ({scenario.name}, n={scenario.robot.n}, case {scenario.controller.case})")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    commands = {"run": _cmd_run, "plot": _cmd_plot, "modes": _cmd_modes, "check": _cmd_check, "urdf": _cmd_urdf,
                "bus": _cmd_bus, "scan": _cmd_scan, "mocap": _cmd_mocap}
    try:
        return commands[args.command](args)
    except (ScenarioError, PlacementError, WiringError) as err:
        print(f"snake-hil: error: {err}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("snake-hil: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
