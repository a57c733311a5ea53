"""Pose sources for the NatNet server: scripted trajectories, a settable pose, or the plant's head."""

from __future__ import annotations

import math
import threading
from typing import Any

import numpy as np

from snake_hil.model.frames import yaw_quaternion
from snake_hil.model.geometry import FloatArray
from snake_hil.reference.paths import SerpenoidParams, path_from_points, serpenoid_path

#: height of the head tip above the floor when scripted [m] (the robot's axle height)
SCRIPTED_HEIGHT = 0.025


class ScriptedPose:
    """A head pose that follows a planar path at constant speed, or a pose set by hand."""

    def __init__(self, path: str = "circle", speed: float = 0.05, radius: float = 0.5) -> None:
        if path not in ("circle", "serpenoid", "static"):
            raise ValueError(f"scripted path must be circle, serpenoid or static, got {path!r}")
        self.path, self.speed, self.radius = path, speed, radius
        self._override: FloatArray | None = None
        self._lock = threading.Lock()
        if path == "serpenoid":
            self._serpenoid = serpenoid_path(SerpenoidParams(), -0.1, 50.0)

    def set_pose(self, w: FloatArray | None) -> None:
        """Hold the head at w = (x, y, theta) from now on (None returns to the path)."""
        with self._lock:
            self._override = None if w is None else np.asarray(w, dtype=float)

    def planar(self, t: float) -> FloatArray:
        with self._lock:
            if self._override is not None:
                return self._override.copy()
        if self.path == "static":
            return np.zeros(3)
        if self.path == "circle":
            angle = self.speed * t / self.radius
            return np.array([self.radius * math.cos(angle), self.radius * math.sin(angle), angle + math.pi / 2])
        s = min(self.speed * t, self._serpenoid.s_max)
        position = self._serpenoid.position(np.array(s))
        tangent = self._serpenoid.tangent(np.array(s))
        return np.array([position[0], position[1], math.atan2(tangent[1], tangent[0])])

    def __call__(self, t: float) -> tuple[FloatArray, FloatArray]:
        w = self.planar(t)
        return np.array([w[0], w[1], SCRIPTED_HEIGHT]), yaw_quaternion(float(w[2]))


class PlantHeadSource:
    """The PyBullet plant's head link (tip position and orientation), whatever time it is asked."""

    def __init__(self, plant: Any, lock: threading.Lock | threading.RLock | None = None) -> None:
        """``lock``: held while sampling (the plant process shares it with its physics step)."""
        self.plant = plant
        self._lock = lock or threading.Lock()

    def __call__(self, t: float) -> tuple[FloatArray, FloatArray]:
        with self._lock:
            position, quaternion = self.plant.head_pose_3d()
        return np.asarray(position, dtype=float), np.asarray(quaternion, dtype=float)


#: height of a scripted pointer above the floor [m] (held at about knee height)
POINTER_HEIGHT = 0.5


class ScriptedPointer:
    """A pointer (a second rigid body) moved along a path through ``points`` at ``speed`` from t = 0,
    then held at the last point; upright, its heading along the path."""

    def __init__(self, points: FloatArray, speed: float, rigid_body_id: int = 2, name: str = "pointer") -> None:
        self.path = path_from_points(np.asarray(points, dtype=float))
        self.speed = speed
        self.rigid_body_id = rigid_body_id
        self.name = name

    @classmethod
    def for_scenario(cls, scenario: Any) -> ScriptedPointer | None:
        """The pointer a scenario scripts for the mocap emulator (``live_source = "natnet"`` with
        ``live_pointer_points``), else None."""
        ref = scenario.reference
        if ref.path != "live" or ref.live_source != "natnet" or ref.live_pointer_points is None:
            return None
        return cls(np.asarray(ref.live_pointer_points, dtype=float), ref.live_pointer_speed, ref.live_rigid_body)

    def planar(self, t: float) -> FloatArray:
        s = min(max(self.speed * t, 0.0), self.path.s_max)
        position = self.path.position(np.array(s))
        tangent = self.path.tangent(np.array(s))
        return np.array([position[0], position[1], math.atan2(tangent[1], tangent[0])])

    def bodies(self, t: float) -> tuple[tuple[int, FloatArray, FloatArray], ...]:
        """(ID, position, quaternion) of the pointer at ``t``, for the frame maker."""
        w = self.planar(t)
        return ((self.rigid_body_id, np.array([w[0], w[1], POINTER_HEIGHT]), yaw_quaternion(float(w[2]))),)
