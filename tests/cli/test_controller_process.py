"""The controller's process, as on the robot PC: no emulator, simulator or PyBullet code in it."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.paths import ROOT, SCENARIOS
from tests.reliability.conftest import HANG_GUARD_S, cli, stop_all
from tests.reliability.test_process_faults import first_line

pytestmark = pytest.mark.slow

#: runs ``snake-hil ARGS`` in this interpreter, then says which modules it had loaded
PROBE = """
import json, sys
from snake_hil.cli import main
code = main(sys.argv[1:])
loaded = sorted(m for m in sys.modules if m.startswith(("snake_hil.emulator", "snake_hil.sim", "pybullet")))
print(json.dumps({"code": code, "loaded": loaded}))
"""


def against_a_plant(*command: str) -> subprocess.CompletedProcess[str]:
    """``python -c`` ``command`` with ``{port}`` and ``{mocap}`` of a plant another process serves."""
    plant = cli("plant", "--scenario", str(SCENARIOS / "paper_n6_case2.toml"), "--mocap-port", "0")
    try:
        line = first_line(plant, "plant ready")
        port = line.split("port ", 1)[1].split(" mocap ", 1)[0]
        mocap = line.split("mocap ", 1)[1].strip()
        given = [c.replace("{port}", port).replace("{mocap}", mocap) for c in command]
        return subprocess.run([sys.executable, "-c", *given], cwd=ROOT, capture_output=True, text=True,
                              timeout=HANG_GUARD_S)
    finally:
        stop_all(plant)


@pytest.mark.parametrize("how", [["--dry-run"], ["--duration", "1", "--no-plots"]], ids=["dry-run", "run"])
def test_a_robot_run_loads_no_emulator_or_simulator_code(tmp_path, how: list[str]) -> None:
    """``snake-hil run --mode robot`` against a chain and a mocap host another process serves:
    changing the port and the mocap address is all it takes to drive the real robot, and the
    controller's process holds nothing of the testbed (before: the CLI loaded the emulated chain)."""
    scenario = str(SCENARIOS / "paper_n6_case2.toml")
    done = against_a_plant(PROBE, "run", scenario, "--mode", "robot", "--port", "{port}", "--mocap", "{mocap}",
                           "--out", str(tmp_path / "runs"), *how)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report == {"code": 0, "loaded": []}


#: a script's session in robot mode, then which modules its process had loaded
SESSION_PROBE = """
import json, sys
import snake_hil
with snake_hil.session(sys.argv[1], mode="robot", port=sys.argv[2], mocap=sys.argv[3], duration=1.0,
                       out=sys.argv[4], record=False) as s:
    s.run_for(0.3)
    s.measure("ticks", s.ticks, lower=15, upper=15)
    try:
        s.inject("bus_drop", duration=0.1)
        refused = None
    except snake_hil.SessionError as err:
        refused = str(err)
loaded = sorted(m for m in sys.modules if m.startswith(("snake_hil.emulator", "snake_hil.sim", "pybullet")))
print(json.dumps({"outcome": s.outcome, "refused": refused, "loaded": loaded,
                  "stopped": s.result.servos_not_stopped}))
"""


def test_a_robot_session_loads_no_emulator_or_simulator_code(tmp_path) -> None:
    """A script stepping the robot: its process holds nothing of the testbed, and it cannot
    inject faults into a robot nothing emulates."""
    done = against_a_plant(SESSION_PROBE, str(SCENARIOS / "paper_n6_case2.toml"), "{port}", "{mocap}",
                           str(tmp_path / "runs"))
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["loaded"] == []
    assert report["outcome"] == "passed"
    assert report["stopped"] == []
    assert "no emulated wire" in report["refused"]
