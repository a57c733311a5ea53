"""``hil``: real-time hardware-in-the-loop in two processes -- the emulated robot in a plant process
of its own (:mod:`snake_hil.plant_process`: PyBullet, the wiring's devices on a pty or a loopback
CAN group, NatNet on loopback) and the controller in this one, the ``realtime`` mode against it,
exactly as against the robot.

The plant reads the scenario as the run has it (written to a scratch folder, so a scenario built
in code runs too) and the wiring's own file. It stops first after the run, so its ground truth
is complete; that record is put on the run's time axis in the run folder (``plant.csv``).
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from pathlib import Path

from snake_hil.loop import RunResult, RunSteps, signals_deferred
from snake_hil.robot.io import check_wiring
from snake_hil.run_modes import RunOptions
from snake_hil.run_modes.realtime import steps_with
from snake_hil.run_setup import RunSetup
from snake_hil.runs import GROUND_TRUTH_NAME, update_summary
from snake_hil.scenario import Scenario, scenario_to_toml

log = logging.getLogger(__name__)


def steps(scenario: Scenario, setup: RunSetup, options: RunOptions) -> RunSteps:
    """The ``hil`` run mode (see :mod:`snake_hil.run_modes`); PlantStartError if the plant does not start."""
    from snake_hil.plant_process import PlantProcess

    check_wiring(scenario, options.wiring)  # before the plant process starts
    source = Path(options.wiring.source) if options.wiring.source else None
    bus = source if source is not None and source.is_file() else None
    # the plant ignores SIGINT and stops when this process closes its stdin (or dies): Ctrl-C to the
    # whole process group reaches the controller, whose safe stop still has a robot to talk to
    scratch = Path(tempfile.mkdtemp(prefix="snake_hil_plant_"))
    scenario_file = scratch / "scenario.toml"
    scenario_file.write_text(scenario_to_toml(scenario), encoding="utf-8")
    plant = PlantProcess(scenario_file, bus, ground_truth=scratch / GROUND_TRUTH_NAME)

    def stop_plant() -> None:
        with signals_deferred():
            plant.stop()

    def clean_up() -> None:
        stop_plant()
        shutil.rmtree(scratch, ignore_errors=True)

    def hand_over(result: RunResult) -> None:
        stop_plant()  # the plant stops first, so its record is complete
        scheduling = {**result.summary.get("scheduling", {}),
                      "plant": plant.scheduling.as_dict() if plant.scheduling is not None else None}
        result.summary["scheduling"] = scheduling
        update_summary(result.run_dir, {"scheduling": scheduling})
        plant.hand_over_ground_truth(result, scenario)

    try:
        port, mocap = plant.start()
        log.info("plant process %s: %s", plant.pid, plant.ready_line)
        if options.announce is not None:
            options.announce(f"plant process {plant.pid}: {plant.ready_line}")
        served = RunOptions(options.out, options.wiring, port, mocap, None, options.progress,
                            options.mocap_frame_port, options.can_trace, options.record,
                            on_start=plant.run_started, faults=plant.fault_port())
        run = steps_with(scenario, setup, served, "realtime")
    except BaseException:
        clean_up()
        raise
    return run.then(hand_over).on_close(clean_up)
