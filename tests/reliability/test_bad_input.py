"""Probe items 11, 13, 14, 16 at the command line: one line, never a traceback, never a hang."""

from __future__ import annotations

import os
import resource
import tempfile
from pathlib import Path

import pytest

from snake_hil.cli import main
from tests.conftest import SYSTEM_TEMP
from tests.paths import SCENARIOS
from tests.reliability.conftest import HANG_GUARD_S, cli, finish

PAPER = (SCENARIOS / "paper_n6_case2.toml").read_text()


def one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("snake-hil: error: "), err
    assert "\n" not in err, err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(("change", "expected"), [
    (("\nn = 6\n", "\nn = 40\n"), "[robot] n = 40: must be 4..16"),
    (('[reference]', '[reference]\ntable_dt = 1e-6'), "reference table would have"),
    (("duration = 100.0", "duration = 1e300"), "control ticks"),
    (('name = "paper_n6_case2"', f'name = "{"x" * 300}"'), "name ="),
])
def test_oversized_scenarios_are_refused_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                 change: tuple[str, str], expected: str) -> None:
    scenario = tmp_path / "big.toml"
    assert change[0] in PAPER
    scenario.write_text(PAPER.replace(*change, 1))
    peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # [KiB]
    assert main(["check", str(scenario)]) == 2  # today n = 40 grew to 24 GB and was killed
    # refused before anything was built: the process's peak memory grew by less than 200 MB
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak_before < 200_000
    assert expected in one_error_line(capsys)


@pytest.mark.parametrize("duration", ["inf", "1e300", "nan", "-1"])
def test_a_bad_duration_override_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                             duration: str) -> None:
    assert main(["run", str(SCENARIOS / "paper_n6_case2.toml"), "--duration", duration, "--no-plots",
                 "--out", str(tmp_path)]) == 2  # today: OverflowError for inf
    assert "duration" in one_error_line(capsys)
    assert not list(tmp_path.iterdir())


def test_a_non_utf8_scenario_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "latin1.toml"
    scenario.write_bytes(PAPER.replace("paper_n6_case2", "caf\xe9").encode("latin-1"))
    assert main(["check", str(scenario)]) == 2
    assert "UTF-8" in one_error_line(capsys)


@pytest.mark.parametrize("where", ["a_file", "under_a_file"])
def test_an_unusable_out_folder_is_one_line_in_every_mode(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          where: str) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("keep me\n")
    out = blocker if where == "a_file" else blocker / "runs"
    assert main(["run", str(SCENARIOS / "paper_n6_case2.toml"), "--duration", "1", "--no-plots",
                 "--out", str(out)]) == 2
    assert "cannot create the run folder" in one_error_line(capsys)
    assert blocker.read_text() == "keep me\n"


@pytest.mark.slow
def test_a_gui_plant_without_a_display_is_refused_and_leaves_nothing(tmp_path: Path) -> None:
    scenario = tmp_path / "gui.toml"
    scenario.write_text(PAPER + "\n[plant]\ngui = true\n")
    env = {key: value for key, value in os.environ.items() if key != "DISPLAY"}
    own = Path(tempfile.gettempdir())
    assert own != Path(SYSTEM_TEMP)
    assert env["TMPDIR"] == str(own)
    before = set(own.glob("snake_hil_*"))
    # another snake_hil process on the machine, mid-test: not this test's business (it failed the test once)
    stray = Path(tempfile.mkdtemp(prefix="snake_hil_", dir=SYSTEM_TEMP))
    try:
        for command in (["run", str(scenario), "--mode", "direct", "--duration", "1"], ["hil", str(scenario)]):
            code, _, err = finish(cli(*command, "--out", str(tmp_path / "runs"), env=env), timeout=HANG_GUARD_S)
            assert code == 2, err  # today: PyBullet exit(1) from C, no message
            assert "[plant] gui = true: no display: DISPLAY is not set" in err
            assert "Traceback" not in err
    finally:
        stray.rmdir()
    assert set(own.glob("snake_hil_*")) == before  # no temp dir left behind
    assert not (tmp_path / "runs").exists()


def test_urdf_and_modes_use_the_scenario_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["urdf", "2", "--out", str(tmp_path / "snake2.urdf")]) == 2  # today: a robot no scenario can use
    assert "4..16 links" in one_error_line(capsys)
    assert not (tmp_path / "snake2.urdf").exists()
    assert main(["modes", "40"]) == 2
    assert "4..16 links" in one_error_line(capsys)


def test_bus_serve_never_replaces_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    precious = tmp_path / "precious.txt"
    precious.write_text("irreplaceable\n")
    folder = tmp_path / "folder"
    folder.mkdir()
    for target in (precious, folder):
        assert main(["bus", "serve", "--bus", str(SCENARIOS.parent / "bus" / "sim6.toml"), "--link", str(target)]) == 2
        assert "refusing to replace it" in one_error_line(capsys)
    assert precious.read_text() == "irreplaceable\n"
    assert folder.is_dir()
