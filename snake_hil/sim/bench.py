"""A servo test bench in PyBullet: each servo turns a free rotor of known inertia, with an optional
load torque, through the same :class:`~snake_hil.sim.servo.ServoBank` the robot's plant uses.

For checking a servo model on its own (a mode's response, a model's envelope, a compliance limit)
against numbers that can be worked out by hand, through the emulated chain and the real client
library. The rotor turns about a vertical axis (gravity does no work); no friction, no damping,
and the servo's own backlash only if its parameters ask for it: the load is the rotor's inertia plus
:attr:`ServoBench.load_torque`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from snake_hil.config import require_positive
from snake_hil.model.geometry import FloatArray
from snake_hil.sim.servo import Mx64Params, ServoBank, ServoHandle
from snake_hil.sim.world import _import_pybullet, connect_quietly

__all__ = ["ServoBench"]


class ServoBench:
    """One rotor per servo name, in a headless PyBullet world of its own; close() when done."""

    def __init__(self, names: list[str], inertia: float = 0.01, time_step: float = 1e-3,
                 params: Mx64Params | None = None) -> None:
        if not names:
            raise ValueError("a servo bench needs at least one servo name")
        self.inertia = inertia
        self.time_step = time_step
        require_positive(self, "inertia", "time_step")
        self.servos = ServoBank(list(names), params)
        #: load torque on each rotor [N m], about the joint axis (positive: along positive rotation)
        self.load_torque = np.zeros(len(names))
        self.time = 0.0
        pb: Any = _import_pybullet()
        self._pb = pb
        cid = connect_quietly(pb, pb.DIRECT)
        self._client: int | None = cid
        pb.setGravity(0.0, 0.0, -9.81, physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=time_step, physicsClientId=cid)
        # a thin disc whose inertia about its axis is ``inertia`` (I = m r^2 / 2, r = 0.1 m)
        radius = 0.1
        mass = 2.0 * inertia / radius**2
        shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=radius, height=0.01, physicsClientId=cid)
        self._bodies: list[int] = []
        for k in range(len(names)):
            body = pb.createMultiBody(
                baseMass=0.0, basePosition=[k * 0.5, 0.0, 0.0],
                linkMasses=[mass], linkCollisionShapeIndices=[shape], linkVisualShapeIndices=[-1],
                linkPositions=[[0.0, 0.0, 0.05]], linkOrientations=[[0.0, 0.0, 0.0, 1.0]],
                linkInertialFramePositions=[[0.0, 0.0, 0.0]], linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]],
                linkParentIndices=[0], linkJointTypes=[pb.JOINT_REVOLUTE], linkJointAxis=[[0.0, 0.0, 1.0]],
                physicsClientId=cid)
            pb.changeDynamics(body, 0, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                              localInertiaDiagonal=[inertia / 2, inertia / 2, inertia], physicsClientId=cid)
            for link in (-1, 0):
                pb.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=cid)
            pb.setJointMotorControl2(body, 0, pb.VELOCITY_CONTROL, force=0.0, physicsClientId=cid)
            self._bodies.append(body)

    def handle(self, name: str) -> ServoHandle:
        """The servo the emulated device drives (an EmulatedBus backend)."""
        return self.servos.handle(name)

    def step(self) -> None:
        """One physics step: servo commands -> rotor motors, the load torque, step, read back."""
        pb, cid = self._pb, self._client
        target, force = self.servos.motor_commands(self.time_step)
        for k, body in enumerate(self._bodies):
            pb.setJointMotorControl2(body, 0, pb.VELOCITY_CONTROL, targetVelocity=float(target[k]),
                                     force=float(force[k]), physicsClientId=cid)
            if self.load_torque[k]:
                pb.applyExternalTorque(body, 0, [0.0, 0.0, float(self.load_torque[k])], pb.WORLD_FRAME,
                                       physicsClientId=cid)
        pb.stepSimulation(physicsClientId=cid)
        self.time += self.time_step
        states = [pb.getJointState(body, 0, physicsClientId=cid) for body in self._bodies]
        self.servos.observe(np.array([s[0] for s in states]), np.array([s[1] for s in states]),
                            np.array([s[3] for s in states]))

    def advance(self, duration: float) -> int:
        """Step until ``duration`` more seconds have passed (whole steps); returns the step count."""
        steps = max(0, round(duration / self.time_step))
        for _ in range(steps):
            self.step()
        return steps

    @property
    def position(self) -> FloatArray:
        return self.servos.position.copy()

    @property
    def velocity(self) -> FloatArray:
        return self.servos.velocity.copy()

    def close(self) -> None:
        if self._client is not None:
            self._pb.disconnect(physicsClientId=self._client)
            self._client = None

    def __enter__(self) -> ServoBench:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

