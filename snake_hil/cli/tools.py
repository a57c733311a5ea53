"""``snake-hil scan``, ``check``, ``modes``, ``urdf``, ``layout``, ``plot``, ``trace``, ``replay`` and ``replay-can``:
looking at buses, scenarios, mode numbers, robot descriptions and run folders; ``replay`` sends a
run's recorded Dynamixel instruction packets (its ``run.mcap``) to a chain, emulated or real, on
their recorded schedule and reports every status packet that differs from the recorded ones
(:mod:`snake_hil.conformance.dynamixel`); ``replay-can`` sends a CANopen run's recorded controller
frames to the emulated drives again and checks their answers against the recorded ones
(:mod:`snake_hil.conformance.canopen`)."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from snake_hil.cli.common import CommandError, check_links

if TYPE_CHECKING:
    from snake_hil.conformance.canopen import LockstepTiming


def register(sub: Any) -> None:
    scan = sub.add_parser("scan", help="list every servo on a port (emulated or real), like a Wizard scan")
    scan.add_argument("--port", required=True, help="a device (/dev/ttyUSB0, the emulator's pty) or a port URL")
    scan.add_argument("--protocol", type=int, choices=(1, 2), default=2)
    scan.add_argument("--baud", type=int, default=1_000_000)
    scan.add_argument("--ids", default="0-252", help="Protocol 1.0 ID range to ping (default 0-252)")
    scan.add_argument("--write-wiring", type=Path, metavar="FILE",
                      help="write the servos found as a wiring file (IDs, model numbers, baud, protocol, port), "
                           "each joint left empty for you to fill in; refuses to overwrite a file")
    scan.set_defaults(handler=cmd_scan)

    check = sub.add_parser("check", help="validate scenario files without running them; list every key, "
                                         "servo model or fault kind",
                           description="Validates each scenario (every key, its value, the run's sizes, the path "
                                       "fitting the body) as a run would, without running it. With --keys, "
                                       "--wiring-keys, --models or --fault-kinds it prints that reference instead "
                                       "(the same as the docs' reference pages).")
    check.add_argument("scenarios", type=Path, nargs="*", help="scenario TOML files")
    check.add_argument("--keys", action="store_true",
                       help="every scenario key with its type, default, unit and meaning")
    check.add_argument("--wiring-keys", action="store_true", help="every key of a wiring file (Dynamixel, CANopen)")
    check.add_argument("--models", action="store_true",
                       help="every Dynamixel servo model known (the package's, SNAKE_HIL_MODELS's) and its file")
    check.add_argument("--fault-kinds", action="store_true", help="every fault kind a scenario may declare")
    check.add_argument("--wire-budget", type=Path, metavar="WIRING",
                       help="the bytes and time of one control tick on this Dynamixel chain (Sync Read, Bulk "
                            "Write, Return Delay Time as the controller writes it: 0); with scenario files, at "
                            "their control rate, else at --rate")
    check.add_argument("--rate", type=float, default=50.0, metavar="HZ",
                       help="control rate of --wire-budget without a scenario (default 50)")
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

    layout = sub.add_parser("layout", help="write the Foxglove layout for an n-link robot (foxglove/snake_hil_run.json "
                                           "is n = 6's): f_1..f_n, the wheel loads and slip of links 2..n")
    layout.add_argument("n", type=int, help="number of links")
    layout.add_argument("--out", type=Path, help="file to write (default: print to stdout)")
    layout.set_defaults(handler=cmd_layout)

    plot = sub.add_parser("plot", help="(re)draw the figures of a run folder")
    plot.add_argument("run_dir", type=Path)
    plot.set_defaults(handler=cmd_plot)

    trace = sub.add_parser("trace", help="print the bus traffic recorded in a run's run.mcap, like a bus sniffer: "
                                         "Dynamixel packets or CAN frames, decoded")
    trace.add_argument("run", type=Path, metavar="RUN", help="a run folder (its run.mcap) or an MCAP file")
    trace.add_argument("--id", type=int, action="append", dest="ids", metavar="N",
                       help="only packets of this servo ID, or frames of this CAN node (again for more; a "
                            "broadcast instruction or NMT command counts for all)")
    trace.add_argument("--instruction", action="append", metavar="NAME",
                       help="only this instruction (READ, WRITE, SYNC_READ, SYNC_WRITE, BULK_READ, PING, ...) and "
                            "the status packets answering it; on CAN, this kind of frame (NMT, SYNC, EMCY, SDO, "
                            "TPDO1, RPDO1, HEARTBEAT, ...)")
    trace.add_argument("--limit", type=int, default=0, metavar="K", help="print at most K packets (0: all)")
    trace.set_defaults(handler=cmd_trace)

    dxl_replay = sub.add_parser("replay", help="send a run's recorded Dynamixel instruction packets to a chain "
                                               "(emulated or real) on their recorded schedule and report every status "
                                               "packet that differs from the recording (exit 1: not conformant)")
    dxl_replay.add_argument("run", type=Path, metavar="RUN", help="a run folder (its run.mcap) or an MCAP file")
    dxl_replay.add_argument("--port", required=True,
                            help="the chain: a device (/dev/ttyUSB0, the emulator's pty) or a port URL "
                                 "(emulated:bus/sim6.toml: a fresh emulated chain in this process)")
    dxl_replay.add_argument("--bus", type=Path, metavar="WIRING",
                            help="Dynamixel wiring file: the baud, the protocol and each ID's model (default: the "
                                 "n-link chain of the run's scenario.toml, bus/sim{n}.toml; without one 1 Mbit/s, "
                                 "MX-64 of the recording's protocol)")
    dxl_replay.add_argument("--speed", type=float, default=1.0, metavar="X",
                            help="replay X times as fast as recorded (default 1)")
    dxl_replay.set_defaults(handler=cmd_replay)

    replay = sub.add_parser("replay-can", help="replay a CANopen run's CAN trace to the emulated drives and check "
                                               "their answers against the recorded ones (exit 1: not conformant)")
    replay.add_argument("run", type=Path, metavar="RUN", help="a run folder (its bus.asc or bus.blf) or a trace file")
    replay.add_argument("--bus", type=Path, metavar="WIRING",
                        help="CANopen wiring file: the drives' node IDs and encoders (default: the nodes seen in the "
                             "trace, default encoders)")
    replay.add_argument("--speed", type=float, default=1.0, metavar="X",
                        help="replay X times as fast as recorded (default 1)")
    replay.add_argument("--lockstep", type=float, metavar="DT",
                        help="the trace is a lockstep run's with control period DT [s]: the drives keep its virtual "
                             "time (default: as the run folder's summary.json says, else the trace's own time)")
    replay.set_defaults(handler=cmd_replay_can)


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
    if args.write_wiring is not None and args.write_wiring.exists():  # before the bus is touched
        raise CommandError(f"--write-wiring {args.write_wiring}: the file exists; remove it or name another")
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
    if args.write_wiring is not None and found:
        text = scanned_wiring(args.port, args.baud, args.protocol, found)
        try:
            with open(args.write_wiring, "x", encoding="utf-8") as out:
                out.write(text)
        except FileExistsError:
            raise CommandError(f"--write-wiring {args.write_wiring}: the file exists; remove it or name another"
                               ) from None
        except OSError as err:
            raise CommandError(f"--write-wiring {args.write_wiring}: {err.strerror or err}") from None
        print(f"wrote {args.write_wiring}: fill in every servo's joint (and check direction and zero_offset) "
              "before a run")
    return 0 if found else 1


def scanned_wiring(port: str, baud: int, protocol: int, found: dict[int, tuple[int, int]]) -> str:
    """A wiring file of the servos a scan found: what the bus says (ID, model, baud, protocol) and
    the port scanned; what only the robot's builder knows -- each servo's joint -- left empty, so
    the file is refused until it is filled in. Direction and zero offset take the defaults."""
    import json

    from snake_hil.wire.dynamixel.control_table import MODELS

    scanned = "" if port.startswith(("emulated:", "inproc:")) else port
    lines = [
        f"# written by snake-hil scan --port {json.dumps(port)}: {len(found)} servo(s) at {baud} bps, Protocol "
        f"{protocol}.0",
        "# fill in every joint (yaw1..yaw{n-1}, pitch2..pitch{n}); check direction and zero_offset on the robot",
        "spec = 1",
        f"port = {json.dumps(scanned)}",  # a TOML basic string (JSON's escapes are TOML's)
        f"baud = {baud}",
        f"protocol = {protocol}",
    ]
    for servo_id in sorted(found):
        model, firmware = found[servo_id]
        spec = MODELS.get(model)
        name = spec.name if spec else "a model snake_hil does not know: add its model file"
        goal = spec.register("Goal Position") if spec and spec.has("Goal Position") else None
        middle = (goal.maximum + 1) // 2 if goal and goal.minimum == 0 else 2048  # 2.0: a turn of 4096 pulses
        lines += ["", "[[servo]]", f"id = {servo_id}", f"model = {model}  # {name}, firmware {firmware}",
                  'joint = ""  # fill in', "direction = 1", f"zero_offset = {middle}  # the middle of its range: check"]
    return "\n".join(lines) + "\n"


def cmd_check(args: argparse.Namespace) -> int:
    listings = [args.keys, args.wiring_keys, args.models, args.fault_kinds]
    if sum(listings) > 1 or (any(listings) and args.scenarios):
        raise CommandError("check takes scenario files, or one of --keys, --wiring-keys, --models, --fault-kinds")
    if args.wire_budget is not None and any(listings):
        raise CommandError("--wire-budget takes a wiring file and optional scenario files, not a listing")
    if not any(listings) and not args.scenarios and args.wire_budget is None:
        raise CommandError("check needs scenario files (or --keys, --wiring-keys, --models, --fault-kinds, "
                           "--wire-budget)")
    if any(listings):
        sys.stdout.write(reference_listing("keys" if args.keys else "wiring-keys" if args.wiring_keys else
                                           "models" if args.models else "fault-kinds", "text"))
        return 0
    from snake_hil.run_setup import prepare
    from snake_hil.scenario import load_scenario

    rates = []
    for path in args.scenarios:
        scenario = load_scenario(path)
        prepare(scenario)  # the path must fit the body for the whole run
        print(f"{path}: ok ({scenario.name}, n={scenario.robot.n}, case {scenario.controller.case})")
        rates.append(scenario.run.control_rate)
    if args.wire_budget is not None:
        _print_wire_budget(args.wire_budget, sorted(set(rates)) or [args.rate])
    return 0


def _print_wire_budget(path: Path, rates: list[float]) -> None:
    from snake_hil.wire.dynamixel.budget import tick_budget
    from snake_hil.wire.wiring import BusWiring, load_any_wiring

    if not rates[0] > 0:
        raise CommandError(f"--rate {rates[0]:g}: must be > 0 Hz")
    wiring = load_any_wiring(path)
    if not isinstance(wiring, BusWiring):
        raise CommandError(f"{path}: --wire-budget is for a Dynamixel chain (this is a {wiring.bus} bus)")
    for rate in rates:
        budget = tick_budget([s.id for s in wiring.servos], wiring.protocol, wiring.baud, rate)
        print(f"{path}:")
        print("\n".join(budget.lines()))


def reference_listing(what: str, style: str) -> str:
    """A reference generated from the code, as ``check`` prints it ("text") or the docs show it
    ("markdown"): "keys" (scenario), "wiring-keys", "models", "fault-kinds" or "exit-codes"."""
    from snake_hil.config import format_keys

    if what == "keys":
        from snake_hil.scenario.keys import scenario_keys

        return format_keys(scenario_keys(), style)
    if what == "wiring-keys":
        from snake_hil.wire.canopen.wiring import CANOPEN_KEYS
        from snake_hil.wire.wiring import DYNAMIXEL_KEYS

        heading = "## {}\n\n" if style == "markdown" else "{}\n\n"
        return (heading.format('Dynamixel wiring (bus = "dynamixel", the default)')
                + format_keys(DYNAMIXEL_KEYS, style, "###") + "\n"
                + heading.format('CANopen wiring (bus = "canopen")') + format_keys(CANOPEN_KEYS, style, "###"))
    if what == "models":
        from snake_hil.wire.dynamixel.control_table import MODEL_FILES, MODELS, require_environment_models

        require_environment_models()

        rows = [(str(number), spec.name, f"{spec.protocol}.0", str(spec.firmware), MODEL_FILES.get(number, ""))
                for number, spec in sorted(MODELS.items())]
        return _table(("model", "name", "protocol", "firmware", "file"), rows, style)
    if what == "fault-kinds":
        from snake_hil.scenario.faults import FAULT_KINDS

        rows = [(kind, info.target, info.value or "", "yes" if info.open_ended else "", info.summary)
                for kind, info in FAULT_KINDS.items()]
        return _table(("kind", "acts on", "value", "duration may be unset", "what it does"), rows, style)
    if what == "exit-codes":
        from snake_hil.cli.common import EXIT_STATUSES

        return _table(("status", "stop reason", "meaning"),
                      [(str(code), reason, meaning) for code, reason, meaning in EXIT_STATUSES], style)
    raise ValueError(f"no reference {what!r}")


def _table(header: tuple[str, ...], rows: Sequence[tuple[str, ...]], style: str) -> str:
    if style == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(cell.replace("|", "\\|") for cell in row) + " |" for row in rows]
        return "\n".join(lines) + "\n"
    widths = [max(len(header[i]), *(len(row[i]) for row in rows)) for i in range(len(header) - 1)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths, strict=False)) + "  " + header[-1]]
    lines += ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=False)) + "  " + row[-1] for row in rows]
    return "\n".join(lines) + "\n"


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
    from snake_hil.config import ConfigError
    from snake_hil.sim.urdf import SnakeUrdfParams, generate_urdf

    check_links(args.n)
    try:
        text = generate_urdf(SnakeUrdfParams(args.n))
    except ConfigError as err:
        raise CommandError(str(err)) from None
    return _write_or_print(text, args.out)


def cmd_layout(args: argparse.Namespace) -> int:
    from snake_hil.recording.layout import layout_json

    check_links(args.n)
    return _write_or_print(layout_json(args.n), args.out, "import it in Foxglove (Layouts, Import from file)")


def _write_or_print(text: str, out: Path | None, then: str = "") -> int:
    """A generated file to ``out``, or to stdout when no file is named."""
    if out is None:
        sys.stdout.write(text)
        return 0
    try:
        out.write_text(text, encoding="utf-8")
    except OSError as err:
        raise CommandError(f"cannot write {out}: {err.strerror}") from None
    print(f"wrote {out}" + (f": {then}" if then else ""))
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    from snake_hil.plots import plot_run
    from snake_hil.run_setup import prepare
    from snake_hil.scenario import load_scenario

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


def _can_trace(run: Path) -> Path:
    """The trace of a run folder (bus.asc, else bus.blf), or the file given."""
    from snake_hil.robot.canopen_chain import CanopenChain

    if run.is_dir():
        names = [f"bus.{suffix}" for suffix in CanopenChain.trace_formats]
        for name in names:
            if (run / name).is_file():
                return run / name
        raise CommandError(f"{run}: no CAN trace in the folder ({' or '.join(names)}: only runs on a CANopen bus "
                           "record one)")
    if not run.exists():
        raise CommandError(f"{run}: no such run folder or trace file")
    return run


def _lockstep_timing(trace: Path, run_folder: bool) -> tuple[LockstepTiming | None, str | None]:
    """How the drives kept time if the trace is a lockstep run's (its folder's summary.json says
    so: the control period and the number of ticks), else None: on the trace's own time; and a
    note when the trace is in a ``run_folder`` whose summary.json could not tell (missing,
    unreadable or malformed: a lockstep run's trace then gives spurious mismatches)."""
    import json

    from snake_hil.conformance.canopen import LockstepTiming

    path = trace.parent / "summary.json"
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
        if summary.get("mode") != "lockstep":
            return None, None
        return LockstepTiming(1.0 / float(summary["control_rate_hz"]), int(summary["ticks"])), None
    except (OSError, ValueError, KeyError, TypeError, AttributeError, ZeroDivisionError) as err:
        if not run_folder and not path.exists():
            return None, None  # a trace on its own: the trace's time is all there is
        why = ("there is none" if isinstance(err, FileNotFoundError)
               else f"it is not a run's summary ({type(err).__name__}: {err})")
        started = _run_start(trace.parent / "events.jsonl")  # the run's first event says the same
        if started is not None:
            if started.get("mode") != "lockstep":
                return None, None
            try:
                timing = LockstepTiming(1.0 / float(started["control_rate_hz"]), int(started["ticks"]))
            except (KeyError, TypeError, ValueError, ZeroDivisionError):
                timing = None
            if timing is not None:
                return timing, (f"the lockstep timing is the run_start event's of events.jsonl: the run folder's "
                                f"summary.json could not be read ({path}: {why})")
        return None, (f"the drives' time is the trace's own because the run folder's summary.json could not be read "
                      f"({path}: {why}); if this is a lockstep run's trace, expect spurious mismatches and give its "
                      "control period with --lockstep DT")


def _run_start(path: Path) -> dict[str, Any] | None:
    """The ``run_start`` event of a run's events.jsonl (its first line), or None."""
    import json

    try:
        with path.open(encoding="utf-8") as events:
            first = json.loads(events.readline())
    except (OSError, ValueError):
        return None
    return first if isinstance(first, dict) and first.get("event") == "run_start" else None


def cmd_replay_can(args: argparse.Namespace) -> int:
    from snake_hil.conformance.canopen import LockstepTiming, TraceError, read_trace, replay
    from snake_hil.emulator.canopen.drive import DriveConfig
    from snake_hil.wire.canopen.wiring import CanWiring
    from snake_hil.wire.wiring import load_any_wiring

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise CommandError(f"--speed {args.speed}: must be a finite number > 0")
    if args.lockstep is not None and not (math.isfinite(args.lockstep) and args.lockstep > 0):
        raise CommandError(f"--lockstep {args.lockstep}: must be a control period in seconds > 0")
    trace = _can_trace(args.run)
    run_folder = args.run.is_dir() or (trace.parent / "scenario.toml").is_file()
    configs, controller_node = None, None
    if args.bus is not None:
        wiring = load_any_wiring(args.bus)
        if not isinstance(wiring, CanWiring):
            raise CommandError(f'{args.bus}: a Dynamixel wiring file; replay-can needs a CANopen one (bus = "canopen")')
        configs = [DriveConfig.of(drive) for drive in wiring.servos]
        controller_node = wiring.controller_node
    try:
        trace_notes: list[str] = []
        frames = read_trace(trace, trace_notes)
        timing: LockstepTiming | None
        note: str | None
        if args.lockstep is not None:
            timing, note = LockstepTiming(args.lockstep), None
        else:
            timing, note = _lockstep_timing(trace, run_folder)
        report = replay(frames, configs, args.speed, controller_node, lockstep=timing)
    except (TraceError, ValueError) as err:
        raise CommandError(f"{trace}: {err}" if str(trace) not in str(err) else str(err)) from None
    report.notes[:0] = ([] if note is None else [note]) + trace_notes
    print(f"trace: {trace}")
    for line in report.lines():
        print(f"  {line}")
    return 0 if report.conformant else 1


def _recording_of(run: Path) -> Path:
    """The MCAP file of a run folder, or the file given (CommandError if there is none)."""
    from snake_hil.recording.mcap_run import RECORDING_NAME

    path = run / RECORDING_NAME if run.is_dir() else run
    if not path.is_file():
        raise CommandError(f"{run}: no {RECORDING_NAME} (runs record one since issue 18)" if run.is_dir()
                           else f"{run}: no such run folder or MCAP file")
    return path


def _packets_of(run: Path) -> tuple[Path, list[dict[str, Any]]]:
    """The MCAP file of a run folder (or the file given) and its Dynamixel packets; a file cut
    short is read up to the cut, said on stderr."""
    from snake_hil.recording.mcap_run import read_packets

    path = _recording_of(run)
    notes: list[str] = []
    try:
        packets = read_packets(path, notes)
    except ValueError as err:
        raise CommandError(str(err)) from None
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    return path, packets


def cmd_replay(args: argparse.Namespace) -> int:
    from snake_hil.conformance.dynamixel import recorded_protocol, replay_run
    from snake_hil.scenario import load_scenario
    from snake_hil.wire.canopen.wiring import CanWiring
    from snake_hil.wire.wiring import BusWiring, default_wiring, load_any_wiring

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise CommandError(f"--speed {args.speed}: must be a finite number > 0")
    path, packets = _packets_of(args.run)
    if not packets:
        raise CommandError(f"{path}: no Dynamixel packets recorded (a CANopen run records its frames in bus.asc: "
                           "replay it with replay-can)")
    if not any(packet.get("direction") == "tx" for packet in packets):
        raise CommandError(f"{path}: no instruction packets recorded, nothing to replay")
    protocol = recorded_protocol(packets) or 2
    wiring: BusWiring
    if args.bus is not None:
        loaded = load_any_wiring(args.bus)
        if isinstance(loaded, CanWiring):
            raise CommandError(f'{args.bus}: a CANopen wiring file; replay needs a Dynamixel one (replay-can '
                               "replays CANopen runs)")
        wiring = loaded
    elif (path.parent / "scenario.toml").is_file():
        scenario = load_scenario(path.parent / "scenario.toml")
        wiring = default_wiring(scenario.robot.n, protocol)
    else:
        wiring = BusWiring("", 1_000_000, protocol, (), "<no wiring: 1 Mbit/s, MX-64 register names>")
    if wiring.protocol != protocol:
        raise CommandError(f"{args.bus or wiring.source}: Protocol {wiring.protocol}.0, but {path} recorded "
                           f"Protocol {protocol}.0 packets")
    try:
        report = replay_run(packets, args.port, wiring, args.speed)
    except ValueError as err:
        raise CommandError(f"{path}: {err}") from None
    print(f"replay of {path} ({len(packets)} packets) on {args.port}: {wiring.baud} bps, Protocol "
          f"{wiring.protocol}.0, models from {wiring.source}")
    for line in report.lines():
        print(f"  {line}")
    return 0 if report.conformant else 1


def cmd_trace(args: argparse.Namespace) -> int:
    from snake_hil.recording.mcap_run import read_can_frames
    from snake_hil.wire.dynamixel.protocol import BROADCAST_ID, Instruction

    if args.limit < 0:
        raise CommandError(f"--limit {args.limit}: must be >= 0 (0: all)")
    wanted = {name.upper() for name in args.instruction or []}
    unknown = sorted(wanted - {i.name for i in Instruction} - set(CAN_KINDS))
    if unknown:
        raise CommandError(f"--instruction {', '.join(unknown)}: not an instruction "
                           f"(known: {', '.join(i.name for i in Instruction if i is not Instruction.STATUS)}; "
                           f"on CAN: {', '.join(CAN_KINDS)})")
    path, packets = _packets_of(args.run)
    frames: list[dict[str, Any]] = []
    if not packets:
        try:
            frames = read_can_frames(path)  # its notes were said with the packets'
        except ValueError as err:
            raise CommandError(str(err)) from None
    if frames:
        return _print_can_frames(frames, path, args)

    def lines() -> Iterator[str]:
        answering = ""  # the instruction the status packets that follow answer
        for packet in packets:
            if packet["direction"] == "tx":
                answering = packet["kind"]
            if wanted and (answering if packet["kind"] == "STATUS" else packet["kind"]) not in wanted:
                continue
            broadcast_to_them = packet["id"] == BROADCAST_ID and _names_any(packet, args.ids or [])
            if args.ids and packet["id"] not in args.ids and not broadcast_to_them:
                continue
            fields = {k: v for k, v in packet.items()
                      if k not in ("t", "direction", "protocol", "id", "kind", "bytes")}
            register = fields.pop("register", None)
            if register is not None:  # the address by its name
                fields["address"] = f"{fields['address']} ({register})"
            detail = " ".join(f"{k}={v}" for k, v in fields.items())
            yield (f"{packet['t']:10.3f} {packet['direction']} id {packet['id']:>3} {packet['kind']:<13} {detail}  "
                   f"[{packet['bytes']}]")

    shown = _print_at_most(lines(), args.limit)
    print(f"{shown} of {len(packets)} packets ({path})", file=sys.stderr)
    return 0


def _print_at_most(lines: Iterator[str], limit: int) -> int:
    """Print ``lines``, at most ``limit`` of them (0: all); how many were printed."""
    shown = 0
    for line in lines:
        print(line)
        shown += 1
        if limit and shown >= limit:
            break
    return shown


#: the kinds of CAN frame ``trace --instruction`` picks (an SDO: both its requests and responses)
CAN_KINDS = ("NMT", "SYNC", "EMCY", "SDO", "TPDO1", "TPDO2", "TPDO3", "TPDO4", "RPDO1", "RPDO2", "RPDO3", "RPDO4",
             "HEARTBEAT", "BOOT-UP")


def _print_can_frames(frames: list[dict[str, Any]], path: Path, args: argparse.Namespace) -> int:
    """``trace`` of a CANopen run: one line per frame, its fields decoded."""
    wanted = {name.upper() for name in args.instruction or []}
    ids = set(args.ids or [])

    def lines() -> Iterator[str]:
        for frame in frames:
            kind = frame["kind"]
            if wanted and kind.upper() not in wanted and not (kind.startswith("SDO") and "SDO" in wanted):
                continue
            node = frame["node"]
            if ids and node not in ids and not (kind == "NMT" and frame.get("target") == "all"):
                continue
            fields = {k: v for k, v in frame.items() if k not in ("t", "direction", "cob_id", "kind", "node", "bytes")}
            detail = " ".join(f"{k}={v}" for k, v in fields.items())
            shown_node = "-" if node is None else node
            yield (f"{frame['t']:10.3f} {frame['direction']} 0x{frame['cob_id']:03X} node {shown_node:>3} "
                   f"{kind:<13} {detail}  [{frame['bytes']}]")

    shown = _print_at_most(lines(), args.limit)
    print(f"{shown} of {len(frames)} CAN frames ({path})", file=sys.stderr)
    return 0


def _names_any(packet: dict[str, Any], ids: list[int]) -> bool:
    """A broadcast instruction that addresses one of ``ids`` (a sync read's or write's)."""
    named = (set(packet.get("ids") or []) | {int(i) for i in (packet.get("values") or {})}
             | {int(i) for i in (packet.get("servos") or {})})
    return bool(named & set(ids)) or not named
