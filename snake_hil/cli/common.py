"""What the command groups share: exit statuses, the flags of runs and of the wire, defaults
resolved from the project (never from the working directory), the progress line and the report."""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # the parser is built without them: `snake-hil --help` loads no numpy, scipy or numba
    from snake_hil.scenario import Scenario
    from snake_hil.wire.wiring import AnyWiring

#: every exit status of snake-hil: (status, the run's stop reason it stands for or "", meaning); the
#: one table the codes, --help's epilog and the docs' reference come from
EXIT_STATUSES = (
    (0, "completed", "completed"),
    (1, "error", "an error during the run (the robot was still stopped); sweep: a run failed or stopped early"),
    (2, "", "bad input or refused before torque (one line names the problem; nothing moved)"),
    (3, "safe_stop", "safe stop after a fault"),
    (4, "diverged", "diverged: a non-finite state, or a tracked point a thousand body lengths off its reference"),
    (5, "", "the safe stop could not confirm every servo off (takes precedence over the others)"),
    (130, "interrupted", "Ctrl-C (SIGINT): stopped through the safe stop, the run folder complete"),
    (143, "terminated", "SIGTERM: as Ctrl-C"),
)
EXIT_USAGE = 2
#: every way a run can end has its own exit status
EXIT_CODES = {reason: code for code, reason, _ in EXIT_STATUSES if reason}
#: the safe stop could not confirm every servo torque off (takes precedence over the stop reason)
EXIT_NOT_STOPPED = 5
EXIT_EPILOG = "exit status: " + ", ".join(f"{code} {meaning.split(' (')[0].split(':')[0]}"
                                          for code, _, meaning in EXIT_STATUSES)

def user_errors() -> tuple[type[BaseException], ...]:
    """Problems of the user's input or setup: one line, exit status 2 (imported when a command
    fails, not to build the parser)."""
    from snake_hil.loop import RunFolderError
    from snake_hil.plots import FiguresUnavailableError
    from snake_hil.ports import LinkPathError, PortError
    from snake_hil.reference.placement import PlacementError
    from snake_hil.robot.chain import ChainError
    from snake_hil.robot.io import MocapAddressError
    from snake_hil.robot.mocap import MocapConnectError
    from snake_hil.scenario import ScenarioError
    from snake_hil.wire.dynamixel import ModelFileError
    from snake_hil.wire.wiring import WiringError

    return (ScenarioError, PlacementError, WiringError, ModelFileError, ChainError, PortError, MocapConnectError,
            MocapAddressError, RunFolderError, FiguresUnavailableError, LinkPathError, TimeoutError)


class CommandError(Exception):
    """A usage problem the command found itself (one line, exit status 2)."""


#: the project folder, when snake_hil runs from a checkout (it holds scenarios/ and bus/)
PROJECT_ROOT = Path(__file__).resolve().parents[2]


def project_file(relative: str) -> Path:
    """A file of the project checkout (e.g. ``scenarios/paper_n6_case2.toml``), wherever the shell is."""
    path = PROJECT_ROOT / relative
    if not path.exists():
        raise CommandError(f"{relative} is not in {PROJECT_ROOT} (snake_hil is not run from its checkout); "
                           "name the file explicitly")
    return path


def wiring_for_run(scenario: Scenario, bus: Path | None) -> AnyWiring:
    """The wiring file given (Dynamixel or CANopen), else the n-link chain by convention (the same
    as ``bus/sim{n}.toml``)."""
    from snake_hil.wire.wiring import default_wiring, load_any_wiring

    return load_any_wiring(bus) if bus else default_wiring(scenario.robot.n)


def check_links(n: int) -> None:
    from snake_hil.scenario import MAX_LINKS, MIN_LINKS

    if not MIN_LINKS <= n <= MAX_LINKS:
        raise CommandError(f"n = {n}: scenarios use robots of {MIN_LINKS}..{MAX_LINKS} links")


# --- flags ---------------------------------------------------------------------------------------

def add_run_flags(parser: argparse.ArgumentParser) -> None:
    """--duration, --out, --no-plots, --bus: every command that runs a scenario."""
    parser.add_argument("--duration", type=float, help="override [run] duration [s]")
    parser.add_argument("--out", type=Path, default=Path("runs"),
                        help="folder that receives the run folder (default: runs)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG figures")
    parser.add_argument("--bus", type=Path,
                        help="wiring file (default: the n-link chain of bus/sim{n}.toml: IDs 1..n-1 yaw, then pitch)")
    parser.add_argument("--no-recording", action="store_true",
                        help="skip run.mcap (the Foxglove recording of the run: robot, tracking, events, packets)")
    parser.add_argument("--can-trace", choices=("asc", "blf"), default="asc",
                        help="on a CANopen chain, the run folder's trace of every CAN frame: bus.asc (Vector ASCII, "
                             "default) or bus.blf (Vector binary logging)")


def add_wire_flags(parser: argparse.ArgumentParser) -> None:
    """--port, --mocap, --mocap-interface: a robot on the wire."""
    parser.add_argument("--port", help="the chain's port: a device (/dev/ttyUSB0, an emulator's pty) or a URL "
                                       "(spy:<port>, emulated:<wiring.toml>)")
    parser.add_argument("--mocap", help="NatNet host[:command port] (the Motive host; --mode robot needs it, a "
                                        "realtime run defaults to 127.0.0.1:1510 and says so)")
    parser.add_argument("--mocap-interface", metavar="ADDRESS",
                        help="local address to receive the NatNet stream on (default: the interface that routes "
                             "to the mocap host)")
    parser.add_argument("--mocap-frame-port", choices=("announced", "first"), default="announced",
                        help="unicast frames only from the data port the server announces (default, as Motive "
                             "sends them), or from the port the first frame came from (snake-hil mocap serve "
                             "--unicast-to both / data)")


def with_duration(scenario: Scenario, duration: float | None) -> Scenario:
    from snake_hil.scenario import ScenarioError

    if duration is None:
        return scenario
    if not (math.isfinite(duration) and duration > 0):
        raise ScenarioError(f"--duration {duration}: must be a finite number of seconds > 0")
    return scenario.with_duration(duration)


def preflight(scenario: Scenario, physics_here: bool, plots: bool) -> None:
    """What must work before anything starts: the figures' back end, a display for a GUI plant."""
    from snake_hil.scenario import ScenarioError

    if plots:
        from snake_hil.plots import ensure_backend

        ensure_backend()
    if scenario.plant.gui and physics_here:
        from snake_hil.sim.world import display_problem

        problem = display_problem()
        if problem is not None:
            raise ScenarioError(
                f"{scenario.source}: [plant] gui = true: {problem} (use gui = false on a headless machine)"
            )


# --- signals -------------------------------------------------------------------------------------

def stop_runs_on_sigterm() -> None:
    """SIGTERM stops a run exactly like Ctrl-C (safe stop, complete folder), as ``terminated``."""

    from snake_hil.loop import raise_terminated

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, raise_terminated)


def stop_on_sigterm() -> threading.Event:
    """An event that SIGTERM sets (a service stopped by its parent process).

    The handler sets it from a thread of its own: a handler runs in the main thread between two
    bytecodes, and one that called ``Event.set`` while the main thread was inside ``Event.set``
    (its lock held, a second SIGTERM) would wait for that lock forever -- a plant orphaned by a
    killed ``hil`` did. Later signals, once one is handled, do nothing."""
    stop = threading.Event()
    handled: list[int] = []

    def on_sigterm(number: int, _frame: Any) -> None:
        if handled:
            return
        handled.append(number)
        threading.Thread(target=stop.set, name="sigterm", daemon=True).start()

    signal.signal(signal.SIGTERM, on_sigterm)
    return stop


def wait_for_stop() -> None:
    """Block until Ctrl-C or SIGTERM (the emulator services run in their own threads)."""
    stop = stop_on_sigterm()
    with contextlib.suppress(KeyboardInterrupt):
        while not stop.wait(0.5):
            pass


# --- output --------------------------------------------------------------------------------------

def format_list(values: Sequence[float], digits: int = 4) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _fmt(value: Any, spec: str, missing: str = "n/a") -> str:
    return missing if value is None else format(value, spec)


class Progress:
    """A run's progress on stderr: in a terminal a progress bar (tqdm: simulated time of the run's
    duration, elapsed and remaining wall time, sigma and the current largest f_i); otherwise a
    plain line every 10 s (a log file or CI keeps readable lines, no carriage returns)."""

    def __init__(self, duration: float, tty: bool | None = None) -> None:
        self.duration = duration
        self._last = 0.0
        self._tty = sys.stderr.isatty() if tty is None else tty
        self._bar: Any = None
        self._shown = 0.0
        if self._tty:
            from tqdm import tqdm

            self._bar = tqdm(total=round(duration, 3), desc="run", unit="s", file=sys.stderr, dynamic_ncols=True,
                             bar_format="{desc} {percentage:3.0f}%|{bar}| {n:.1f}/{total:g} s "
                                        "[{elapsed}<{remaining}{postfix}]")

    def __call__(self, t: float, out: Any) -> None:
        now = time.monotonic()
        if now - self._last < (0.25 if self._tty else 10.0):
            return
        self._last = now
        if self._bar is not None:
            self._bar.set_postfix_str(f"sigma {out.sigma:>3}  max f {max(out.f):.4f} m", refresh=False)
            self._bar.update(round(t - self._shown, 3))
            self._shown = t
            return
        print(f"  t = {t:6.1f} / {self.duration:g} s   sigma = {out.sigma:>3}   max f = {max(out.f):.4f} m",
              file=sys.stderr, flush=True)

    def done(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def report(result: Any, scenario: Scenario, setup: Any, no_plots: bool) -> int:
    """Print what a run did, draw its figures; the exit status of its ending."""
    summary: dict[str, Any] = result.summary
    print(f"run folder: {result.run_dir}")
    why = summary.get("stop_detail") or summary["stop_reason"]
    state = "completed" if summary["completed"] else f"stopped early ({why})"
    print(f"  {state}: {summary['duration_s']:.2f} s simulated in {summary['wall_time_s']:.2f} s "
          f"({_fmt(summary['realtime_factor'], '.1f')}x real time)")
    print(f"  max f_i [m]:  {format_list(summary['max_f'])}")
    print(f"  mean f_i [m]: {format_list(summary['mean_f'])}")
    print(f"  min d = {_fmt(summary['min_d'], '.4f')} m, min k = {_fmt(summary['min_k'], '.3g')}, "
          f"modes used: {summary['modes_used']} ({summary['mode_switches']} switches)")
    if summary.get("decisions_without_admissible_mode"):
        print(f"  {summary['decisions_without_admissible_mode']} of {summary['decisions']} mode decisions found no "
              "admissible mode and kept the current one (reasons in events.jsonl)")
    if summary.get("decision_timing") == "ahead" and summary.get("decisions"):
        probe = summary.get("decision_probe_s")
        how = "" if probe is None else f" (auto: the slowest probe decision took {1e3 * probe:.1f} ms)"
        print(f"  mode decisions started {summary['decision_lead_s']:g} s ahead of their switching times{how}: longest "
              f"{summary['decision_compute_max_ms']:.1f} ms, {summary['decisions_late']} of {summary['decisions']} "
              "late" + (f", {summary['deadline_misses_while_deciding']} deadline misses while one was computing"
                        if "deadline_misses_while_deciding" in summary else ""))
    if "lift_mismatch_fraction" in summary:  # the plant's ground truth
        print(f"  ground truth: sideslip of grounded wheels mean {100 * (summary['sideslip_mean'] or 0):.2f} %, "
              f"p95 {100 * (summary['sideslip_p95'] or 0):.1f} % of their forward speed; commanded mode not met "
              f"on {100 * summary['lift_mismatch_fraction']:.1f} % of ticks; "
              f"{summary['head_slip_events']} head slide(s) against the reference")
    if "live_targets_accepted" in summary:  # a live head path
        refused = summary.get("live_targets_rejected") or {}
        shown = ", ".join(f"{count} {reason}" for reason, count in refused.items()) or "none"
        print(f"  live path: {summary['live_targets_accepted']} targets accepted, refused: {shown}; "
              f"{summary['live_path_nodes']} nodes, grown {summary['live_path_length_m']:.3f} m past the start")
    if "body_contacts" in summary:  # obstacles in the plant
        print(f"  obstacles: {summary['body_contacts']} contact(s), {summary['contact_time_s']:.2f} s in contact, "
              f"deepest {1e3 * summary['max_penetration_m']:.1f} mm")
    if "bus_read_failures" in summary:  # a robot on the wire (emulated or physical)
        loop = summary.get("loop_hz")
        print(f"  loop {loop:.1f} Hz, {summary['deadline_misses']} deadline misses, "
              f"{summary.get('stale_mocap_ticks', 0)} stale mocap ticks, "
              f"{summary.get('bus_read_failures', 0)} failed reads" if loop else "  loop: no ticks")
    if summary.get("can_bus_load_mean") is not None:  # a CANopen chain
        print(f"  CAN bus: {summary['can_frames']} frames at {summary['can_bitrate'] / 1000:g} kbit/s, load "
              f"{100 * summary['can_bus_load_mean']:.1f} % of a control period (peak "
              f"{100 * summary['can_bus_load_peak']:.1f} %), {summary['can_error_frames']} error frames")
    faults = summary.get("faults_detected") or []
    if faults:
        shown = ", ".join(f"{f['fault']} at {f['t']:.2f} s" for f in faults[:6])
        more = f" and {len(faults) - 6} more" if len(faults) > 6 else ""
        print(f"  faults detected: {shown}{more} (events.jsonl has each reaction)")
    not_stopped = summary.get("servos_not_stopped") or []
    if not_stopped:
        print(f"  SAFE STOP INCOMPLETE: servo(s) {not_stopped} could not be confirmed torque off "
              f"({summary.get('safe_stop_detail', '')}); check the robot", file=sys.stderr)
    unwritten = summary.get("run_folder_error")
    if not no_plots and summary["ticks"] > 1:
        from snake_hil.plots import plot_run

        try:
            figures = plot_run(result.run_dir, scenario.robot, setup.reference_curve(summary["duration_s"]),
                               title=scenario.name, obstacles=setup.obstacle_solids())
            print(f"  figures: {result.run_dir}/{{{','.join(p.name for p in figures)}}}")
        except OSError as err:
            print(f"  figures: not written ({err.strerror or err})")
            unwritten = unwritten or f"{err.strerror or err}"
    if unwritten:
        print(f"snake-hil: error: the run folder {result.run_dir} is incomplete: {unwritten} (it keeps what fit)",
              file=sys.stderr)
    if not_stopped:
        return EXIT_NOT_STOPPED
    code = EXIT_CODES.get(summary["stop_reason"], 1)
    return code if code or not unwritten else 1
