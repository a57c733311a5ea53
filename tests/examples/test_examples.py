"""Every script in examples/ runs as a user runs it (its own process, from the repository), and
says what it should."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.paths import ROOT

pytestmark = pytest.mark.slow  # whole scripts in processes of their own

EXAMPLES = ROOT / "examples"


def script(name: str, *args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("SNAKE_HIL_") and k != "PYTEST_ADDOPTS"}
    return subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=ROOT, env=clean, capture_output=True,
                          text=True, timeout=timeout)


def verdicts(output: str) -> list[tuple[str, str]]:
    """(what, verdict) of each line a session printed: the numbers left out."""
    found = re.findall(r"^(max_f|expect \S+ \S+) .*: (passed|FAILED)$", output, flags=re.M)
    return [(what, verdict) for what, verdict in found]


def run_dir(output: str) -> Path:
    return Path(re.findall(r"run folder: (\S+)", output)[-1])


def test_the_watchdog_sequence_gives_the_same_verdicts_in_lockstep_and_real_time(tmp_path: Path) -> None:
    lockstep = [script("watchdog_sequence.py", "lockstep", str(tmp_path / name)) for name in ("a", "b")]
    realtime = script("watchdog_sequence.py", "realtime", str(tmp_path / "realtime"))
    for done in (*lockstep, realtime):
        assert done.returncode == 0, done.stdout + done.stderr[-3000:]
    assert len((EXAMPLES / "watchdog_sequence.py").read_text().splitlines()) <= 25
    expected = [("max_f", "passed"), ("expect fault_detected fault=bus_read", "passed"),
                ("expect fault_detected fault=watchdog_expired", "passed")]
    assert verdicts(lockstep[0].stdout) == verdicts(lockstep[1].stdout) == verdicts(realtime.stdout) == expected
    a, b = (run_dir(done.stdout) for done in lockstep)
    for name in ("log.csv", "record.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"lockstep {name} differs when repeated"
    assert '"mode": "realtime"' in (run_dir(realtime.stdout) / "record.json").read_text()


def test_the_live_steering_script_steers_the_head(tmp_path: Path) -> None:
    done = script("live_steering.py", "lockstep", str(tmp_path))
    assert done.returncode == 0, done.stdout + done.stderr[-3000:]
    assert "outcome: passed, 20 targets accepted" in done.stdout


def test_the_parameter_study_prints_an_interval_per_value(tmp_path: Path) -> None:
    done = script("parameter_study.py", str(tmp_path))
    assert done.returncode == 0, done.stderr[-3000:]
    rows = re.findall(r"^\s+(\d\.\d)\s+(\d+\.\d)\s+(\d+\.\d+)\s+\[(-?\d+\.\d+), (\d+\.\d+)\]$", done.stdout, flags=re.M)
    assert [row[0] for row in rows] == ["1.0", "2.0", "4.0"]
    for _, _, mean, low, high in rows:
        assert float(low) <= float(mean) <= float(high)
    switches = [float(row[1]) for row in rows]
    assert switches[0] > switches[1] > switches[2]  # a longer Delta T switches less


def test_the_pytest_examples_pass_against_the_emulated_robot(tmp_path: Path) -> None:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("SNAKE_HIL_") and k != "PYTEST_ADDOPTS"}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p", "no:cacheprovider",
                           "--basetemp", str(tmp_path / "base"), str(EXAMPLES)], cwd=ROOT, env=clean,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:]
    assert "2 passed" in done.stdout
