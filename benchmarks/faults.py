"""Fault matrix and soak: what the controller detects, how it reacts, and what the log keeps.

Matrix: every declared fault kind, injected on the wire at 1.5 s for 0.3 s into a lockstep Case 2
run (n = 6, 4 s), plus a bus fault that outlasts the safe-stop bound; then the process faults of a
real-time run: the controller killed with SIGKILL on a Protocol 2.0 and a 1.0 chain (how far the
joints move afterwards), the plant process killed, and `snake-hil hil` stopped by SIGTERM, SIGKILL
or a Ctrl-C to its whole process group (whether the safe stop reached the servos, whether the plant
process outlived it and then went). Per row:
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

from snake_hil.run_modes import lockstep
from snake_hil.runs import read_events, read_log
from snake_hil.scenario import Scenario, load_scenario
from snake_hil.scenario.faults import CAN_KINDS, FAULT_KINDS, FaultSpec
from snake_hil.wire.wiring import default_wiring, load_any_wiring

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "paper_n6_case2.toml"
EXTRA: dict[str, dict[str, Any]] = {
    "bus_latency": {"value": 0.05}, "servo_silent": {"servo": 3}, "servo_overload": {"servo": 2},
    "mocap_noise": {"value": 0.01}, "mocap_latency": {"value": 0.2},
    "bus_position_forged": {"servo": 3, "value": 1.0}, "can_position_forged": {"servo": 3, "value": 1.0},
}
#: the CAN kinds run on the CANopen chain (a Dynamixel wiring refuses them, as it should)
CAN_WIRING = ROOT / "bus" / "sim6_canopen.toml"


def rss_mib() -> float:
    """Resident set size of this process [MiB]."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def run_lockstep(scenario: Scenario, out: Path) -> tuple[dict, list[dict], int]:
    on_can = any(fault.kind in CAN_KINDS for fault in scenario.faults)
    wiring = load_any_wiring(CAN_WIRING) if on_can else default_wiring(scenario.robot.n)
    result = lockstep.run_lockstep(scenario, out, wiring)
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


def _cli(*args: str) -> subprocess.Popen[str]:
    """``snake-hil ARGS`` in its own session, as a user starts it from a terminal."""
    return subprocess.Popen([sys.executable, "-m", "snake_hil.cli", *args], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _rows(out: Path) -> int:
    folders = list(out.iterdir()) if out.exists() else []
    return len(read_log(folders[0])[1]) if folders and (folders[0] / "log.csv").exists() else 0


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wiring_file(wiring: Any, path: Path) -> Path:
    lines = ["spec = 1", 'port = "sim"', f"baud = {wiring.baud}", f"protocol = {wiring.protocol}"]
    for servo in wiring.servos:
        lines += ["[[servo]]", f"id = {servo.id}", f"model = {servo.model}", f'joint = "{servo.joint}"']
    path.write_text("\n".join(lines) + "\n")
    return path


def killed_controller_row(out: Path, protocol: int) -> None:
    """Real-time run on a pty, controller killed with SIGKILL 3.5 s after it enabled torque; then how
    far every joint moved in the 1.5 s after (2.0: the Bus Watchdog stops it; 1.0: the last step)."""
    from snake_hil.emulator.dynamixel.bus import EmulatedBus
    from snake_hil.emulator.natnet.server import MocapConfig, NatNetServer
    from snake_hil.emulator.natnet.sources import ScriptedPose
    from snake_hil.run_setup import prepare
    from snake_hil.wire.wiring import default_wiring

    scenario = load_scenario(SCENARIO)
    pose = ScriptedPose("static")
    pose.set_pose(prepare(scenario.with_duration(1.0)).reference.sample(0.0).w_d)
    out.mkdir(parents=True, exist_ok=True)
    wiring = default_wiring(6, protocol=protocol)
    with EmulatedBus(wiring) as bus, NatNetServer(MocapConfig(command_port=0, data_port=0), pose) as server:
        controller = _cli("run", str(SCENARIO), "--port", bus.port, "--bus", str(_wiring_file(wiring, out / "w.toml")),
                          "--mocap", f"127.0.0.1:{server.command_port}", "--out", str(out / "runs"), "--no-plots")
        try:
            while not all(bus.read_register(i, "Torque Enable") for i in range(1, 11)):
                time.sleep(0.01)
            torque_on = time.monotonic()  # the control loop starts right after torque on
            time.sleep(3.5)  # the log flushes about once a second
            os.kill(controller.pid, signal.SIGKILL)
            killed = time.monotonic()
            at_kill = [bus.ideal[i].present_position for i in range(1, 11)]
            controller.communicate()
            if protocol == 2:
                while not all(d.watchdog_expired for d in bus.devices) and time.monotonic() - killed < 2.0:
                    time.sleep(0.005)
                how = f"watchdog after {1e3 * (time.monotonic() - killed):.0f} ms"
            else:
                how = "no watchdog (1.0)"
            time.sleep(max(0.0, killed + 1.5 - time.monotonic()))
            drift = max(abs(bus.ideal[i].present_position - a) for i, a in zip(range(1, 11), at_kill, strict=True))
        finally:
            if controller.poll() is None:
                controller.kill()
                controller.communicate()
    (folder,) = list((out / "runs").iterdir())
    _, data = read_log(folder)
    expected = round((killed - torque_on) * scenario.run.control_rate)  # ticks the controller ran
    lost = max(0, expected - len(data))
    print(f"{f'controller SIGKILL, {protocol}.0':26s} {how:34s}  {f'max joint drift {drift:.3f} rad':22s} {lost:5d}"
          f"  (1.5 s after the kill; one step = 0.060 rad; log bound {scenario.run.control_rate:.0f} rows)")


def _wait_line(process: subprocess.Popen[str], prefix: str) -> str:
    import select

    assert process.stdout is not None
    deadline = time.monotonic() + 120
    seen = []
    while time.monotonic() < deadline:  # other lines (hil's header) may come first
        ready, _, _ = select.select([process.stdout], [], [], max(0.0, deadline - time.monotonic()))
        line = process.stdout.readline() if ready else ""
        if not line:
            break
        if line.startswith(prefix):
            return line
        seen.append(line)
    raise RuntimeError(f"expected a line starting {prefix!r}, got {seen!r}")


def _run_end(out: Path) -> tuple[dict, list[dict], int]:
    import json

    (folder,) = list(out.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    return summary, read_events(folder), summary["ticks"] - len(read_log(folder)[1])


def killed_plant_row(out: Path) -> None:
    """`snake-hil plant` killed with SIGKILL while a controller runs against it."""
    plant = _cli("plant", "--scenario", str(SCENARIO), "--mocap-port", "0")
    try:
        line = _wait_line(plant, "plant ready")
        port, mocap = line.split("port ", 1)[1].split(" mocap ", 1)
        controller = _cli("run", str(SCENARIO), "--port", port, "--mocap", mocap.strip(), "--duration", "60",
                          "--no-plots", "--out", str(out))
        while _rows(out) < 150:
            time.sleep(0.02)
        os.killpg(plant.pid, signal.SIGKILL)
        killed = time.monotonic()
        _, err = controller.communicate(timeout=60)
        ended = time.monotonic() - killed
    finally:
        if plant.poll() is None:
            os.killpg(plant.pid, signal.SIGKILL)
        plant.communicate()
    summary, events, lost = _run_end(out)
    found = next((e for e in events if e["event"] == "fault_detected"), None)
    what = f"{found['fault']} (exit {controller.returncode})" if found else "NOT DETECTED"
    final = f"{summary['stop_reason']}, {len(summary['servos_not_stopped'])} unconfirmed"
    traceback = "no traceback" if "Traceback" not in err else "TRACEBACK"
    print(f"{'plant SIGKILL':26s} {what:25s} {1e3 * ended:6.0f} ms  {final:22s} {lost:5d}"
          f"  ({traceback}; last event {events[-1]['event']})")


def signalled_hil_row(out: Path, how: str) -> None:
    """`snake-hil hil` stopped by SIGTERM, SIGKILL, or SIGINT to its process group (terminal Ctrl-C)."""
    hil_process = _cli("hil", str(SCENARIO), "--duration", "60", "--no-plots", "--out", str(out))
    try:
        plant_pid = int(_wait_line(hil_process, "plant process").split()[2].rstrip(":"))
        while _rows(out) < 150:
            time.sleep(0.02)
        sent = time.monotonic()
        if how == "SIGTERM":
            os.kill(hil_process.pid, signal.SIGTERM)
        elif how == "SIGKILL":
            os.kill(hil_process.pid, signal.SIGKILL)
        else:
            os.killpg(hil_process.pid, signal.SIGINT)
        _, err = hil_process.communicate(timeout=60)
        while _alive(plant_pid) and time.monotonic() - sent < 10:
            time.sleep(0.01)
        plant_gone = time.monotonic() - sent
    finally:
        if hil_process.poll() is None:
            os.killpg(hil_process.pid, signal.SIGKILL)
    label = {"SIGTERM": "hil SIGTERM", "SIGKILL": "hil SIGKILL", "SIGINT": "process-group Ctrl-C"}[how]
    plant = "plant gone" if not _alive(plant_pid) else "PLANT ORPHANED"
    if how == "SIGKILL":
        print(f"{label:26s} {f'exit {hil_process.returncode}':25s} {'-':>6s}    {'no safe stop (killed)':22s} "
              f"{'-':>5s}  ({plant} {1e3 * plant_gone:.0f} ms after the signal)")
        return
    summary, _, lost = _run_end(out)
    final = f"{summary['stop_reason']}, {len(summary['servos_stopped'])}/10 off"
    print(f"{label:26s} {f'exit {hil_process.returncode}':25s} {'-':>6s}    {final:22s} {lost:5d}"
          f"  ({plant} {1e3 * plant_gone:.0f} ms after the signal; "
          f"{'no traceback' if 'Traceback' not in err else 'TRACEBACK'})")


def matrix(base: Scenario, tmp: Path) -> None:
    print(f"{'fault':26s} {'detected as':25s} {'after':>9s}  {'final state':22s} {'rows lost':>5s}")
    for kind in FAULT_KINDS:
        fields = {"kind": kind, "at": 1.5, "duration": 0.3, **EXTRA.get(kind, {})}
        if FAULT_KINDS[kind].open_ended:
            fields["duration"] = None  # until REBOOT / a reset / for good
        matrix_row(kind, dataclasses.replace(base, faults=(FaultSpec(**fields),)), tmp / kind)
    matrix_row("bus_drop 2 s (> bound)", dataclasses.replace(
        base, faults=(FaultSpec("bus_drop", at=1.0, duration=2.0),)), tmp / "long")
    matrix_row("bus_drop random p=0.05", dataclasses.replace(
        base, faults=(FaultSpec("bus_drop", at=0.5, duration=3.0, probability=0.05, seed=1),)), tmp / "random")
    matrix_row("no fault", base, tmp / "none")
    print("process faults (real time, across processes):")
    for protocol in (2, 1):
        killed_controller_row(tmp / f"sigkill{protocol}", protocol)
    killed_plant_row(tmp / "plant_killed")
    for how in ("SIGTERM", "SIGKILL", "SIGINT"):
        signalled_hil_row(tmp / f"hil_{how}", how)


def random_faults(rng: random.Random, duration: float) -> tuple[FaultSpec, ...]:
    """One to three faults of random kind, start, length and intermittency."""
    faults = []
    for _ in range(rng.randint(1, 3)):
        kind = rng.choice([k for k in FAULT_KINDS if k not in CAN_KINDS])  # the soak's chain is Dynamixel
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
        unconfirmed = " (servos unconfirmed)" if summary.get("servos_not_stopped") else ""
        key = reason + unconfirmed if defined else f"UNDEFINED:{reason}"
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
