"""Lockstep against direct against bare PyBullet: what the packet path costs on top of the physics.

For n = 6 and n = 8 (the paper's Case 2 scenarios, same duration and seed), in one process:

- ``bare``: the scenario's PyBullet plant (same URDF, time step and drawn physics) stepped for the
  same simulated time, one control period at a time, with the servos idle (torque off);
- ``direct``: :func:`snake_hil.run_modes.direct.run_direct` (plant + servo model + controller, no packets);
- ``lockstep``: :func:`snake_hil.run_modes.lockstep.run_lockstep` on the default wiring (the same plus the
  emulated Dynamixel chain behind the in-process port, the SDK's packet code, and NatNet datagrams
  through the client's decoders);
- ``recorded``: ``lockstep`` writing ``run.mcap`` (:mod:`snake_hil.recording`, by its recorder process),
  as every run does by default; the others run with ``record=False``. The file's size is printed
  scaled to a 100 s run.

The four are interleaved ``--repeats`` times (machine load hits all alike) and the best of each is
kept. Real-time factors are simulated time over the process's CPU time from the first control tick
to the last (through the run's progress callback: set-up and the run folder's end excluded), which
other processes on the machine disturb far less than wall time; the run loop's own wall-clock
factor (``summary.json``) is printed beside them. Bare's is its stepping loop. Printed: the factors,
the time per control tick, and the ratios lockstep/direct and direct/bare. Target (issue 13):
lockstep/direct >= 0.8, i.e. the packet code costs <= 25 % on top of direct.

Then what the recording costs (target, issue 18: lockstep at most 10 % slower with run.mcap). This
machine's CPU times move by up to 40 % between identical runs back to back, more than the target,
so it is measured on ``--pairs`` rounds of ``--pair-duration`` s lockstep runs: without the
recording, with it (written by the recorder process beside the run, the default:
:mod:`snake_hil.recording.recorder`), and written by the run's own process
(``snake_hil.loop.recording_in_process``, as a sweep's runs do), in a rotating order. Each run's tick time is the median
over its windows of 50 ticks (1 s at 50 Hz) of their mean tick (every tick of a window counts; the median drops the
windows the machine's bursts hit); printed are the median and quartiles of the rounds' ratios, in
the run's CPU time and its wall-clock time, the recorder's own CPU time a tick (on the other core)
and its start-up, and the run's and the recorder's CPU time together against lockstep's (what a
sweep that keeps both cores busy pays).

Then the floor: what the packet path costs with no emulator at all -- the unmodified SDK and the
controller's client code (DynamixelChain, the hardware poll, MocapSource and the natnet decoder) on
replayed bytes: each request answered at once with the bytes the emulated chain sent for it. No
emulator can make lockstep cheaper than direct plus that, so it bounds the reachable ratio.

Usage: python benchmarks/lockstep.py [--duration 30] [--repeats 3] [--seed 0] [--n 6 8] [--pairs 12]
       [--pair-duration 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from snake_hil.loop import recording_in_process
from snake_hil.recording.mcap_run import RECORDING_NAME
from snake_hil.run_modes.direct import run_direct
from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.run_setup import RunSetup, prepare
from snake_hil.scenario import Scenario, load_scenario
from snake_hil.scenario.draw import draw
from snake_hil.wire.wiring import default_wiring

ROOT = Path(__file__).resolve().parents[1]
TARGET = 0.8
MODES = ("bare", "direct", "lockstep", "recorded")
RECORDING_TARGET = 1.10


def scenario_for(n: int, duration: float, seed: int) -> Scenario:
    scenario = load_scenario(ROOT / "scenarios" / f"paper_n{n}_case2.toml").with_duration(duration)
    return dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, seed=seed))


def bare_rtf(scenario: Scenario, setup: RunSetup) -> tuple[float, float]:
    """The plant alone: the same world stepped for the run's simulated time, servos idle."""
    from snake_hil.sim.world import plant_for

    run = draw(scenario)
    plant = plant_for(scenario, run)
    try:
        q0, psi0, _ = setup.start_posture()
        plant.put_down(q0, psi0)
        dt = scenario.run.control_period
        ticks = scenario.run.ticks
        cpu, wall = time.process_time(), time.perf_counter()
        for _ in range(ticks):
            plant.advance(dt)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    finally:
        plant.close()
    return ticks * dt / cpu, ticks * dt / wall


class TickClock:
    """Process CPU time and wall-clock time at every control tick (the run's progress callback)."""

    def __init__(self) -> None:
        self.times: list[float] = []
        self.walls: list[float] = []
        self.last_t = 0.0
        self.first_t: float | None = None

    def __call__(self, t: float, _out: object) -> None:
        self.times.append(time.process_time())
        self.walls.append(time.perf_counter())
        self.last_t = t
        if self.first_t is None:
            self.first_t = t

    def rtf(self) -> float:
        if self.first_t is None or len(self.times) < 2:
            raise RuntimeError("the run had fewer than two control ticks")
        return (self.last_t - self.first_t) / (self.times[-1] - self.times[0])

    def window_tick_ms(self, window: int = 50) -> tuple[float, float]:
        """(CPU, wall-clock) ms a control tick: the median over the run's windows of ``window``
        ticks of their mean tick. Every tick of a window counts (those that draw the scenes, send
        the recorder its batch or decide a mode too: their periods divide the window), and the
        median keeps the windows the machine's bursts did not hit."""
        if len(self.times) <= window:
            raise RuntimeError(f"the run had fewer than {window + 1} control ticks")

        def median(times: list[float]) -> float:
            stamps = np.asarray(times)[::window]
            return 1e3 * float(np.median(np.diff(stamps))) / window

        return median(self.times), median(self.walls)


@dataclasses.dataclass
class RunCost:
    """One run's figures: real-time factors (CPU, the loop's wall clock), run.mcap's bytes, the
    mean tick's CPU and wall-clock ms, and the recorder process's CPU ms a tick (its start-up apart)."""

    cpu_rtf: float
    wall_rtf: float
    recording_bytes: int = 0
    tick_cpu_ms: float = 0.0
    tick_wall_ms: float = 0.0
    recorder_tick_ms: float = 0.0
    recorder_startup_s: float = 0.0


#: the answers of the recorder processes (:mod:`snake_hil.recording.recorder`) of the runs so far
RECORDER_REPORTS: list[dict[str, Any]] = []


def _keep_recorder_reports() -> None:
    from snake_hil.recording.recorder import RecorderProcess

    close = RecorderProcess.close

    def keeping(self: RecorderProcess) -> None:
        try:
            close(self)
        finally:
            RECORDER_REPORTS.append(self.report or {})

    RecorderProcess.close = keeping  # type: ignore[method-assign]


def run_rtf(mode: str, scenario: Scenario, setup: RunSetup, out: str) -> RunCost:
    """One run of a mode (:data:`MODES`, or ``in-process``: recorded by the run's own process)."""
    if mode == "bare":
        return RunCost(*bare_rtf(scenario, setup))
    ticks = TickClock()
    reports = len(RECORDER_REPORTS)
    if mode == "direct":
        result = run_direct(scenario, out, ticks, setup=setup, record=False)
    else:
        with recording_in_process(mode == "in-process"):
            result = run_lockstep(scenario, out, default_wiring(scenario.robot.n), ticks, setup=setup,
                                  record=mode in ("recorded", "in-process"))
    summary = result.summary
    if not summary["completed"]:
        raise RuntimeError(f"{mode} n = {scenario.robot.n} did not complete: {summary['stop_detail']}")
    recording = Path(result.run_dir) / RECORDING_NAME
    size = recording.stat().st_size if recording.exists() else 0
    cost = RunCost(ticks.rtf(), float(summary["realtime_factor"]), size, *ticks.window_tick_ms())
    if len(RECORDER_REPORTS) > reports and RECORDER_REPORTS[-1].get("ok"):
        report = RECORDER_REPORTS[-1]
        cost.recorder_tick_ms = 1e3 * (report["cpu_s"] - report["startup_cpu_s"]) / report["ticks"]
        cost.recorder_startup_s = report["startup_cpu_s"]
    return cost


def replaying_port(chain: Any, clock: Any, baud: int) -> tuple[Any, Any]:
    """(recording port, replaying port) on an emulated chain: the first answers through the
    emulator and remembers its reply bytes by request; the second answers from that memory."""
    from snake_hil.emulator.dynamixel.link import InProcessPort

    replies: dict[bytes, bytearray] = {}

    class Recording(InProcessPort):
        request = b""

        def writePort(self, packet: Any) -> int:  # noqa: N802 - SDK API
            self.request = bytes(packet)
            replies.setdefault(self.request, bytearray())
            return int(super().writePort(packet))

        def readPort(self, length: int) -> bytes:  # noqa: N802
            data: bytes = super().readPort(length)
            replies[self.request] += data
            return data

    class Replaying(InProcessPort):
        def writePort(self, packet: Any) -> int:  # noqa: N802
            self._arrived += replies.get(bytes(packet), b"")
            return len(packet)

        def readPort(self, length: int) -> bytes:  # noqa: N802
            out = bytes(self._arrived[:length])
            del self._arrived[:length]
            return out

    ports = Recording(chain, clock, baudrate=baud), Replaying(chain, clock, baudrate=baud)
    for port in ports:
        port.openPort()
        port.setBaudRate(baud)
    return ports


def floor_ms(n: int, scenario: Scenario, ticks: int = 3000) -> float:
    """CPU ms a control tick of the SDK and the client code alone (replayed bytes, see the docstring)."""
    from snake_hil.clock import VirtualClock
    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.natnet.feed import InProcessFrameFeed
    from snake_hil.emulator.natnet.server import MocapConfig
    from snake_hil.robot.chain import JointCommand
    from snake_hil.robot.dynamixel import DynamixelChain
    from snake_hil.robot.mocap import IN_PROCESS, MocapClientConfig, MocapSource

    wiring = default_wiring(n)
    clock = VirtualClock()
    bus = EmulatedBus(wiring)
    chain = DynamixelChain(wiring, "unused", n, scenario.run.yaw_command, dt=scenario.run.control_period)
    recording, replaying = replaying_port(bus.chain, clock, wiring.baud)
    poll_every = round(scenario.safety.hardware_poll / scenario.run.control_period)
    u, pitch = np.full(n - 1, 0.1), np.zeros(n - 1)

    def cycle(tick: int) -> None:  # what WiredRobot does on the bus in one tick
        chain.read()
        if tick % poll_every == 0:
            chain.hardware_errors()
        elif tick % poll_every == poll_every // 2:
            chain.expired_watchdogs()
        chain.write(JointCommand(u, pitch, chain.last_reading.phi, scenario.run.control_period))

    chain.port, chain._opened = recording, True
    chain.start()
    for tick in range(poll_every):  # every kind of request once, recorded
        cycle(tick)
    chain.port, chain._reader, chain._byte_readers = replaying, None, {}
    config = MocapConfig()
    source = MocapSource(MocapClientConfig(up_axis=config.up_axis, offset=config.offset), clock)
    datagrams: list[bytes] = []
    tip, quaternion = np.array([0.1, 0.2, 0.05]), np.array([0.0, 0.0, 0.0, 1.0])
    feed = InProcessFrameFeed(lambda t: (tip, quaternion), config, clock, source.attach_in_process())
    for _ in range(ticks):  # the frames of the run, made beforehand: only their decoding is timed
        datagrams.append(feed.maker.make(tip, quaternion, clock.now())[0])
        clock.advance(scenario.run.control_period)
    start = time.process_time()
    for tick in range(ticks):
        cycle(tick)
        source.feed(datagrams[tick], IN_PROCESS)
    elapsed = time.process_time() - start
    if chain.read_failures or source.latest().w is None:
        raise RuntimeError("the replayed exchanges failed: the floor would be meaningless")
    return 1e3 * elapsed / ticks


def main() -> None:
    _keep_recorder_reports()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved rounds; the best of each is kept")
    parser.add_argument("--seed", type=int, default=0, help="[run] seed of every run")
    parser.add_argument("--n", type=int, nargs="+", default=[6, 8], choices=(6, 8))
    parser.add_argument("--pairs", type=int, default=12,
                        help="rounds of short runs without run.mcap, with it, and with it written in-process")
    parser.add_argument("--pair-duration", type=float, default=10.0, help="simulated seconds of each such run")
    args = parser.parse_args()
    scenarios = {n: scenario_for(n, args.duration, args.seed) for n in args.n}
    setups = {n: prepare(scenarios[n]) for n in args.n}
    best: dict[tuple[int, str], tuple[float, float]] = {}
    recording_ratios: dict[int, list[float]] = {n: [] for n in args.n}
    recording_bytes: dict[int, int] = {}
    with tempfile.TemporaryDirectory(prefix="bench_lockstep_") as out:
        for round_ in range(args.repeats):
            for n in args.n:
                factors = {}
                for mode in MODES:
                    cost = run_rtf(mode, scenarios[n], setups[n], out)
                    cpu, wall = cost.cpu_rtf, cost.wall_rtf
                    factors[mode] = cpu
                    if cost.recording_bytes:
                        recording_bytes[n] = cost.recording_bytes
                    kept = best.get((n, mode), (0.0, 0.0))
                    best[(n, mode)] = (max(kept[0], cpu), max(kept[1], wall))
                    print(f"  round {round_ + 1}: n = {n} {mode:<8} real-time factor {cpu:6.2f} (wall {wall:6.2f})",
                          flush=True)
                recording_ratios[n].append(factors["lockstep"] / factors["recorded"])
    print(f"\n{args.duration:g} s simulated, seed {args.seed}, best of {args.repeats} interleaved rounds; real-time "
          "factor = simulated time / CPU time of the control ticks (wall clock in brackets); ms = CPU time per "
          "control tick")
    for n in args.n:
        dt = scenarios[n].run.control_period
        cpu_of = {mode: best[(n, mode)][0] for mode in MODES}
        wall_of = {mode: best[(n, mode)][1] for mode in MODES}
        per_tick = {mode: 1e3 * dt / cpu_of[mode] for mode in MODES}
        ratio = cpu_of["lockstep"] / cpu_of["direct"]
        print(f"n = {n}: " + ", ".join(f"{m} {cpu_of[m]:.2f} [{wall_of[m]:.2f}] ({per_tick[m]:.2f} ms)" for m in MODES))
        print(f"    lockstep/direct {ratio:.2f} (target >= {TARGET}: {'met' if ratio >= TARGET else 'MISSED'}; "
              f"wall {wall_of['lockstep'] / wall_of['direct']:.2f}); "
              f"direct/bare {cpu_of['direct'] / cpu_of['bare']:.2f}; "
              f"packet path {per_tick['lockstep'] - per_tick['direct']:.2f} ms a tick = "
              f"{100 * (per_tick['lockstep'] / per_tick['direct'] - 1):.0f} % on top of direct")
        print(f"    run.mcap: lockstep/recorded {cpu_of['lockstep'] / cpu_of['recorded']:.3f}x (best of each), "
              f"{float(np.median(recording_ratios[n])):.3f}x (median of the rounds' pairs); "
              f"{recording_bytes.get(n, 0) / 1e6 * 100 / args.duration:.1f} MB per 100 s")
        floor = floor_ms(n, scenarios[n])
        reachable = per_tick["direct"] / (per_tick["direct"] + floor)
        print(f"    floor: the SDK + client code on replayed bytes (no emulator) {floor:.2f} ms a tick; with an "
              f"emulator that cost nothing lockstep/direct would be {reachable:.2f}; "
              f"the emulator's own share today {per_tick['lockstep'] - per_tick['direct'] - floor:.2f} ms a tick")

    for n in args.n:
        recording_cost(n, args.pairs, args.pair_duration, args.seed)


def recording_cost(n: int, pairs: int, duration: float, seed: int) -> None:
    """The recording's cost on ``pairs`` rounds of short lockstep runs without it, with the
    recorder process and with the run writing it itself (see the docstring)."""
    scenario = scenario_for(n, duration, seed)
    setup = prepare(scenario)
    variants = ("lockstep", "recorded", "in-process")
    costs: dict[str, list[RunCost]] = {mode: [] for mode in variants}
    ratios: dict[str, list[float]] = {"recorded": [], "in-process": [], "recorded wall": []}
    with tempfile.TemporaryDirectory(prefix="bench_recording_") as out:
        for round_ in range(pairs):
            order = variants[round_ % 3:] + variants[:round_ % 3]
            cost = {mode: run_rtf(mode, scenario, setup, out) for mode in order}
            for mode in variants:
                costs[mode].append(cost[mode])
            for mode in ("recorded", "in-process"):
                ratios[mode].append(cost[mode].tick_cpu_ms / cost["lockstep"].tick_cpu_ms)
            ratios["recorded wall"].append(cost["recorded"].tick_wall_ms / cost["lockstep"].tick_wall_ms)
    def tick_ms(mode: str) -> float:
        return float(np.median([c.tick_cpu_ms for c in costs[mode]]))

    def spread(values: list[float]) -> str:
        low, middle, high = np.percentile(values, [25, 50, 75])
        return f"{middle:.3f}x (quartiles {low:.3f}-{high:.3f})"

    recorder_ms = float(np.median([c.recorder_tick_ms for c in costs["recorded"]]))
    startup = float(np.median([c.recorder_startup_s for c in costs["recorded"]]))
    middle = float(np.median(ratios["recorded"]))
    verdict = "met" if middle <= RECORDING_TARGET else "MISSED"
    print(f"n = {n}: run.mcap over {pairs} rounds of {duration:g} s runs, tick CPU of the run's process "
          "(median of its 1 s windows): "
          f"{tick_ms('lockstep'):.2f} ms without, {tick_ms('recorded'):.2f} ms with the recorder process, "
          f"{tick_ms('in-process'):.2f} ms writing it itself", flush=True)
    print(f"    recorded/lockstep {spread(ratios['recorded'])} (target <= {RECORDING_TARGET:.2f}: {verdict}); "
          f"wall clock {spread(ratios['recorded wall'])}; in-process/lockstep {spread(ratios['in-process'])}")
    dt = scenario.run.control_period

    def in_all(seconds: float) -> float:  # the run's and the recorder's CPU a tick, its start-up spread over the run
        return (tick_ms("recorded") + recorder_ms + 1e3 * startup * dt / seconds) / tick_ms("lockstep")

    print(f"    the recorder process: {recorder_ms:.2f} ms CPU a tick on the other core, and its start-up "
          f"{startup:.2f} s CPU a run; the run's process and the recorder together against lockstep "
          f"{in_all(duration):.3f}x for these {duration:g} s runs, {in_all(100.0):.3f}x for a 100 s run "
          f"(in-process: {float(np.median(ratios['in-process'])):.3f}x); "
          f"run.mcap {float(np.median([c.recording_bytes for c in costs['recorded']])) / 1e6 * 100 / duration:.1f} "
          "MB per 100 s", flush=True)


if __name__ == "__main__":
    main()
