"""The pytest plugin's ``hil_session``: sessions closed after the test, and failed measurements
failing the test by name, value and limits (in a pytest of its own)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.paths import ROOT, SCENARIOS

pytestmark = pytest.mark.slow  # a pytest of its own

TESTS = f'''
import pytest

SCENARIO = {str(SCENARIOS / "paper_n6_case2.toml")!r}


def test_within_limits(hil_session):
    s = hil_session(SCENARIO, duration=1.0, record=False)
    s.measure("max_f", s.run_for(0.4).max_f, upper=0.05, unit="m")


def test_beyond_limits(hil_session):
    s = hil_session(SCENARIO, duration=1.0, record=False)
    s.measure("max_f", s.run_for(0.4).max_f, upper=1e-6, unit="m")
    s.expect("safe_stop", within=0.1)


def test_left_open(hil_session):
    s = hil_session(SCENARIO, duration=1.0, record=False)
    s.run_for(0.2)
    pytest.session_dir = s.run_dir  # for the check below
'''


def test_failed_measurements_fail_the_test_by_name_value_and_limits(tmp_path: Path) -> None:
    (tmp_path / "test_scripted.py").write_text(TESTS)
    clean = {k: v for k, v in os.environ.items() if not k.startswith("SNAKE_HIL_") and k != "PYTEST_ADDOPTS"}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p", "no:cacheprovider",
                           "--basetemp", str(tmp_path / "base"), "-rf", str(tmp_path / "test_scripted.py")],
                          cwd=ROOT, env=clean, capture_output=True, text=True, timeout=300)
    out = done.stdout
    assert done.returncode == 1, out[-3000:]
    assert "1 failed, 2 passed" in out
    assert "FAILED" in out
    assert "test_beyond_limits" in out
    assert "max_f = " in out
    assert "m, limits [-, 1e-06]: FAILED" in out
    assert "expect safe_stop within 0.1 s" in out
    assert "test_within_limits" not in out.split("short test summary")[-1]
    records = sorted((tmp_path / "base").rglob("record.json"))
    assert len(records) == 3  # every session closed after its test, the one left open too
    assert all('"stop_reason": "completed"' in r.read_text() for r in records)


def test_with_the_robots_port_set_a_session_test_is_a_hardware_test(tmp_path: Path) -> None:
    (tmp_path / "test_scripted.py").write_text("def test_on_the_robot(hil_session):\n    pass\n\n\n"
                                               "def test_elsewhere():\n    pass\n")
    clean = {k: v for k, v in os.environ.items() if not k.startswith("SNAKE_HIL_") and k != "PYTEST_ADDOPTS"}

    def hardware_tests(env: dict[str, str]) -> list[str]:
        done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "hardware",
                               "--collect-only", str(tmp_path / "test_scripted.py")],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        return [line.split("::")[-1] for line in done.stdout.splitlines() if "::" in line]

    assert hardware_tests(clean) == []
    assert hardware_tests({**clean, "SNAKE_HIL_PORT": "/dev/no_such_port"}) == ["test_on_the_robot"]
