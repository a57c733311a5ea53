"""A lab's own servo models outside the package: a wiring file's ``models`` folder and the
``SNAKE_HIL_MODELS`` folders load like the package's files, and one model number has one file."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from snake_hil.wire.dynamixel import ModelFileError
from snake_hil.wire.dynamixel.control_table import MODEL_FILES, MODELS, add_model_folder
from snake_hil.wire.wiring import WiringError, load_wiring
from tests.models import models_kept
from tests.paths import ROOT

PACKAGE_MODELS = ROOT / "snake_hil" / "wire" / "dynamixel" / "models"


def lab_model(folder: Path, number: int, name: str) -> Path:
    """The XL330-M077's file renumbered and renamed: a model the package does not have."""
    text = (PACKAGE_MODELS / "xl330-m077.toml").read_text(encoding="utf-8")
    text = text.replace("number = 1190", f"number = {number}").replace('name = "XL330-M077"', f'name = "{name}"')
    text = text.replace("initial = 1190,", f"initial = {number},")
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name.lower()}.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture
def forget_added_models() -> Iterator[None]:
    """MODELS is the process's registry: a test's own models are taken out again afterwards."""
    with models_kept():
        yield


@pytest.mark.usefixtures("forget_added_models")
def test_a_wiring_files_models_folder_is_loaded_with_it(tmp_path: Path) -> None:
    lab_model(tmp_path / "models", 4401, "LAB-A")
    wiring = tmp_path / "robot.toml"
    wiring.write_text('spec = 1\nmodels = "models"\nbaud = 1000000\nprotocol = 2\n'
                      '[[servo]]\nid = 1\nmodel = 4401\njoint = "yaw1"\n', encoding="utf-8")
    assert 4401 not in MODELS
    loaded = load_wiring(wiring)
    assert loaded.servos[0].model == 4401
    assert MODELS[4401].name == "LAB-A"
    assert MODEL_FILES[4401] == str((tmp_path / "models" / "lab-a.toml").resolve())
    assert load_wiring(wiring).servos == loaded.servos  # loading again adds nothing and refuses nothing


@pytest.mark.usefixtures("forget_added_models")
def test_one_model_number_has_one_file(tmp_path: Path) -> None:
    lab_model(tmp_path / "a", 4402, "LAB-B")
    lab_model(tmp_path / "b", 4402, "LAB-C")
    add_model_folder(tmp_path / "a")
    with pytest.raises(ModelFileError, match=r"lab-c.toml: model number 4402 is already defined by .*lab-b.toml"):
        add_model_folder(tmp_path / "b")
    lab_model(tmp_path / "c", 311, "MX-COPY")
    with pytest.raises(ModelFileError, match="model number 311 is already defined by snake_hil/wire/dynamixel/models/"):
        add_model_folder(tmp_path / "c")


@pytest.mark.usefixtures("forget_added_models")
def test_a_missing_or_broken_folder_is_one_line_naming_it(tmp_path: Path) -> None:
    wiring = tmp_path / "robot.toml"
    wiring.write_text('spec = 1\nmodels = "nowhere"\nbaud = 1000000\nprotocol = 2\n'
                      '[[servo]]\nid = 1\nmodel = 311\njoint = "yaw1"\n', encoding="utf-8")
    with pytest.raises(WiringError, match=r"models = 'nowhere': .*nowhere: not a folder of servo-model files"):
        load_wiring(wiring)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "x.toml").write_text("[model\n", encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"x\.toml: cannot be read as a model file"):
        add_model_folder(tmp_path / "broken")


def test_the_environment_names_more_folders_and_check_lists_them(tmp_path: Path) -> None:
    lab_model(tmp_path / "one", 4403, "LAB-D")
    lab_model(tmp_path / "two", 4404, "LAB-E")
    env = {**os.environ, "SNAKE_HIL_MODELS": f"{tmp_path / 'one'}{os.pathsep}{tmp_path / 'two'}"}
    done = subprocess.run([sys.executable, "-m", "snake_hil.cli", "check", "--models"], env=env,
                          capture_output=True, text=True, check=True)
    assert "4403   LAB-D" in done.stdout
    assert str(tmp_path / "two" / "lab-e.toml") in done.stdout
    env["SNAKE_HIL_MODELS"] = str(tmp_path / "missing")
    done = subprocess.run([sys.executable, "-m", "snake_hil.cli", "check", "--models"], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 2
    assert "missing: not a folder of servo-model files" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.usefixtures("forget_added_models")
def test_an_emulated_chain_of_a_lab_model_answers_a_scan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from snake_hil.cli import main

    lab_model(tmp_path / "models", 4405, "LAB-F")
    wiring = tmp_path / "robot.toml"
    wiring.write_text('spec = 1\nmodels = "models"\nbaud = 1000000\nprotocol = 2\n'
                      '[[servo]]\nid = 7\nmodel = 4405\njoint = "yaw1"\n', encoding="utf-8")
    assert main(["scan", "--port", f"emulated:{wiring}"]) == 0
    assert "   7   4405  LAB-F" in capsys.readouterr().out


def test_a_broken_environment_folder_breaks_no_import_and_stops_what_uses_models(tmp_path: Path) -> None:
    env = {**os.environ, "SNAKE_HIL_MODELS": str(tmp_path / "missing")}
    done = subprocess.run([sys.executable, "-c", "import snake_hil.pytest_plugin, snake_hil.cli.common"], env=env,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("spec = 1\n[robot]\nn = 99\n", encoding="utf-8")
    for command in (["check", str(bad)], ["check", "--models"],
                    ["run", str(ROOT / "scenarios" / "paper_n6_case2.toml"), "--mode", "kinematic",
                     "--bus", str(ROOT / "bus" / "sim6.toml"), "--out", str(tmp_path / "runs")]):
        done = subprocess.run([sys.executable, "-m", "snake_hil.cli", *command], env=env, capture_output=True,
                              text=True)
        assert done.returncode == 2, (command, done.stderr)
        assert "Traceback" not in done.stderr, command
        assert done.stderr.strip().splitlines()[-1].startswith("snake-hil: error: "), command
    assert not (tmp_path / "runs").exists()  # refused before the run folder


@pytest.mark.usefixtures("forget_added_models")
def test_a_folder_loads_whole_or_not_at_all(tmp_path: Path) -> None:
    lab_model(tmp_path / "mixed", 4406, "LAB-G")
    (tmp_path / "mixed" / "zz_broken.toml").write_text("[model]\nnumber = 4407\n", encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"zz_broken\.toml"):
        add_model_folder(tmp_path / "mixed")
    assert 4406 not in MODELS  # the good file before the bad one was not kept
    wiring = tmp_path / "robot.toml"
    wiring.write_text('spec = 1\nmodels = " "\nbaud = 1000000\nprotocol = 2\n'
                      '[[servo]]\nid = 1\nmodel = 311\njoint = "yaw1"\n', encoding="utf-8")
    with pytest.raises(WiringError, match="must name a folder"):
        load_wiring(wiring)
