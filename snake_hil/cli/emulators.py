"""``snake-hil bus serve``, ``mocap serve`` and ``plant``: the emulated robot's services."""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from pathlib import Path
from typing import Any

from snake_hil.cli.common import CommandError, project_file, stop_on_sigterm, wait_for_stop, wiring_for_run

DEFAULT_PLANT_SCENARIO = "scenarios/paper_n6_case2.toml"


def register(sub: Any) -> None:
    bus = sub.add_parser("bus", help="emulated Dynamixel chains")
    bus_sub = bus.add_subparsers(dest="bus_command", required=True)
    serve = bus_sub.add_parser("serve", help="serve the emulated Dynamixel chain of a wiring file (any of its "
                                             "models) on a pty until Ctrl-C")
    serve.add_argument("--bus", type=Path, required=True, help="wiring file, e.g. bus/sim6.toml")
    serve.add_argument("--link", type=Path, help="also publish the pty under this path (a symlink)")
    serve.add_argument("--no-timing", action="store_true", help="answer instantly (no bus timing model)")
    serve.set_defaults(handler=cmd_bus_serve)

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
    mserve.add_argument("--data-port", type=int, default=1511,
                        help="the data port SERVERINFO announces (the multicast port; the port data-port clients bind)")
    mserve.add_argument("--unicast-to", choices=("command", "data", "both"), default="both",
                        help="unicast frames to each client's NAT_CONNECT endpoint, from the data port as Motive "
                             "(natnet, the SDK samples, libNatNet), to its host's data port (clients that bind "
                             "it, e.g. libmotioncapture), or both (default; from another port, which libNatNet "
                             "refuses: use command for it; snake-hil's own client needs --mocap-frame-port first)")
    mserve.set_defaults(handler=cmd_mocap_serve)

    plant = sub.add_parser("plant", help="run PyBullet + the emulated chain on a pty + NatNet, in real time")
    plant.add_argument("--scenario", type=Path,
                       help=f"scenario whose robot, initial posture and faults to use (default: the project's "
                            f"{DEFAULT_PLANT_SCENARIO})")
    plant.add_argument("--bus", type=Path, help="wiring file (default: the n-link chain of bus/sim{n}.toml)")
    plant.add_argument("--link", type=Path, help="also publish the pty under this path")
    plant.add_argument("--mocap-port", type=int, default=1510, help="NatNet command port (0: any free port)")
    plant.add_argument("--ground-truth", type=Path, help="record the plant's ground truth to this CSV file "
                                                           "(time stamps: the wall clock, time.monotonic)")
    plant.add_argument("--managed", action="store_true", help=argparse.SUPPRESS)  # started by `hil`
    plant.set_defaults(handler=cmd_plant)


def cmd_bus_serve(args: argparse.Namespace) -> int:
    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.dynamixel.chain import TimingModel
    from snake_hil.wire.wiring import load_wiring

    wiring = load_wiring(args.bus)
    bus = EmulatedBus(wiring, timing=TimingModel(enabled=not args.no_timing))
    path = bus.start(symlink=args.link)
    ids = ", ".join(f"{s.id}:{s.joint}" for s in wiring.servos)
    print(f"emulated chain of {len(wiring.servos)} servos (Protocol {wiring.protocol}.0, {wiring.baud} bps, "
          f"timing {'off' if args.no_timing else 'on'}) on {path}")
    print(f"  servos {ids}")
    print(f"  try: snake-hil scan --port {path} --protocol {wiring.protocol} --baud {wiring.baud}")
    print("  Ctrl-C stops", flush=True)
    try:
        wait_for_stop()
    finally:
        bus.stop()
        print(f"stopped after {bus.chain.requests} requests ({bus.chain.bad_packets} bad packets)")
    return 0


def cmd_mocap_serve(args: argparse.Namespace) -> int:
    from snake_hil.config import ConfigError
    from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
    from snake_hil.emulator.natnet.sources import ScriptedPose

    try:
        config = MocapConfig(host=args.host, command_port=args.command_port, data_port=args.data_port,
                             multicast=args.multicast, version=args.version, rate=args.rate, up_axis=args.up,
                             unicast_to=args.unicast_to)
    except ConfigError as err:
        raise CommandError(str(err)) from None
    try:
        server = NatNetServer(config, ScriptedPose(args.path, speed=args.speed))
    except OSError as err:
        raise CommandError(f"cannot bind {args.host}:{args.command_port}/{args.data_port}: {err.strerror}") from None
    server.start()
    if args.multicast:
        mode = f"multicast {config.multicast_group}:{config.data_port}"
    else:
        port = server.data_port
        targets = {"command": "each client's NAT_CONNECT endpoint", "data": f"each client host's port {port}",
                   "both": f"each client's NAT_CONNECT endpoint and its host's port {port}"}
        mode = f"unicast to {targets[args.unicast_to]}, sent from port {server.data_source_port}"
    print(f"NatNet {args.version} server on {args.host} (command {server.command_port}, data {server.data_port}, "
          f"{mode}), {args.rate:g} Hz, {args.path} path, {args.up.upper()}-up")
    if not _is_loopback(args.host):
        print(f"  warning: listening beyond loopback ({args.host}): any host that reaches it can connect and "
              "receive the stream", file=sys.stderr)
    print("  rigid body 1 'snake_head'; Ctrl-C stops", flush=True)
    try:
        wait_for_stop()
    finally:
        server.stop()
        print(f"stopped after {server.stats.frames_sent} frames to {len(server.stats.clients)} client(s)")
    return 0


def cmd_plant(args: argparse.Namespace) -> int:
    from snake_hil.clock import WallClock
    from snake_hil.plant_process import RunStart, die_with_parent, serve_plant, watch_parent
    from snake_hil.robot.io import check_wiring
    from snake_hil.run_setup import prepare
    from snake_hil.scenario import load_scenario
    from snake_hil.scheduling import Scheduling

    stop = stop_on_sigterm()
    run_start = None
    if args.managed:  # started by `snake-hil hil`: outlive the controller's safe stop, die with it
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        die_with_parent()
        run_start = RunStart(WallClock())  # the faults count from the controller's t = 0
        watch_parent(stop, sys.stdin.buffer, run_start)
    scenario = load_scenario(args.scenario or project_file(DEFAULT_PLANT_SCENARIO))
    wiring = wiring_for_run(scenario, args.bus)
    check_wiring(scenario, wiring)  # a CANopen chain takes no Dynamixel bus faults

    def ready(port: str, mocap_port: int, scheduling: Scheduling) -> None:
        print(f"plant ready ({scheduling.describe()}): port {port} mocap 127.0.0.1:{mocap_port}", flush=True)

    link = str(args.link) if args.link else None
    with contextlib.suppress(KeyboardInterrupt):
        serve_plant(scenario, prepare(scenario.with_duration(1.0)), wiring, link, args.mocap_port,
                    ready=ready, stop=stop, ground_truth=args.ground_truth, run_start=run_start)
    print("plant stopped", flush=True)
    return 0


def _is_loopback(host: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
