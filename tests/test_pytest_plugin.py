"""The pytest plugin's reading of the lab's environment: a bad wiring file or mocap address is
named before any test, a mocap host that does not answer is named by the test that needs it."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

import pytest

from tests.paths import ROOT

pytestmark = pytest.mark.slow  # a pytest of its own per case


def _pytest(env: dict[str, str], *args: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith("SNAKE_HIL_") and k != "PYTEST_ADDOPTS"}
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p", "no:cacheprovider",
                           *args], cwd=ROOT, env={**clean, **env}, capture_output=True, text=True, timeout=300)


def test_a_wiring_file_that_does_not_load_stops_pytest_naming_it() -> None:
    """Issue 31 item 9: SNAKE_HIL_BUS=/nonexistent.toml was silently ignored."""
    done = _pytest({"SNAKE_HIL_BUS": "/nonexistent.toml"}, "tests/robot_check")
    assert done.returncode == 4  # a usage error: no test ran
    assert "SNAKE_HIL_BUS: /nonexistent.toml: cannot read wiring file" in done.stdout + done.stderr


def test_a_mocap_host_that_does_not_answer_is_named() -> None:
    """Issue 31 item 9: SNAKE_HIL_MOCAP=192.0.2.1:1510 gave a bare TimeoutError. Here a loopback
    port that nobody serves (never traffic off this machine)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    done = _pytest({"SNAKE_HIL_MOCAP": f"127.0.0.1:{port}"}, "tests/robot_check/test_mocap.py")
    assert done.returncode == 1
    assert f"SNAKE_HIL_MOCAP=127.0.0.1:{port}: no NatNet server answered a NAT_CONNECT" in done.stdout
    assert "TimeoutError" not in done.stdout
    bad = _pytest({"SNAKE_HIL_MOCAP": "127.0.0.1:99999"}, "tests/robot_check/test_mocap.py")
    assert bad.returncode == 4
    assert "SNAKE_HIL_MOCAP=127.0.0.1:99999: must be host[:port]" in bad.stdout + bad.stderr
