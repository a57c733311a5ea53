"""A Dynamixel wiring's ``port`` is the robot's port: --port's default for --dry-run and --mode robot."""

from __future__ import annotations

from pathlib import Path

import pytest

from snake_hil.cli import main
from snake_hil.wire.wiring import WiringError, load_wiring
from tests.paths import ROOT, SCENARIOS


def test_the_wiring_port_is_the_dry_runs_port(dxl_bus, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (ROOT / "bus" / "sim6.toml").read_text(encoding="utf-8").replace('port = "sim"', f'port = "{dxl_bus.port}"')
    wiring = tmp_path / "robot.toml"
    wiring.write_text(text, encoding="utf-8")
    assert load_wiring(wiring).port == dxl_bus.port
    code = main(["run", str(SCENARIOS / "paper_n6_case2.toml"), "--bus", str(wiring), "--dry-run"])
    out = capsys.readouterr().out
    assert code == 0
    assert f"port {dxl_bus.port} (from {wiring})" in out
    assert "10 servos answer" in out


def test_the_port_key_is_optional(tmp_path: Path) -> None:
    text = (ROOT / "bus" / "sim6.toml").read_text(encoding="utf-8").replace('port = "sim"\n', "")
    wiring = tmp_path / "portless.toml"
    wiring.write_text(text, encoding="utf-8")
    assert load_wiring(wiring).port == ""
    wiring.write_text(text.replace("baud", "baud_rate", 1), encoding="utf-8")
    with pytest.raises(WiringError, match="unknown key 'baud_rate'"):
        load_wiring(wiring)
