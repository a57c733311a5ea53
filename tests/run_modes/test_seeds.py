"""Same seed, same scenario: the same lockstep run, bit for bit; another seed, another run."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from snake_hil.run_modes.lockstep import run_lockstep
from snake_hil.scenario import load_scenario
from snake_hil.sim.world import plant_for
from snake_hil.wire.wiring import default_wiring
from tests.paths import SCENARIOS

BASE = load_scenario(SCENARIOS / "paper_n6_case2.toml").with_duration(2.5)


def run(seed: int, out: Path) -> Path:
    scenario = dataclasses.replace(BASE, run=dataclasses.replace(BASE.run, seed=seed))
    return Path(run_lockstep(scenario, out, default_wiring(6)).run_dir)


@pytest.mark.slow
def test_a_seed_repeats_its_lockstep_run_bit_for_bit(tmp_path: Path) -> None:
    first, again, other = run(11, tmp_path / "a"), run(11, tmp_path / "b"), run(12, tmp_path / "c")
    for name in ("log.csv", "plant.csv"):  # plant.csv holds the plant's state hash at every tick
        assert (first / name).read_bytes() == (again / name).read_bytes(), name
        assert (first / name).read_bytes() != (other / name).read_bytes(), name
    hashes = [line.split(",")[3] for line in (first / "plant.csv").read_text().splitlines()[1:]]
    assert len(hashes) == 125  # a row per tick
    assert len(set(hashes)) == 125  # the state moves: every tick its own hash


def test_the_plant_uses_what_was_drawn() -> None:
    import pybullet as pb

    from snake_hil.scenario.draw import draw

    scenario = dataclasses.replace(BASE, run=dataclasses.replace(BASE.run, seed=5))
    drawn = draw(scenario)
    with plant_for(scenario, drawn) as plant:
        plant.reset(np.zeros(8))
        floor = pb.getDynamicsInfo(plant.floor, -1, physicsClientId=plant.client)
        assert floor[1] == drawn.physics.floor_friction  # lateral friction
        nominal = plant_for(dataclasses.replace(scenario, randomize=dataclasses.replace(scenario.randomize,
                                                                                        enabled=False)))
        with nominal:
            nominal.reset(np.zeros(8))
            ratio = plant._masses / nominal._masses
        by_link = {name: ratio[k] for k, name in enumerate(["link1"] + [
            pb.getJointInfo(plant.body, j, physicsClientId=plant.client)[12].decode()
            for j in range(pb.getNumJoints(plant.body, physicsClientId=plant.client))])}
        for link in range(1, 7):
            assert by_link["link1" if link == 1 else f"link{link}"] == pytest.approx(drawn.link_mass_scale[link - 1],
                                                                                     rel=1e-12)
