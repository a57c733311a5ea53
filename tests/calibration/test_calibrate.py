"""``snake-hil calibrate`` on a recording of a test robot whose plant differs from the nominal one."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from snake_hil.api import run
from snake_hil.calibration import load_recording
from snake_hil.calibration.fitting import CalibrationError, parse_keys
from snake_hil.calibration.prediction import WindowPredictor, windows_of
from snake_hil.calibration.recording import RecordingError
from snake_hil.cli import main
from snake_hil.scenario import load_scenario
from tests.paths import SCENARIOS

#: the test robot's hidden plant: away from the defaults
HIDDEN = {"tyre_lateral_compliance": 6e-4, "latency_timer": 0.016, "rolling_resistance": 0.06}


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """7 s of the calibration scenario in lockstep on the test robot."""
    scenario = load_scenario(SCENARIOS / "calibration_n6.toml").replace(
        run={"duration": 7.0}, plant=HIDDEN, randomize={"enabled": False})
    return Path(run(scenario, mode="lockstep", out=tmp_path_factory.mktemp("robot"), record=False).run_dir)


def test_a_recording_holds_the_measurements_and_the_commands(recording: Path) -> None:
    data = load_recording(recording)
    assert data.n == 6
    assert len(data.t) == len(data.sent) == 350
    assert data.scenario.plant.tyre_lateral_compliance == 6e-4
    assert np.all(data.sent >= data.command_t)


def test_the_true_plant_predicts_the_recording_better_than_the_nominal(recording: Path) -> None:
    """The replay is faithful: the hidden values predict every window better than the defaults do."""
    data = load_recording(recording)
    predictor = WindowPredictor([data])
    windows = windows_of([data], 1.0, skip=1.0)[:4]
    nominal = load_scenario(SCENARIOS / "calibration_n6.toml").plant
    true_errors = [float(np.sqrt(np.mean(r**2))) for r in predictor.residuals(windows, HIDDEN)]
    nominal_errors = [float(np.sqrt(np.mean(r**2))) for r in predictor.residuals(
        windows, {k: getattr(nominal, k) for k in HIDDEN})]
    assert np.mean(true_errors) < 0.9 * np.mean(nominal_errors)


def test_a_run_without_commands_is_refused(tmp_path: Path) -> None:
    scenario = load_scenario(SCENARIOS / "paper_n6_case1.toml").replace(run={"duration": 0.5})
    folder = Path(run(scenario, mode="kinematic", out=tmp_path, record=False).run_dir)
    with pytest.raises(RecordingError, match=r"no commands\.csv"):
        load_recording(folder)
    with pytest.raises(RecordingError, match="not a run folder"):
        load_recording(tmp_path / "nothing")


def test_unknown_or_repeated_keys_are_refused_before_anything_runs() -> None:
    with pytest.raises(CalibrationError, match="wheel_size: not a key calibrate fits"):
        parse_keys("rolling_resistance,wheel_size")
    with pytest.raises(CalibrationError, match="named twice"):
        parse_keys("backlash,backlash")
    assert main(["calibrate", "nowhere", "--fit", "gravity", "--out", "x"]) == 2


@pytest.mark.slow
def test_calibrate_measures_the_latency_timer_and_refuses_the_jitter(
        recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The fit itself (CMA-ES on the local pool) runs in the docs page's example."""
    out = tmp_path / "calibrated"
    status = main(["calibrate", str(recording), "--fit", "latency_timer,mocap_jitter",
                   "--nominal", str(SCENARIOS / "calibration_n6.toml"), "--skip", "1", "--window", "0.5",
                   "--windows", "4", "--budget", "4", "--workers", "0", "--no-plots", "--out", str(out)])
    printed = capsys.readouterr().out
    assert status == 0, printed
    result = json.loads((out / "calibration.json").read_text())
    keys = {k["key"]: k for k in result["keys"]}
    assert keys["latency_timer"]["how"] == "measured"
    assert keys["latency_timer"]["value"] == pytest.approx(0.016, rel=0.15)
    assert keys["mocap_jitter"]["how"] == "refused"
    assert "does not determine it" in keys["mocap_jitter"]["reason"]
    # nothing fitted: the written plant is the nominal one, its error that of before
    assert result["error_after"] == result["error_before"]
    plant = (out / "plant.toml").read_text()
    assert "latency_timer = 0.0158" in plant
    assert "mocap_jitter" not in plant.split("# not determined")[0]
    assert "refused" in printed
    assert "prediction error" in printed
