"""``scan --write-wiring``, the dry run's mocap check, ``--mode robot`` without a Motive host,
``layout`` and ``check``'s listings: the commands a lab uses to reach its robot."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from snake_hil.cli import main
from snake_hil.recording.layout import foxglove_layout, layout_json
from snake_hil.wire.wiring import WiringError, load_wiring
from tests.paths import ROOT, SCENARIOS

SCENARIO = str(SCENARIOS / "paper_n6_case2.toml")


def test_scan_writes_a_wiring_file_that_is_refused_until_its_joints_are_filled(
        dxl_bus, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    written = tmp_path / "robot.toml"
    assert main(["scan", "--port", dxl_bus.port, "--write-wiring", str(written)]) == 0
    assert f"wrote {written}" in capsys.readouterr().out
    text = written.read_text(encoding="utf-8")
    with pytest.raises(WiringError, match=r"\[\[servo\]\] #1 joint = '': must be yaw<i> or pitch<i>"):
        load_wiring(written)
    joints = [f"yaw{i}" for i in range(1, 6)] + [f"pitch{i}" for i in range(2, 7)]
    for joint in joints:
        text = text.replace('joint = ""', f'joint = "{joint}"', 1)
    written.write_text(text, encoding="utf-8")
    scanned, convention = load_wiring(written), load_wiring(ROOT / "bus" / "sim6.toml")
    assert scanned.port == dxl_bus.port
    assert (scanned.baud, scanned.protocol) == (convention.baud, convention.protocol)
    assert [(s.id, s.model, s.joint) for s in scanned.servos] == [(s.id, s.model, s.joint) for s in convention.servos]


def test_scan_refuses_to_overwrite_before_it_touches_the_bus(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                             ) -> None:
    kept = tmp_path / "robot.toml"
    kept.write_text("mine\n", encoding="utf-8")
    assert main(["scan", "--port", str(tmp_path / "no_such_port"), "--write-wiring", str(kept)]) == 2
    assert "the file exists" in capsys.readouterr().err
    assert kept.read_text(encoding="utf-8") == "mine\n"


def test_the_dry_run_checks_the_mocap_stream_when_it_is_named(
        dxl_bus, natnet_server, capsys: pytest.CaptureFixture[str]) -> None:
    mocap = f"127.0.0.1:{natnet_server.command_port}"
    assert main(["run", SCENARIO, "--port", dxl_bus.port, "--mocap", mocap, "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "10 servos answer" in out
    assert f"mocap {mocap}: rigid body 1 tracked at x = " in out
    assert main(["run", SCENARIO, "--port", dxl_bus.port, "--dry-run"]) == 0
    assert "mocap: not checked (give --mocap HOST[:PORT]" in capsys.readouterr().out


def test_the_dry_run_refuses_a_silent_mocap_host_in_one_line(dxl_bus, capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as silent:  # bound, never answers
        silent.bind(("127.0.0.1", 0))
        code = main(["run", SCENARIO, "--port", dxl_bus.port, "--mocap", f"127.0.0.1:{silent.getsockname()[1]}",
                     "--dry-run"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("snake-hil: error: ")
    assert len(err.strip().splitlines()) == 1


def test_a_robot_run_needs_its_motive_host(dxl_bus, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", SCENARIO, "--port", dxl_bus.port, "--mode", "robot"]) == 2
    assert "--mode robot needs --mocap HOST[:PORT]" in capsys.readouterr().err


def test_the_committed_layout_is_the_generated_one_and_any_n_has_its_links(tmp_path: Path) -> None:
    assert (ROOT / "foxglove" / "snake_hil_run.json").read_text(encoding="utf-8") == layout_json(6)
    layout = foxglove_layout(16)["configById"]
    assert [p["label"] for p in layout["Plot!f"]["paths"]][-1] == "f_16"
    assert [p["value"] for p in layout["Plot!load"]["paths"]] == [f"/tracking.plant.load[{k}]" for k in range(15)]
    assert layout["Plot!slip"]["paths"][-1]["label"] == "link 16"
    out = tmp_path / "layout.json"
    assert main(["layout", "8", "--out", str(out)]) == 0
    assert json.loads(out.read_text(encoding="utf-8")) == foxglove_layout(8)


def test_check_lists_one_reference_at_a_time(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "--keys", SCENARIO]) == 2
    assert "check takes scenario files, or one of" in capsys.readouterr().err
    assert main(["check"]) == 2
    capsys.readouterr()
    assert main(["check", "--fault-kinds"]) == 0
    assert "bus_blackout" in capsys.readouterr().out


def test_check_prints_the_wire_budget_of_a_chain_at_the_scenarios_rate(capsys: pytest.CaptureFixture[str]) -> None:
    from snake_hil.wire.dynamixel.budget import tick_budget

    assert main(["check", "--wire-budget", str(ROOT / "bus" / "sim16.toml")]) == 0
    out = capsys.readouterr().out
    assert "30 servos, Protocol 2.0 at 4,000,000 bps" in out
    expected = tick_budget(list(range(1, 31)), 2, 4_000_000, 50.0)
    assert f"{expected.total_s * 1e3:.2f}  = {100 * expected.share:.0f} % of the period" in out
    assert main(["check", SCENARIO, "--wire-budget", str(ROOT / "bus" / "sim6.toml")]) == 0
    assert "period 20 ms" in capsys.readouterr().out  # the scenario's 50 Hz
    assert main(["check", "--wire-budget", str(ROOT / "bus" / "sim6.toml"), "--rate", "100"]) == 0
    assert "period 10 ms" in capsys.readouterr().out
    assert main(["check", "--wire-budget", str(ROOT / "bus" / "sim6_canopen.toml")]) == 2
    assert "is for a Dynamixel chain" in capsys.readouterr().err
    assert main(["check", "--wire-budget", str(ROOT / "bus" / "sim6.toml"), "--keys"]) == 2
    assert main(["check", "--wire-budget", str(ROOT / "bus" / "sim6.toml"), "--rate", "0"]) == 2
