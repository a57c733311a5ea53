"""One run's random choices, drawn from its ``[run] seed`` -- pure, so the same seed draws the same run.

:func:`draw` turns a scenario into a :class:`RunDraw`: the physics parameters of this run (friction,
tyre stiffness, link masses), where the robot is put down, and the seeds of every random stream
the run uses (motion-capture noise, encoder noise, each declared fault). Each stream is an
independent child of one :class:`numpy.random.SeedSequence` of the seed, so adding a fault or a
noise source does not change the other streams. With ``[randomize] enabled = false`` the physics
and the start pose are the nominal ones; the streams are still seeded.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from snake_hil.scenario import Scenario
from snake_hil.scenario.sections import ADDITIVE_SPREADS, FIDELITY_KEYS, PhysicsConfig, RandomizeConfig

#: the order of the seed's children: fixed, so a draw never depends on what else a run uses
_STREAMS = ("physics", "start", "mocap", "servos", "faults")


@dataclass(frozen=True)
class RunDraw:
    """What one run of a scenario is, beyond the scenario: drawn from its seed."""

    seed: int
    #: the scenario's [plant] with this run's friction and tyre stiffness
    physics: PhysicsConfig
    #: every link's mass as a factor of the nominal (n,)
    link_mass_scale: tuple[float, ...]
    #: where the robot is put down, added to the start posture: (dx, dy, dtheta, dphi_1..)
    start_offset: tuple[float, ...]
    #: seeds and sigmas of the noise streams
    mocap_seed: int
    mocap_position_noise: float
    mocap_yaw_noise: float
    servo_seed: int
    servo_position_noise: float
    #: one seed per declared fault (its random packets or frames)
    fault_seeds: tuple[int, ...]

    def fault_seed(self, index: int) -> int:
        """The seed of the fault at ``index`` (0-based) of the run's faults, declared or injected while
        running: the same child of the seed's fault stream a declared fault at that place draws."""
        if index < len(self.fault_seeds):
            return self.fault_seeds[index]
        stream = np.random.SeedSequence(self.seed).spawn(len(_STREAMS))[_STREAMS.index("faults")]
        child = np.random.SeedSequence(stream.entropy, spawn_key=(*stream.spawn_key, index),
                                       pool_size=stream.pool_size)
        return _seed_of(child)

    def as_dict(self) -> dict[str, Any]:
        """For the run folder: what was drawn."""
        return {
            "seed": self.seed,
            "wheel_friction": self.physics.wheel_friction,
            "floor_friction": self.physics.floor_friction,
            "tyre_stiffness": self.physics.wheel_contact_stiffness,
            "link_mass_scale": list(self.link_mass_scale),
            **{name: getattr(self.physics, name) for name in FIDELITY_KEYS},
            "start_offset": list(self.start_offset),
            "mocap_position_noise": self.mocap_position_noise,
            "mocap_yaw_noise": self.mocap_yaw_noise,
            "servo_position_noise": self.servo_position_noise,
        }


def _seed_of(sequence: np.random.SeedSequence) -> int:
    return int(sequence.generate_state(1, np.uint64)[0] >> np.uint64(1))  # fits a signed 64-bit int


def _spread_fidelity(plant: PhysicsConfig, config: RandomizeConfig, rng: np.random.Generator) -> dict[str, Any]:
    """This run's fidelity parameters: each [plant] value times (or plus) its [randomize] spread,
    drawn in the order of FIDELITY_KEYS, after everything drawn before them."""
    out: dict[str, Any] = {}
    for name in FIDELITY_KEYS:
        low, high = getattr(config, name)
        spread = float(rng.uniform(low, high))
        value = getattr(plant, name)
        out[name] = value + spread if name in ADDITIVE_SPREADS else value * spread
    return out


def draw(scenario: Scenario) -> RunDraw:
    """This scenario's run for its ``[run] seed``."""
    config = scenario.randomize
    n = scenario.robot.n
    streams = dict(zip(_STREAMS, np.random.SeedSequence(scenario.run.seed).spawn(len(_STREAMS)), strict=True))
    physics_rng = np.random.default_rng(streams["physics"])
    start_rng = np.random.default_rng(streams["start"])
    if config.enabled:
        physics = dataclasses.replace(
            scenario.plant,
            wheel_friction=float(physics_rng.uniform(*config.wheel_friction)),
            floor_friction=float(physics_rng.uniform(*config.floor_friction)),
            wheel_contact_stiffness=float(physics_rng.uniform(*config.tyre_stiffness)),
        )
        masses = tuple(float(v) * scenario.plant.mass_scale for v in physics_rng.uniform(*config.link_mass, size=n))
        physics = dataclasses.replace(physics, **_spread_fidelity(scenario.plant, config, physics_rng))
        sigmas = [config.start_position] * 2 + [config.start_heading] + [config.start_joints] * (n - 1)
        offset = tuple(float(v) for v in start_rng.normal(0.0, 1.0, n + 2) * np.array(sigmas))
    else:
        physics, masses, offset = scenario.plant, (scenario.plant.mass_scale,) * n, (0.0,) * (n + 2)
    faults = streams["faults"].spawn(len(scenario.faults)) if scenario.faults else []
    return RunDraw(
        seed=scenario.run.seed,
        physics=physics,
        link_mass_scale=masses,
        start_offset=offset,
        mocap_seed=_seed_of(streams["mocap"]),
        mocap_position_noise=config.mocap_position_noise,
        mocap_yaw_noise=config.mocap_yaw_noise,
        servo_seed=_seed_of(streams["servos"]),
        servo_position_noise=config.servo_position_noise,
        fault_seeds=tuple(_seed_of(f) for f in faults),
    )
