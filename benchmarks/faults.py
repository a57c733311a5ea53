"""Fault matrix and soak: what the controller detects, how it reacts, and what the log keeps.

Matrix: every declared fault kind, injected on the wire at 1.5 s for 0.3 s into a lockstep Case 2
run (n = 6, 4 s), plus a bus fault that outlasts the safe-stop bound, plus a controller killed
with SIGKILL during a real-time run on a pty (the servos' Bus Watchdog must stop them). Per row:
what the controller detected, the time from injection to detection, the run's final state, and the
log rows lost (ticks run minus rows in log.csv; for SIGKILL, ticks expected from the wall time the
controller ran after enabling torque minus rows written: bounded by one second of rows).

Soak (``--soak-minutes``): back-to-back lockstep Case 2 runs, each with random faults drawn from a
seeded generator, for the given wall time; reports resident memory after the first run and at the
end (growth target < 5 %), and that every run ended in a defined state with no log row lost.
Usage: python benchmarks/faults.py [--soak-minutes 30] [--skip-matrix]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from snake_hil import hil
from snake_hil.faults import FAULT_KINDS, FaultSpec
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import Scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_n6_case2.toml"
EXTRA: dict[str, dict[str, Any]] = {
    "bus_latency": {"value": 0.05}, "servo_silent": {"servo": 3}, "servo_overload": {"servo": 2},
    "mocap_noise": {"value": 0.01}, "mocap_latency": {"value": 0.2},
}


def rss_mib() -> float:
    """Resident set size of this process [MiB]."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def run_lockstep(scenario: Scenario, out: Path) -> tuple[dict, list[dict], int]:
    result = hil.run_lockstep(scenario, out, hil.default_wiring_for(scenario, None))
    _, data = read_log(result.run_dir)
    return result.summary, read_events(result.run_dir), len(data)


def matrix_row(label: str, scenario: Scenario, out: Path) -> None:
    summary, events, rows = run_lockstep(scenario, out)
    injected = next((e["t"] for e in events if e["event"] == "fault_injected"), None)
    detected = [e for e in events if e["event"] == "fault_detected"]
    if detected and injected is not None:
        names = "+".join(dict.fromkeys(e["fault"] for e in detected))  # every kind, in order of detection
        found = f"{names:25s} {1e3 * (detected[0]['t'] - injected):6.0f} ms"
    elif detected:
        found = f"{'FALSE: ' + detected[0]['fault']:25s} {detected[0]['t']:6.2f} s "
    else:
        found = f"{'NOT DETECTED' if injected is not None else 'nothing':25s} {'-':>6s}   "
    recovered = any(e["event"] == "fault_recovered" for e in events)
    final = summary["stop_reason"] + (" (recovered)" if recovered and summary["completed"] else "")
    print(f"{label:26s} {found}  {final:22s} {summary['ticks'] - rows:5d}")


def killed_controller_row(out: Path) -> None:
    """Real-time run on a pty, controller killed with SIGKILL 3.5 s after it enabled torque."""
    from snake_hil.dynamixel.emulator import EmulatedBus, default_wiring
    from snake_hil.mocap.server import MocapConfig, NatNetServer
    from snake_hil.mocap.sources import ScriptedPose
    from snake_hil.runner import prepare

    scenario = load_scenario(SCENARIO)
    pose = ScriptedPose("static")
    pose.set_pose(prepare(scenario.with_duration(1.0)).reference.sample(0.0).w_d)
    with EmulatedBus(default_wiring(6)) as bus, NatNetServer(MocapConfig(command_port=0, data_port=0), pose) as server:
        controller = subprocess.Popen(
            [sys.executable, "-m", "snake_hil.cli", "run", str(SCENARIO), "--port", bus.port,
             "--mocap", f"127.0.0.1:{server.command_port}", "--out", str(out), "--no-plots"],
            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while not all(bus.read_register(i, "Torque Enable") for i in range(1, 11)):
                time.sleep(0.01)
            torque_on = time.monotonic()  # the control loop starts right after torque on
            time.sleep(3.5)  # the log flushes about once a second
            os.kill(controller.pid, signal.SIGKILL)
            killed = time.monotonic()
            controller.wait()
            while not all(d.watchdog_expired for d in bus.devices) and time.monotonic() - killed < 2.0:
                time.sleep(0.005)
            stopped = time.monotonic() - killed
            silent = time.monotonic() - max(d.last_contact for d in bus.devices)
        finally:
            if controller.poll() is None:
                controller.kill()
                controller.wait()
    (folder,) = list(out.iterdir())
    _, data = read_log(folder)
    expected = round((killed - torque_on) * scenario.run.control_rate)  # ticks the controller ran
    lost = max(0, expected - len(data))
    print(f"{'controller SIGKILL':26s} {'watchdog':25s} {1e3 * stopped:6.0f} ms  "
          f"{'servos stopped':22s} {lost:5d}  (stopped {1e3 * silent:.0f} ms after the last packet; "
          f"bound {scenario.run.control_rate:.0f} rows = 1 s; {len(data)} rows kept)")


def matrix(base: Scenario, tmp: Path) -> None:
    print(f"{'fault':26s} {'detected as':25s} {'after':>9s}  {'final state':22s} {'rows lost':>5s}")
    for kind in FAULT_KINDS:
        fields = {"kind": kind, "at": 1.5, "duration": 0.3, **EXTRA.get(kind, {})}
        if kind in ("servo_overload", "mocap_lost"):
            fields["duration"] = None  # until REBOOT / for good
        matrix_row(kind, dataclasses.replace(base, faults=(FaultSpec(**fields),)), tmp / kind)
    matrix_row("bus_drop 2 s (> bound)", dataclasses.replace(
        base, faults=(FaultSpec("bus_drop", at=1.0, duration=2.0),)), tmp / "long")
    matrix_row("bus_drop random p=0.05", dataclasses.replace(
        base, faults=(FaultSpec("bus_drop", at=0.5, duration=3.0, probability=0.05, seed=1),)), tmp / "random")
    matrix_row("no fault", base, tmp / "none")
    killed_controller_row(tmp / "sigkill")


def random_faults(rng: random.Random, duration: float) -> tuple[FaultSpec, ...]:
    """One to three faults of random kind, start, length and intermittency."""
    faults = []
    for _ in range(rng.randint(1, 3)):
        kind = rng.choice(FAULT_KINDS)
        extra = dict(EXTRA.get(kind, {}))
        if kind in ("servo_silent", "servo_overload"):
            extra["servo"] = rng.randint(1, 10)
        faults.append(FaultSpec(kind, at=round(rng.uniform(1.0, duration - 1.0), 2),
                                duration=round(rng.uniform(0.05, 0.8), 2),
                                probability=rng.choice((1.0, 1.0, 0.3)), seed=rng.randrange(1000), **extra))
    return tuple(faults)


def soak(base: Scenario, minutes: float, tmp: Path, seed: int) -> None:
    rng = random.Random(seed)
    scenario = base.with_duration(20.0)
    deadline = time.monotonic() + 60 * minutes
    outcomes: dict[str, int] = {}
    lost = runs = 0
    baseline = None
    simulated = 0.0
    while time.monotonic() < deadline:
        faults = random_faults(rng, scenario.run.duration)
        try:
            summary, events, rows = run_lockstep(dataclasses.replace(scenario, faults=faults), tmp / f"soak{runs}")
        except Exception as err:  # an undefined end: report it with its faults, keep soaking
            runs += 1
            outcomes[f"UNDEFINED:{type(err).__name__}"] = outcomes.get(f"UNDEFINED:{type(err).__name__}", 0) + 1
            print(f"  run {runs} raised {type(err).__name__}: {err} with faults {faults}", flush=True)
            continue
        runs += 1
        simulated += summary["ticks"] / scenario.run.control_rate
        lost += summary["ticks"] - rows
        reason = summary["stop_reason"]
        defined = reason in ("completed", "safe_stop") and events[-1]["event"] == "run_end"
        key = reason if defined else f"UNDEFINED:{reason}"
        outcomes[key] = outcomes.get(key, 0) + 1
        for folder in (tmp / f"soak{runs - 1}").iterdir():  # keep the disk flat; the log was read
            for file in folder.iterdir():
                file.unlink()
            folder.rmdir()
        if baseline is None:
            baseline = rss_mib()
        if runs % 10 == 0:
            print(f"  {runs} runs, {simulated / 60:.1f} min simulated, RSS {rss_mib():.1f} MiB", flush=True)
    final = rss_mib()
    assert baseline is not None
    print(f"soak: {runs} lockstep Case 2 runs of {scenario.run.duration:.0f} s with random faults in {minutes:.0f} min "
          f"wall ({simulated / 60:.1f} min simulated)")
    print(f"  final states: {outcomes}; log rows lost: {lost}")
    print(f"  RSS after run 1 {baseline:.1f} MiB, at the end {final:.1f} MiB: growth "
          f"{100 * (final - baseline) / baseline:+.2f} % (target < 5 %)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--soak-minutes", type=float, default=0.0, help="also soak for this wall time (0: skip)")
    parser.add_argument("--skip-matrix", action="store_true")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    base = load_scenario(SCENARIO).with_duration(4.0)
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_matrix:
            matrix(base, Path(tmp))
        if args.soak_minutes > 0:
            soak(base, args.soak_minutes, Path(tmp), args.seed)


if __name__ == "__main__":
    main()
