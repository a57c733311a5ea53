"""Multiple shooting: predict each window of a recording from its measured start on a candidate plant.

A window [t0, t0 + length): the plant (PyBullet, the scenario's robot with the candidate's
``[plant]`` values, nothing randomised) is reset to the measured posture at t0 -- the head where
the motion capture saw it one candidate latency later, as a frame shows the pose of that long
ago -- with the rates of the measurements around t0; the servos take the recorded commands from
the physics step at or before each command's recorded ``sent`` time, as the wire delivers them
(Protocol 2.0: yaw joints in position mode on their sent goals, or velocity mode, pitch joints in
velocity mode); each tick's prediction is the joint angles at the tick and the head pose one
latency before it. Residuals are scaled: 1 mm of head position, and 0.01 rad of heading or joint
angle, count as 1.

Does not model: the state the measurements do not give (tyre deflections, wheel spin, servo
integrators: each window starts them at rest), the first instants' settling of the soft contacts.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from snake_hil.calibration.recording import Recording
from snake_hil.model.actuator import ActuatorMode
from snake_hil.model.geometry import FloatArray

#: how long a window's start posture rests on its wheels, held by the servos, before it is placed [s]
SETTLE_S = 0.15
#: residual scale of the head position [m] and of every angle [rad]
POSITION_SCALE = 1e-3
ANGLE_SCALE = 1e-2


@dataclass(frozen=True)
class Window:
    """One window of one recording: its start and the ticks it predicts."""

    recording: int
    start: float
    length: float


def windows_of(recordings: list[Recording], length: float, skip: float = 3.0) -> list[Window]:
    """Back-to-back windows of ``length`` [s] in every recording, after its first ``skip`` seconds."""
    out = []
    for index, recording in enumerate(recordings):
        t = recording.t
        start = float(t[0]) + skip
        while start + length <= float(t[-1]) - STATE_FIT_SPAN + 1e-9:
            out.append(Window(index, start, length))
            start += length
    return out


#: the measured state at a window's start: a quadratic fitted to the measurements this far either
#: side of it [s] (a single noisy or quantised sample would start the window off by its noise, and
#: its rate by the noise over one tick)
STATE_FIT_SPAN = 0.2


def _state_at(t: FloatArray, values: FloatArray, at: float) -> tuple[FloatArray, FloatArray]:
    """(value, rate) of every column at ``at``, from a quadratic least-squares fit of the rows within
    :data:`STATE_FIT_SPAN` of it."""
    near = np.flatnonzero(np.abs(t - at) <= STATE_FIT_SPAN + 1e-9)
    x = t[near] - at
    basis = np.stack([np.ones_like(x), x, x * x], axis=1)
    coefficients, *_ = np.linalg.lstsq(basis, values[near], rcond=None)
    return coefficients[0], coefficients[1]


def _unwrapped(w: FloatArray) -> FloatArray:
    out = w.copy()
    out[:, 2] = np.unwrap(w[:, 2])
    return out


class WindowPredictor:
    """Predicts windows of recordings on candidate plants (one PyBullet client per plant built)."""

    def __init__(self, recordings: list[Recording]) -> None:
        self.recordings = recordings
        self._w = [_unwrapped(r.w) for r in recordings]

    def physics_for(self, recording: Recording, values: dict[str, float]) -> Any:
        """The recording's [plant] with the candidate's values."""
        changes: dict[str, Any] = dict(values)
        return dataclasses.replace(recording.scenario.plant, **changes)

    def predict(self, windows: list[Window],
                values: dict[str, float]) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
        """For each window: (tick times, predicted rows, measured rows) on the plant with ``values``
        (one plant per recording, reset for each window); a row is (x_h, y_h, theta_h, phi_1..,
        psi_1..)."""
        from snake_hil.sim.world import plant_for

        out: list[tuple[FloatArray, FloatArray, FloatArray]] = []
        plants: dict[int, Any] = {}
        try:
            for window in windows:
                recording = self.recordings[window.recording]
                physics = self.physics_for(recording, values)
                if window.recording not in plants:
                    candidate = recording.scenario.replace(plant=dataclasses.asdict(physics),
                                                           randomize={"enabled": False})
                    plants[window.recording] = plant_for(candidate)
                out.append(self._shoot(plants[window.recording], recording, self._w[window.recording], window,
                                       physics))
        finally:
            for plant in plants.values():
                plant.close()
        return out

    def _shoot(self, plant: Any, recording: Recording, w: FloatArray, window: Window,
               physics: Any) -> tuple[FloatArray, FloatArray, FloatArray]:
        pb, cid = plant._pb, plant.client
        n = recording.n
        t = recording.t
        latency = physics.mocap_latency
        t0, t1 = window.start, window.start + window.length
        h = float(np.median(np.diff(t)))
        pose0, pose_rate = _state_at(t, w, t0 + latency)
        angles = np.hstack([recording.phi, recording.psi])
        angles0, rates0 = _state_at(t, angles, t0)
        bank = plant.servos
        # the posture at rest on its wheels (the measurements do not say the head's height, roll or
        # pitch): held by the servos at the measured angles, then moved in the plane to the measured pose
        plant.reset(np.concatenate([pose0, angles0[: n - 1]]), angles0[n - 1:])
        bank.set_mode(slice(None), ActuatorMode.POSITION)
        bank.set_torque(slice(None), True)
        bank.goal_position[:] = angles0
        plant.advance(SETTLE_S)
        com, orn = (np.asarray(v) for v in pb.getBasePositionAndOrientation(plant.body, physicsClientId=cid))
        tip, _ = plant.head_pose_3d()
        turn = pose0[2] - plant.head_pose()[2]
        c, s_ = math.cos(turn), math.sin(turn)
        rotation = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        target_tip = np.array([pose0[0], pose0[1], tip[2]])
        new_com = target_tip + rotation @ (com - tip)
        new_orn = _quaternion_product((0.0, 0.0, math.sin(turn / 2), math.cos(turn / 2)), orn)
        pb.resetBasePositionAndOrientation(plant.body, new_com.tolist(), list(new_orn), physicsClientId=cid)
        # the head link's velocity: its tip's, carried to its centre of mass
        omega = np.array([0.0, 0.0, pose_rate[2]])
        linear = np.array([pose_rate[0], pose_rate[1], 0.0]) + np.cross(omega, new_com - target_tip)
        pb.resetBaseVelocity(plant.body, linear.tolist(), omega.tolist(), physicsClientId=cid)
        settled = bank.position.copy()
        for j, angle, rate in zip(plant._actuated, settled, rates0, strict=True):
            pb.resetJointState(plant.body, j, float(angle), float(rate), physicsClientId=cid)
        if plant._tyres is not None:
            plant._tyres.deflection[:] = 0.0
        bank.observe(settled, rates0, np.zeros(len(angles0)))
        plant.time = t0
        plant._pose_history.clear()
        plant.keep_pose_history(latency + 3 * h)
        yaw_by_position = recording.scenario.run.yaw_command == "position"
        bank.set_mode(slice(0, n - 1), ActuatorMode.POSITION if yaw_by_position else ActuatorMode.VELOCITY)
        bank.set_mode(slice(n - 1, None), ActuatorMode.VELOCITY)
        bank.set_torque(slice(None), True)
        dt = plant.physics.time_step
        sent, command_t = recording.sent, recording.command_t
        # the command in force at t0: the last one sent before its step
        k = int(np.searchsorted(sent, t0 + 1e-9, side="right")) - 1
        if k >= 0:
            self._command(bank, recording, k, yaw_by_position, n)
        ticks = np.flatnonzero((t > t0 + 1e-9) & (t < t1 - 1e-9))
        predicted = np.zeros((len(ticks), 3 + 2 * (n - 1)))
        k = int(np.searchsorted(command_t, t0 + 1e-9, side="left"))  # the first tick's own command
        row = 0
        for tick in ticks:
            # the tick's commands from the one at t0: each from the step at or before it left
            while k < len(sent) and command_t[k] < t[tick] - 1e-9:
                steps = math.floor((sent[k] - plant.time) / dt + 1e-9)
                if steps > 0:
                    plant.advance(steps * dt)
                self._command(bank, recording, k, yaw_by_position, n)
                k += 1
            steps = round((t[tick] - plant.time) / dt)
            if steps > 0:  # behind the tick: the read samples at the tick (a late tick: later)
                plant.advance(steps * dt)
            tip3, quaternion = plant.head_pose_3d_at(plant.time - latency)
            heading = math.atan2(2 * (quaternion[3] * quaternion[2] + quaternion[0] * quaternion[1]),
                                 1 - 2 * (quaternion[1] ** 2 + quaternion[2] ** 2))
            predicted[row, :3] = (tip3[0], tip3[1], heading)
            predicted[row, 3:] = bank.position
            row += 1
        ticks, predicted = ticks[:row], predicted[:row]
        measured = np.hstack([w[ticks], angles[ticks]])
        predicted[:, 2] = measured[:, 2] + np.angle(np.exp(1j * (predicted[:, 2] - measured[:, 2])))
        return t[ticks], predicted, measured

    @staticmethod
    def _command(bank: Any, recording: Recording, k: int, yaw_by_position: bool, n: int) -> None:
        if yaw_by_position:
            bank.set_goal_position(slice(0, n - 1), recording.yaw_goal[k])
        else:
            bank.set_goal_velocity(slice(0, n - 1), recording.yaw_rate[k])
        bank.set_goal_velocity(slice(n - 1, None), recording.pitch_rate[k])

    def residuals(self, windows: list[Window], values: dict[str, float]) -> list[FloatArray]:
        """Each window's scaled residuals, flattened (ticks x (x, y, theta, phi.., psi..))."""
        return [scaled(predicted - measured) for _, predicted, measured in self.predict(windows, values)]


def _quaternion_product(a: tuple[float, ...] | FloatArray, b: tuple[float, ...] | FloatArray) -> FloatArray:
    """a * b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def scaled(difference: FloatArray) -> FloatArray:
    """Residual rows in units of the scales (position / 1 mm, angles / 0.01 rad), flattened."""
    scale = np.full(difference.shape[1], ANGLE_SCALE)
    scale[:2] = POSITION_SCALE
    out: FloatArray = (difference / scale).ravel()
    return out
