"""The PyBullet plant: the generated URDF robot on a flat floor with passive wheels and MX-64 servos.

One :class:`SnakePlant` owns one PyBullet client (DIRECT by default, GUI on request). Every
reset rebuilds the world (``resetSimulation`` + ``loadURDF``) and sets every engine parameter
again, so the same commands give bit-identical trajectories. Time advances only through
:meth:`step` / :meth:`advance`; nothing here reads a clock.

Contact model (see ``shared/notes/pybullet.md``): wheels are real rolling bodies on continuous
joints whose bearings resist with ``[plant] bearing_friction`` (a velocity motor held at 0 with
that torque as its limit); they collide as spheres (one contact point each) with lateral friction
1.0 on wheel and floor (combined 1.0), Bullet's rolling friction set to ``rolling_resistance``
(a force per load, times the radius) and spinning friction to ``spinning_friction``, restitution
0, and a soft contact (1e4 N/m, a rubber tyre's deflection of 0.3-1 mm) so that load is shared
among the grounded wheels; the floor is an infinite plane. A compliant tyre
(``tyre_lateral_compliance`` > 0) takes the sideways force off the solver: :class:`TyreModel`.
The body parts collide as boxes that clear the floor by 10 mm. Grounded or not is decided by the
contact normal force, not by the existence of a contact point. Does not model: floor
unevenness, cable drag.
"""

from __future__ import annotations

import bisect
import dataclasses
import hashlib
import logging
import math
import os
import sys
import tempfile
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from snake_hil.config import ConfigError
from snake_hil.model.geometry import FloatArray
from snake_hil.scenario import Scenario, ScenarioError
from snake_hil.scenario.draw import RunDraw
from snake_hil.scenario.obstacles import Solid
from snake_hil.scenario.sections import PhysicsConfig
from snake_hil.sim.servo import Mx64Params, ServoBank
from snake_hil.sim.urdf import SnakeUrdfParams, generate_urdf

log = logging.getLogger(__name__)

#: how long a robot that is put down settles on its wheels before a run starts [s]
PUT_DOWN_SETTLE_S = 0.3


@contextmanager
def _quiet_c_stderr() -> Iterator[None]:
    """Send what C code writes to stderr to /dev/null (pybullet's build banner on import)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class DisplayError(RuntimeError):
    """A GUI plant was asked for where no X display is reachable (PyBullet would exit the process)."""


def display_problem() -> str | None:
    """Why PyBullet's GUI cannot open here, or None if an X display answers.

    PyBullet calls ``exit(1)`` from C when it cannot reach the X server, so this is asked first:
    ``DISPLAY`` must be set and its socket (``/tmp/.X11-unix/X<n>``, or TCP 6000 + n) must accept.
    """
    import socket

    display = os.environ.get("DISPLAY", "")
    if not display:
        return "no display: DISPLAY is not set"
    host, _, rest = display.rpartition(":")
    number = rest.split(".")[0]
    if not number.isdigit():
        return f"DISPLAY = {display!r} is not of the form [host]:number"
    try:
        if host in ("", "unix"):
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
                sock.settimeout(1.0)
                sock.connect(f"/tmp/.X11-unix/X{number}")
        else:
            socket.create_connection((host, 6000 + int(number)), timeout=1.0).close()
    except OSError as err:
        return f"the X display {display} does not answer ({err.strerror or err})"
    return None


def _import_pybullet() -> Any:
    with _quiet_c_stderr():
        import pybullet
    return pybullet


def connect_quietly(pb: Any, mode: int) -> int:
    """``pybullet.connect`` without anything it prints on stderr."""
    with _quiet_c_stderr():
        return int(pb.connect(mode))


#: the tyre model's damping ratio on a wheel's share of its link's mass (the rubber's hysteresis)
TYRE_DAMPING_RATIO = 0.5
#: the stiffest tyre the explicit tyre force keeps stable: k dt^2 / m at most this, m the mass
#: a wheel carries (its load over g); a stiffer tyre on a lightly loaded wheel is softened to it
TYRE_STABILITY = 0.5
#: ... and its damping: c dt / m at most this
TYRE_DAMPING_STABILITY = 0.5


class TyreModel:
    """The sideways force of compliant tyres, applied at every loaded wheel before each step.

    A relaxation-length tyre (Pacejka, *Tyre and Vehicle Dynamics*, ch. 7; the standard model of a
    rolling tyre at low speed): each wheel's sideways deflection y obeys
    ``dy/dt = v_lat - |v_roll| y / sigma`` and the floor pushes it with ``-(y / C + c dy/dt)``,
    at most the friction ``mu N`` (beyond it the tyre slides at that force). C is the lateral
    compliance, sigma the relaxation length, c a damping at :data:`TYRE_DAMPING_RATIO` on the
    wheel's share of its link's mass. Standing, a tyre is a spring; rolling, a steady sideways force
    F needs a slip angle ``F C / sigma``: the wheel creeps sideways at that angle to its rolling.
    The solver's own sideways friction is off on these wheels (anisotropic friction); rolling,
    the solver's friction still rolls them. The force is explicit (from the last step's state),
    so stiffness and damping are bounded by the step and the mass a wheel carries (its load over
    g): :data:`TYRE_STABILITY`, :data:`TYRE_DAMPING_STABILITY`; a lightly loaded wheel's tyre is
    so softer (a real tyre's stiffness falls with its load too), and the plant refuses a nominal
    tyre stiffer than a link's share allows (:func:`stiffest_tyre`). Does not model: camber,
    combined slip."""

    def __init__(self, plant: SnakePlant, compliance: float, relaxation_length: float, mass_share: float) -> None:
        self.plant = plant
        self.stiffness = 1.0 / compliance
        self.relaxation_length = relaxation_length
        self.damping = 2.0 * TYRE_DAMPING_RATIO * math.sqrt(self.stiffness * mass_share)
        cfg = plant.physics
        self.friction = cfg.wheel_friction * cfg.floor_friction
        self.gravity = cfg.gravity
        self.deflection = np.zeros(len(plant._wheels))

    @classmethod
    def for_plant(cls, plant: SnakePlant) -> TyreModel:
        cfg = plant.physics
        share = plant.robot.link_mass / 2.0 * min(plant.link_mass_scale or (1.0,))
        return cls(plant, cfg.tyre_lateral_compliance, cfg.tyre_relaxation_length, share)

    def apply(self, dt: float) -> None:
        """Update every wheel's deflection from the last step's state and push the loaded wheels."""
        plant = self.plant
        pb, cid, body = plant._pb, plant.client, plant.body
        wheels = plant._wheels
        load = np.zeros(len(wheels))
        point = np.zeros((len(wheels), 3))
        for contact in pb.getContactPoints(bodyA=body, bodyB=plant.floor, physicsClientId=cid):
            row = plant._wheel_row.get(contact[3])
            if row is not None and contact[9] > 0:
                load[row] += contact[9]
                point[row] = contact[6]
        sideways, forward, axle = plant._wheel_motion()
        forward = np.abs(forward)
        rate = sideways - forward * self.deflection / self.relaxation_length
        deflection = self.deflection + dt * rate
        # an explicit force is stable only on the mass it pushes: a lightly loaded wheel (a link
        # its neighbours half lift) gets at most the stiffness and damping its load's mass takes
        carried = load / self.gravity
        stiffness = np.minimum(self.stiffness, TYRE_STABILITY * carried / dt**2)
        damping = np.minimum(self.damping, TYRE_DAMPING_STABILITY * carried / dt)
        force = -(stiffness * deflection + damping * rate)
        cap = self.friction * load
        sliding = np.abs(force) > cap
        force = np.clip(force, -cap, cap)
        limit = np.divide(cap, stiffness, out=np.zeros_like(cap), where=stiffness > 0)
        deflection = np.where(sliding, np.clip(deflection, -limit, limit), deflection)
        loaded = load > 0
        self.deflection = np.where(loaded, deflection, 0.0)
        for index in np.flatnonzero(loaded):
            f = force[index]
            pb.applyExternalForce(body, wheels[index], [f * axle[index, 0], f * axle[index, 1], 0.0],
                                  point[index].tolist(), pb.WORLD_FRAME, physicsClientId=cid)


#: the stiffest nominal tyre a plant accepts: k dt^2 / m at most this on a wheel's share of its link
#: (stiffer, even a fully loaded wheel would be softened by the bound above)
NOMINAL_TYRE_LIMIT = 1.5


def stiffest_tyre(time_step: float, link_mass: float) -> float:
    """The least tyre_lateral_compliance [m/N] a plant accepts at ``time_step`` (:data:`NOMINAL_TYRE_LIMIT`)."""
    return time_step**2 / (NOMINAL_TYRE_LIMIT * link_mass / 2.0)


class SnakePlant:
    """PyBullet world with one snake robot; the servo bank is the actuator interface."""

    def __init__(self, robot: SnakeUrdfParams, physics: PhysicsConfig | None = None,
                 servo: Mx64Params | None = None, urdf_path: str | Path | None = None,
                 link_mass_scale: tuple[float, ...] | None = None, obstacles: list[Solid] | None = None) -> None:
        """``link_mass_scale``: every link's mass (and inertia) as a factor of the URDF's, (n,).
        ``obstacles``: fixed solids standing on the floor (rebuilt with the world on every reset)."""
        self.robot = robot
        self.obstacles = list(obstacles or [])
        self.obstacle_bodies: list[int] = []
        self._obstacle_set: set[int] = set()
        self.physics = physics or PhysicsConfig()
        if link_mass_scale is not None and len(link_mass_scale) != robot.n:
            raise ValueError(f"link_mass_scale needs {robot.n} factors, got {len(link_mass_scale)}")
        self.link_mass_scale = link_mass_scale
        if self.physics.gui and (problem := display_problem()) is not None:
            raise DisplayError(f"[plant] gui = true: {problem} (use gui = false on a headless machine)")
        self._pb = _import_pybullet()
        pb = self._pb
        self._urdf_dir: tempfile.TemporaryDirectory[str] | None = None
        if urdf_path is None:
            self._urdf_dir = tempfile.TemporaryDirectory(prefix="snake_hil_urdf_")
            urdf_path = Path(self._urdf_dir.name) / f"snake{robot.n}.urdf"
            urdf_path.write_text(generate_urdf(robot), encoding="utf-8")
        self.urdf_path = Path(urdf_path)
        self._client: int | None = connect_quietly(pb, pb.GUI if self.physics.gui else pb.DIRECT)
        n = robot.n
        self.yaw_names = [f"yaw{i}" for i in range(1, n)]
        self.pitch_names = [f"pitch{i}" for i in range(2, n + 1)]
        self.servos = ServoBank(self.yaw_names + self.pitch_names, servo)
        self.time = 0.0
        self.body = -1
        self.floor = -1
        self._tyres: TyreModel | None = None
        self._pose_history: deque[tuple[float, Any, Any]] = deque(maxlen=0)
        self.reset(np.zeros(n + 2))

    # --- lifecycle ---------------------------------------------------------------------------
    def close(self) -> None:
        if self._client is not None:
            self._pb.disconnect(physicsClientId=self._client)
            self._client = None
        if self._urdf_dir is not None:
            self._urdf_dir.cleanup()
            self._urdf_dir = None

    def __enter__(self) -> SnakePlant:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def client(self) -> int:
        if self._client is None:
            raise RuntimeError("the plant is closed")
        return self._client

    def reset(self, q: FloatArray, psi: FloatArray | None = None) -> None:
        """Rebuild the world with the robot in planar posture ``q`` and pitch angles ``psi``."""
        pb, cid, cfg = self._pb, self.client, self.physics
        n = self.robot.n
        q = np.asarray(q, dtype=float)
        if q.shape != (n + 2,):
            raise ValueError(f"q must have n + 2 = {n + 2} values, got shape {q.shape}")
        psi = np.zeros(n - 1) if psi is None else np.asarray(psi, dtype=float)
        pb.resetSimulation(physicsClientId=cid)
        pb.setPhysicsEngineParameter(fixedTimeStep=cfg.time_step, numSolverIterations=cfg.solver_iterations,
                                     numSubSteps=0, deterministicOverlappingPairs=1, physicsClientId=cid)
        pb.setGravity(0, 0, -cfg.gravity, physicsClientId=cid)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
        self.floor = pb.createMultiBody(0, plane, physicsClientId=cid)
        pb.changeDynamics(self.floor, -1, lateralFriction=cfg.floor_friction, rollingFriction=0.0,
                          spinningFriction=0.0, restitution=0.0, physicsClientId=cid)
        # Bullet combines rolling and spinning friction as r_wheel mu_floor + r_floor mu_wheel: the
        # floor's are 0, so a wheel's coefficient over mu_floor gives the configured torques
        wheel_rolling = cfg.rolling_resistance * self.robot.wheel_radius / cfg.floor_friction
        wheel_spinning = cfg.spinning_friction / cfg.floor_friction
        self.obstacle_bodies = [self._build_solid(solid) for solid in self.obstacles]
        self._obstacle_set = set(self.obstacle_bodies)
        origin = [float(q[0]), float(q[1]), self.robot.wheel_radius]
        orientation = pb.getQuaternionFromEuler([0.0, 0.0, float(q[2])])
        flags = pb.URDF_USE_INERTIA_FROM_FILE | pb.URDF_MAINTAIN_LINK_ORDER
        self.body = pb.loadURDF(str(self.urdf_path), origin, orientation, flags=flags, physicsClientId=cid)
        self._index_joints()
        for j, angle in zip(self._yaw, q[3:], strict=True):
            pb.resetJointState(self.body, j, float(angle), 0.0, physicsClientId=cid)
        for j, angle in zip(self._pitch, psi, strict=True):
            pb.resetJointState(self.body, j, float(angle), 0.0, physicsClientId=cid)
        for link in range(-1, pb.getNumJoints(self.body, physicsClientId=cid)):
            if link in self._wheel_set:
                # a compliant tyre's sideways force is the tyre model's (no sideways friction in the solver)
                compliant = {"anisotropicFriction": [1.0, 0.0, 1.0]} if cfg.tyre_lateral_compliance > 0 else {}
                pb.changeDynamics(self.body, link, lateralFriction=cfg.wheel_friction, rollingFriction=wheel_rolling,
                                  spinningFriction=wheel_spinning, restitution=0.0,
                                  contactStiffness=cfg.wheel_contact_stiffness,
                                  contactDamping=cfg.wheel_contact_damping, physicsClientId=cid, **compliant)
            else:
                pb.changeDynamics(self.body, link, lateralFriction=cfg.body_friction, rollingFriction=0.0,
                                  spinningFriction=0.0, restitution=0.0, physicsClientId=cid)
        if self.link_mass_scale is not None:
            self._scale_masses(self.link_mass_scale)
        # a wheel's bearing: a velocity motor held at 0 with the bearing's Coulomb torque as its limit
        pb.setJointMotorControlArray(self.body, self._wheels, pb.VELOCITY_CONTROL,
                                     forces=[cfg.bearing_friction] * len(self._wheels), physicsClientId=cid)
        self._tyres = TyreModel.for_plant(self) if cfg.tyre_lateral_compliance > 0 else None
        self._pose_history.clear()
        self.time = 0.0
        bank = self.servos
        bank.observe(np.concatenate([q[3:], psi]), np.zeros(len(bank.names)), np.zeros(len(bank.names)))
        bank.reset_internal_state()
        bank.goal_position[:] = bank.position
        bank.goal_velocity[:] = 0.0

    def _build_solid(self, solid: Solid) -> int:
        """One fixed (mass 0) body for an obstacle solid, standing on the floor; a visual shape only
        when there is a GUI to see it."""
        pb, cid = self._pb, self.client
        length, width, height = solid.size
        if solid.shape == "box":
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[length / 2, width / 2, height / 2],
                                            physicsClientId=cid)
            visual = (pb.createVisualShape(pb.GEOM_BOX, halfExtents=[length / 2, width / 2, height / 2],
                                           rgbaColor=[0.55, 0.55, 0.6, 1.0], physicsClientId=cid)
                      if self.physics.gui else -1)
        else:
            shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=length / 2, height=height, physicsClientId=cid)
            visual = (pb.createVisualShape(pb.GEOM_CYLINDER, radius=length / 2, length=height,
                                           rgbaColor=[0.55, 0.55, 0.6, 1.0], physicsClientId=cid)
                      if self.physics.gui else -1)
        body = int(pb.createMultiBody(0.0, shape, visual, [solid.x, solid.y, height / 2],
                                      pb.getQuaternionFromEuler([0.0, 0.0, solid.yaw]), physicsClientId=cid))
        pb.changeDynamics(body, -1, lateralFriction=solid.friction, rollingFriction=0.0, spinningFriction=0.0,
                          restitution=0.0, physicsClientId=cid)
        return body

    def _scale_masses(self, scale: tuple[float, ...]) -> None:
        """Every body part of link i (its frame parts and wheels) weighs scale[i-1] times the URDF's."""
        pb, cid = self._pb, self.client
        names = {-1: "link1"} | {j: pb.getJointInfo(self.body, j, physicsClientId=cid)[12].decode()
                                 for j in range(pb.getNumJoints(self.body, physicsClientId=cid))}
        for part, name in names.items():
            number = int("".join(ch for ch in name.split("_")[0] if ch.isdigit()) or 1)
            info = pb.getDynamicsInfo(self.body, part, physicsClientId=cid)
            factor = scale[number - 1]
            pb.changeDynamics(self.body, part, mass=info[0] * factor,
                              localInertiaDiagonal=[v * factor for v in info[2]], physicsClientId=cid)
        self._masses = np.array([pb.getDynamicsInfo(self.body, link, physicsClientId=cid)[0]
                                 for link in [-1, *self._links]])

    def _index_joints(self) -> None:
        pb, cid = self._pb, self.client
        by_name = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=cid)):
            info = pb.getJointInfo(self.body, j, physicsClientId=cid)
            by_name[info[1].decode()] = j
        n = self.robot.n
        self._yaw = [by_name[name] for name in self.yaw_names]
        self._pitch = [by_name[name] for name in self.pitch_names]
        self._actuated = self._yaw + self._pitch
        self._wheels = [by_name[f"wheel{i}_{side}"] for i in range(2, n + 1) for side in ("right", "left")]
        self._wheel_set = set(self._wheels)
        self._wheel_row = {link: k for k, link in enumerate(self._wheels)}
        # J_i is the frame origin of link i+1's front part, the child of yaw joint i
        self._joint_frames = list(self._yaw)
        self._links = list(range(pb.getNumJoints(self.body, physicsClientId=cid)))
        # the robot link (1..n) every body part belongs to: the head is the base (-1); parts are named link<i>_...
        self._link_of_part = np.zeros(len(self._links) + 1, dtype=np.intp)  # index part + 1
        self._link_of_part[0] = 1
        for j in self._links:
            name = pb.getJointInfo(self.body, j, physicsClientId=cid)[12].decode()
            self._link_of_part[j + 1] = int("".join(ch for ch in name.split("_")[0] if ch.isdigit()) or 1)
        self._masses = np.array([pb.getDynamicsInfo(self.body, link, physicsClientId=cid)[0]
                                 for link in [-1, *self._links]])
        self._base_inertial = np.array(pb.getDynamicsInfo(self.body, -1, physicsClientId=cid)[3])

    # --- stepping ----------------------------------------------------------------------------
    def step(self) -> None:
        """One physics step: servo commands -> joint motors, step, read joint states back."""
        pb, cid = self._pb, self.client
        dt = self.physics.time_step
        target, force = self.servos.motor_commands(dt)
        pb.setJointMotorControlArray(self.body, self._actuated, pb.VELOCITY_CONTROL,
                                     targetVelocities=target.tolist(), forces=force.tolist(), physicsClientId=cid)
        if self._tyres is not None:
            self._tyres.apply(dt)
        pb.stepSimulation(physicsClientId=cid)
        self.time += dt
        if self._pose_history.maxlen:
            self._pose_history.append((self.time, *pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)))
        states = pb.getJointStates(self.body, self._actuated, physicsClientId=cid)
        self.servos.observe(np.array([s[0] for s in states]), np.array([s[1] for s in states]),
                            np.array([s[3] for s in states]))

    def put_down(self, q: FloatArray, psi: FloatArray, settle: float = PUT_DOWN_SETTLE_S) -> None:
        """Place the robot at ``q`` with pitch angles ``psi`` and let it settle on its wheels (torque
        off, as a robot is put down before a run); the run's time then starts at 0."""
        self.reset(q, psi)
        self.advance(settle)
        self.time = 0.0

    def advance(self, duration: float) -> int:
        """Step until ``duration`` more seconds have passed (whole steps); returns the step count."""
        steps = max(0, round(duration / self.physics.time_step))
        for _ in range(steps):
            self.step()
        return steps

    def hold_posture(self, q: FloatArray, psi: FloatArray, settle_time: float = 1.0) -> None:
        """Reset to ``q`` and let the servos hold its yaw angles and pitch set-points ``psi``.

        All servos run in position mode with torque on; after ``settle_time`` the wheel loads show
        which links the posture actually rests on.
        """
        from snake_hil.sim.servo import ActuatorMode

        n = self.robot.n
        self.reset(q, np.zeros(n - 1))
        bank = self.servos
        bank.set_mode(slice(None), ActuatorMode.POSITION)
        bank.set_torque(slice(None), True)
        bank.goal_position[: n - 1] = np.asarray(q, dtype=float)[3:]
        bank.goal_position[n - 1 :] = psi
        self.advance(settle_time)

    # --- ground truth ------------------------------------------------------------------------
    def _base_frame(self) -> tuple[FloatArray, FloatArray]:
        pb, cid = self._pb, self.client
        com, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.asarray(com) - rot @ self._base_inertial, rot

    def head_pose(self) -> FloatArray:
        """w = (x_h, y_h, theta_h): head tip on the floor plane and heading of link 1."""
        origin, rot = self._base_frame()
        return np.array([origin[0], origin[1], math.atan2(rot[1, 0], rot[0, 0])])

    def keep_pose_history(self, duration: float) -> None:
        """Keep the head's pose of at least the last ``duration`` seconds of steps (for
        :meth:`head_pose_3d_at`: a motion capture's latency)."""
        steps = math.ceil(duration / self.physics.time_step) + 2
        self._pose_history = deque(self._pose_history, maxlen=max(steps, 2))

    def head_pose_3d_at(self, t: float) -> tuple[FloatArray, FloatArray]:
        """:meth:`head_pose_3d` as it was at time ``t`` (linear in position, normalised linear in
        the quaternion between the steps around it); clamped to the oldest kept step, and the
        current pose for ``t`` at or after now or without a history."""
        history = self._pose_history
        if not history or t >= self.time - 1e-12:
            return self.head_pose_3d()
        times = [h[0] for h in history]
        k = bisect.bisect_left(times, t)
        if k == 0:
            _, com, orn = history[0]
            return self._tip_of(np.asarray(com), np.asarray(orn)), np.asarray(orn)
        (t0, com0, orn0), (t1, com1, orn1) = history[k - 1], history[k]
        u = (t - t0) / (t1 - t0)
        com = (1 - u) * np.asarray(com0) + u * np.asarray(com1)
        q0, q1 = np.asarray(orn0), np.asarray(orn1)
        q = (1 - u) * q0 + u * (q1 if q0 @ q1 >= 0 else -q1)
        q /= np.linalg.norm(q)
        return self._tip_of(com, q), q

    def _tip_of(self, com: FloatArray, orn: FloatArray) -> FloatArray:
        rot = np.array(self._pb.getMatrixFromQuaternion(orn.tolist())).reshape(3, 3)
        out: FloatArray = com - rot @ self._base_inertial
        return out

    def head_pose_3d(self) -> tuple[FloatArray, FloatArray]:
        """Head link frame: position of the tip (3,) and orientation quaternion (x, y, z, w)."""
        pb, cid = self._pb, self.client
        origin, _ = self._base_frame()
        _, orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        return origin, np.asarray(orn)

    def joint_angles(self) -> FloatArray:
        """True yaw angles phi_1..phi_{n-1} [rad] (not quantised)."""
        return self.servos.position[: self.robot.n - 1].copy()

    def pitch_angles(self) -> FloatArray:
        """True pitch angles psi of links 2..n [rad]."""
        return self.servos.position[self.robot.n - 1 :].copy()

    def floor_contacts(self) -> tuple[FloatArray, int]:
        """One contact query: normal force on every wheel (n - 1, 2) as (right, left), and the
        number of loaded contact points between the floor and anything but a wheel."""
        pb, cid = self._pb, self.client
        forces = np.zeros(len(self._wheels))
        body = 0
        for contact in pb.getContactPoints(bodyA=self.body, bodyB=self.floor, physicsClientId=cid):
            row = self._wheel_row.get(contact[3])
            if row is not None:
                forces[row] += contact[9]
            elif contact[9] > 0:
                body += 1
        return forces.reshape(-1, 2), body

    def obstacle_contacts(self) -> FloatArray:
        """Contact with the obstacles, per robot link 1..n, shape (n, 4): total normal force [N],
        deepest penetration [m] (0 when only touching), and the force-weighted contact point (x, y)
        on the floor plane (NaN where the link touches nothing). Wheels count with their link."""
        n = self.robot.n
        out = np.zeros((n, 4))
        out[:, 2:] = np.nan
        if not self.obstacle_bodies:
            return out
        pb, cid = self._pb, self.client
        weighted = np.zeros((n, 2))
        touched = np.zeros(n, dtype=bool)
        first_point = np.full((n, 2), np.nan)
        for contact in pb.getContactPoints(bodyA=self.body, physicsClientId=cid):
            force = float(contact[9])
            # the manifold keeps points a little apart (within the breaking threshold): not contacts
            if contact[2] not in self._obstacle_set or (force <= 0.0 and contact[8] > 0.0):
                continue
            link = int(self._link_of_part[contact[3] + 1]) - 1
            touched[link] = True
            out[link, 0] += force
            out[link, 1] = max(out[link, 1], -float(contact[8]))
            weighted[link] += force * np.asarray(contact[5][:2])
            if not np.isfinite(first_point[link, 0]):
                first_point[link] = contact[5][:2]
        loaded = out[:, 0] > 0
        out[loaded, 2:] = weighted[loaded] / out[loaded, :1]
        out[touched & ~loaded, 2:] = first_point[touched & ~loaded]
        return out

    def wheel_normal_forces(self) -> FloatArray:
        """Normal force on every wheel, shape (n - 1, 2): rows links 2..n, columns (right, left)."""
        return self.floor_contacts()[0]

    def body_floor_contacts(self) -> int:
        """Contact points with positive force between the floor and anything but a wheel."""
        return self.floor_contacts()[1]

    def grounded_wheels(self, forces: FloatArray | None = None) -> NDArray[np.bool_]:
        """Bool (n - 1, 2): wheel carries more than the threshold force."""
        forces = self.wheel_normal_forces() if forces is None else forces
        out: NDArray[np.bool_] = forces > self.physics.grounded_force_threshold
        return out

    def grounded_links(self) -> tuple[int, ...]:
        """Links (2..n) with at least one wheel carrying load."""
        loaded = self.grounded_wheels().any(axis=1)
        return tuple(int(i) + 2 for i in np.flatnonzero(loaded))

    def wheel_velocities(self) -> tuple[FloatArray, FloatArray]:
        """(sideways, forward) velocity of every wheel on the floor [m/s], each (n - 1, 2).

        Sideways: of the wheel's contact point (below its centre), along its axle -- the slip the
        no-sideslip constraint forbids; the centre's own sideways speed would add the body's roll
        rate times the wheel radius, which is rocking on the tyres, not slip. Forward: of the
        wheel's centre across its axle (the rolling speed)."""
        sideways, forward, _ = self._wheel_motion()
        return sideways.reshape(-1, 2), forward.reshape(-1, 2)

    def _wheel_motion(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Per wheel, in :attr:`_wheels` order: its contact point's velocity along its axle, its
        centre's across it (:meth:`wheel_velocities`), and the axle's direction on the floor (k, 2)."""
        pb, cid = self._pb, self.client
        states = pb.getLinkStates(self.body, self._wheels, computeLinkVelocity=1, physicsClientId=cid)
        quat = np.array([s[5] for s in states])  # (x, y, z, w) of each wheel frame
        centre = np.array([s[6] for s in states])[:, :2]
        angular = np.array([s[7] for s in states])
        radius = self.robot.wheel_radius  # contact at -r z: omega x (0, 0, -r) = (-r w_y, r w_x, 0)
        contact = centre + radius * np.stack([-angular[:, 1], angular[:, 0]], axis=1)
        x, y, z, w = quat.T
        axis = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z)], axis=1)  # wheel y-axis, floor part
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        rolling = np.stack([axis[:, 1], -axis[:, 0]], axis=1)
        sideways: FloatArray = np.einsum("ij,ij->i", contact, axis)
        forward: FloatArray = np.einsum("ij,ij->i", centre, rolling)
        return sideways, forward, axis

    def head_velocity(self) -> FloatArray:
        """Velocity of the head tip on the floor plane [m/s], (2,)."""
        pb, cid = self._pb, self.client
        linear, angular = pb.getBaseVelocity(self.body, physicsClientId=cid)
        origin, _ = self._base_frame()
        com, _ = pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        tip: FloatArray = (np.asarray(linear) + np.cross(angular, origin - np.asarray(com)))[:2]
        return tip

    def forward_speed(self) -> float:
        """Speed of the head tip on the floor plane [m/s]."""
        return float(np.hypot(*self.head_velocity()))

    def body_cog(self) -> FloatArray:
        """Mass-weighted centre of gravity of the whole robot, (x, y, z)."""
        pb, cid = self._pb, self.client
        com, _ = pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        links = pb.getLinkStates(self.body, self._links, physicsClientId=cid)
        points = np.array([com] + [s[0] for s in links])
        out: FloatArray = (self._masses[:, None] * points).sum(axis=0) / self._masses.sum()
        return out

    def tracked_points(self) -> FloatArray:
        """Head tip and yaw joints J_1..J_{n-1} on the floor plane, (n, 2)."""
        pb, cid = self._pb, self.client
        origin, _ = self._base_frame()
        frames = pb.getLinkStates(self.body, self._joint_frames, physicsClientId=cid)
        return np.array([origin[:2]] + [s[4][:2] for s in frames])

    def keyboard_events(self) -> dict[int, int]:
        """The GUI's keyboard: {key code: state bits} of the keys pressed, held or released since the
        last call (pybullet.getKeyboardEvents; empty without a GUI)."""
        if not self.physics.gui:
            return {}
        return dict(self._pb.getKeyboardEvents(physicsClientId=self.client))

    def follow_camera(self, distance: float = 1.2, pitch_deg: float = -55.0) -> None:
        """Point the GUI's camera at the head, from behind it (no-op without a GUI)."""
        if not self.physics.gui:
            return
        x, y, theta = self.head_pose()
        self._pb.resetDebugVisualizerCamera(distance, math.degrees(theta) - 90.0, pitch_deg, [x, y, 0.0],
                                            physicsClientId=self.client)

    def state_hash(self) -> str:
        """Hash of the full multibody state (for determinism checks)."""
        pb, cid = self._pb, self.client
        base = pb.getBasePositionAndOrientation(self.body, physicsClientId=cid)
        velocity = pb.getBaseVelocity(self.body, physicsClientId=cid)
        joints = pb.getJointStates(self.body, self._links, physicsClientId=cid)
        data = np.array([*base[0], *base[1], *velocity[0], *velocity[1]] + [v for s in joints for v in s[:2]])
        return hashlib.sha256(data.tobytes()).hexdigest()


def plant_for(scenario: Scenario, run: RunDraw | None = None, obstacles: list[Solid] | None = None) -> SnakePlant:
    """A PyBullet plant for the scenario's robot and ``[plant]`` settings -- with this run's drawn
    friction, tyre stiffness, link masses and encoder noise when ``run`` is given (ScenarioError
    naming the key if the scenario asks for what this plant cannot be) and the obstacles' solids
    (:meth:`snake_hil.run_setup.RunSetup.obstacle_solids`). The physics step is shortened so that
    a whole number of steps fits one control period."""
    robot = scenario.robot
    if robot.link_masses is not None:
        raise ScenarioError(f"{scenario.source}: [robot] link_masses: the PyBullet robot has equal link masses; "
                            "remove link_masses for plant runs")
    period = scenario.run.control_period
    steps = max(1, math.ceil(period / scenario.plant.time_step - 1e-9))
    physics = dataclasses.replace(run.physics if run else scenario.plant, time_step=period / steps)
    try:
        params = SnakeUrdfParams(robot.n, robot.l_f, robot.l_b, robot.l_g, robot.l_w)
    except ConfigError as err:
        raise ScenarioError(f"{scenario.source}: [robot] {err}") from None
    if physics.com_offset:
        try:
            params = dataclasses.replace(params, l_g=params.l_g + physics.com_offset)
        except ConfigError as err:
            raise ScenarioError(f"{scenario.source}: [plant] com_offset = {physics.com_offset}: {err}") from None
    least = stiffest_tyre(physics.time_step,
                          params.link_mass * min(run.link_mass_scale if run else (physics.mass_scale,)))
    if 0 < physics.tyre_lateral_compliance < least:
        raise ScenarioError(f"{scenario.source}: [plant] tyre_lateral_compliance = {physics.tyre_lateral_compliance:g} "
                            f"m/N: the tyre model is stable from {least:.3g} m/N at this physics step "
                            f"({physics.time_step:g} s); raise it, shorten [plant] time_step, or 0 for rigid tyres")
    servo = Mx64Params(position_gain_scale=physics.position_gain_scale, backlash=physics.backlash)
    try:
        masses = run.link_mass_scale if run else ((physics.mass_scale,) * robot.n if physics.mass_scale != 1 else None)
        plant = SnakePlant(params, physics, servo=servo, link_mass_scale=masses, obstacles=obstacles)
    except DisplayError as err:
        raise ScenarioError(f"{scenario.source}: {err}") from None
    if run is not None:
        plant.servos.set_encoder_noise(run.servo_position_noise, run.servo_seed)
    if physics.mocap_latency + 4 * physics.mocap_jitter > 0:
        plant.keep_pose_history(physics.mocap_latency + 4 * physics.mocap_jitter + period)
    return plant
