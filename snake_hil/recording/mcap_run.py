"""``run.mcap``: one run in one file for Foxglove -- the robot in 3D, what the controller saw and
decided, what the plant really did, its events, and the Dynamixel packets beside the motion.

Written with the ``mcap`` library; the robot, the paths and the log use Foxglove's own schemas
(protobuf, from ``foxglove-sdk``), the rest is JSON with a JSON schema. Topics:

==========================  ====================  =================================================
``/tf``                     foxglove.FrameTransforms  per tick: world -> link1, then every yaw (phi) and
                                                  pitch (psi) joint of the URDF (its links move with
                                                  them). With a plant in the process (lockstep,
                                                  direct) the plant's truth: the head's frame in 3D
                                                  and the true joint angles, plus world ->
                                                  ``head_measured``, the pose the controller saw.
                                                  Otherwise the measured state, the head at the
                                                  wheels' axle height
``/tf_static``              foxglove.FrameTransforms  the wheels' joints, once (at 0: not measured)
``/scene/reference``        foxglove.SceneUpdate  the reference path, once
``/scene/head_path``        foxglove.SceneUpdate  the head's path so far, every :data:`PATH_EVERY` s
``/scene/tracked_points``   foxglove.SceneUpdate  the tracked points, every :data:`SCENE_DECIMATION`
                                                  ticks (each picture on a topic of its own: a
                                                  viewer that seeks shows the last of each)
``/tracking``               JSON                  per tick: w, w_d, phi, psi, f_i, sigma, grounded
                                                  links, d, k; with a plant in the process
                                                  ``plant``: the head's true position, and per
                                                  wheeled link its wheel load, sideways (slip) and
                                                  forward speed and floor contact, as in
                                                  ``plant.csv``
``/log``                    foxglove.Log          every event of ``events.jsonl`` (faults, mode
                                                  switches, safe stops), its level by kind
``/dynamixel/packets``      JSON                  every instruction and status packet, decoded
                                                  (:mod:`snake_hil.recording.packets`, register names
                                                  by each servo's model), one message per control
                                                  tick with the tick's packets in order; the first
                                                  at t = 0 has the start-up's (the model check)
``/can/frames``             JSON                  every CAN frame of a CANopen chain, decoded (NMT,
                                                  SYNC, EMCY, SDO by the EDS's objects, PDOs by the
                                                  mapping the chain configured, heartbeats:
                                                  :mod:`snake_hil.recording.can_frames`), one message
                                                  per control tick; the first has the set-up's
``/robot_description``      JSON                  the URDF once (``data``), for the 3D panel's URDF
                                                  layer; it is also an attachment
==========================  ====================  =================================================

Message times are the run's time t from the wall-clock time the run started (a lockstep run's
ticks are as far apart as their control period, however fast it ran); the packets of a tick carry
its time (:meth:`RunRecording.at`). What it costs (``benchmarks/lockstep.py``) decided how it is
written: a tick's packets go in one message, each distinct packet is decoded once, the per-tick
numbers are formatted by one format string, and ``/tf`` is laid out once and filled in
(:mod:`snake_hil.recording.frames`). A run hands its ticks to a recorder process that runs this
class (:mod:`snake_hil.recording.recorder`), unless it cannot start. Not recorded here: the CAN
frames (in ``bus.asc``/``bus.blf``); the plant's truth of a real-time HIL run (its plant is another
process: ``plant.csv``).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import time
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from operator import itemgetter
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np

from snake_hil.model.geometry import ChainGeometry, ChainPose, FloatArray
from snake_hil.recording.can_frames import CAN_FRAME_SCHEMA, CanFrameStream
from snake_hil.recording.frames import FrameTransformsEncoder
from snake_hil.recording.packets import PacketStream
from snake_hil.runs import json_safe
from snake_hil.wire.canopen.describe import FrameLayout
from snake_hil.wire.dynamixel.control_table import ModelSpec

__all__ = ["MEASURED_HEAD", "PATH_EVERY", "RECORDING_NAME", "PlantTruth", "RunRecording", "read_can_frames",
           "read_packets", "take_pieces"]

RECORDING_NAME = "run.mcap"
#: how often the head's path so far is drawn again [s of run time]
PATH_EVERY = 1.0
#: a chunk of messages is compressed and written once it holds this many bytes: a recorder killed
#: outright loses the chunk it was filling, about 0.4 s of a lockstep n = 6 run (mcap's default,
#: 1 MiB, lost about 3 s); the rest of the file is readable by mcap's stream reader
CHUNK_BYTES = 128 * 1024
#: the head's path keeps one point per this many ticks
PATH_DECIMATION = 5
#: the tracked points are drawn every this many ticks (the robot itself, on /tf, every tick)
SCENE_DECIMATION = 5
#: the frame of the measured head pose on /tf when the robot's frames are the plant's truth
MEASURED_HEAD = "head_measured"
#: a port piece's direction and bytes
_DIRECTION, _PIECE = itemgetter(0), itemgetter(1)


class PlantTruth(NamedTuple):
    """What a simulated robot really did at a tick (its ground truth, as in ``plant.csv``): given
    to :meth:`RunRecording.tick` by the run modes that have a plant in the process. Per wheeled
    link 2..n: ``load`` on its two wheels [N], ``slip`` its larger sideways speed at a wheel
    contact [m/s], ``forward`` its mean wheel speed [m/s], ``touching`` the floor."""

    head_position: FloatArray  # the head link's frame (the tip) in the world [m], (3,)
    head_orientation: FloatArray  # its quaternion (x, y, z, w)
    phi: FloatArray  # true yaw angles [rad], (n-1,)
    psi: FloatArray  # true pitch angles of links 2..n [rad], (n-1,)
    load: FloatArray
    slip: FloatArray
    forward: FloatArray
    touching: Sequence[bool]


_TRACKING_SCHEMA = {
    "type": "object",
    "title": "snake_hil.Tracking",
    "properties": {
        "t": {"type": "number"}, "w": {"type": "array"}, "w_d": {"type": "array"}, "phi": {"type": "array"},
        "psi": {"type": "array"}, "f": {"type": "array"}, "sigma": {"type": "integer"},
        "grounded": {"type": "array"}, "d": {"type": "number"}, "k": {"type": "number"},
        "plant": {"type": "object", "description": "the plant's truth (lockstep, direct)",
                  "properties": {"head": {"type": "array"}, "load": {"type": "array"}, "slip": {"type": "array"},
                                 "forward": {"type": "array"}, "touching": {"type": "array"}}},
    },
}
_PACKET = {
    "type": "object",
    "properties": {
        "direction": {"type": "string", "enum": ["tx", "rx"]},
        "protocol": {"type": "integer"}, "id": {"type": "integer"}, "kind": {"type": "string"},
        "bytes": {"type": "string"}, "address": {"type": "integer"}, "register": {"type": "string"},
        "length": {"type": "integer"}, "error": {"type": "integer"},
    },
}
_PACKET_SCHEMA = {
    "type": "object",
    "title": "snake_hil.DynamixelPackets",
    "properties": {"t": {"type": "number"}, "packets": {"type": "array", "items": _PACKET}},
}
_DESCRIPTION_SCHEMA = {"type": "object", "title": "snake_hil.RobotDescription",
                       "properties": {"data": {"type": "string", "description": "the robot's URDF"}}}
_JSON_TOPICS = {"/tracking": _TRACKING_SCHEMA, "/dynamixel/packets": _PACKET_SCHEMA, "/can/frames": CAN_FRAME_SCHEMA,
                "/robot_description": _DESCRIPTION_SCHEMA}
#: events worth a warning or an error in the log panel; the rest are info
_WARNINGS = ("fault_detected", "deadline_miss", "start_posture_mismatch", "fault_injected")
_ERRORS = ("safe_stop", "safe_stop_incomplete", "run_stopped")


def _wheel_radius(urdf: str | None) -> float:
    """The radius of the URDF's wheels (the height of the links' frames over the floor), 0 without one."""
    if urdf is None:
        return 0.0
    try:
        root = ET.fromstring(urdf)
    except ET.ParseError:
        return 0.0
    for link in root.iter("link"):
        if link.get("name", "").startswith("wheel"):
            for shape in link.iterfind(".//geometry/*"):  # a cylinder or a sphere
                with contextlib.suppress(TypeError, ValueError):
                    return float(shape.get("radius"))  # type: ignore[arg-type]
    return 0.0


def _float(value: Any) -> float | None:
    number = float(value)
    return number if math.isfinite(number) else None


def _floats(values: Any) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in np.asarray(values, dtype=float).tolist()]


class RunRecording:
    """Writes ``run.mcap`` of one run: :meth:`at` and :meth:`tick` every control tick, :meth:`event`
    as they happen, the port's bytes appended to :attr:`pieces` by a tap (``pieces.append`` is the
    sink: no Python call per read), :meth:`close` at the end (the file is valid only once closed; a
    killed process leaves a file the MCAP tools can recover up to its last chunk)."""

    def __init__(self, path: str | Path, geom: ChainGeometry, urdf: str | None = None,
                 reference_xy: FloatArray | None = None, protocol: int = 2, start_ns: int | None = None,
                 models: Mapping[int, ModelSpec] | None = None, can_layout: FrameLayout | None = None) -> None:
        """``models``: the chain's servo ID -> model, for the packets' register names; ``can_layout``:
        a CANopen chain's PDO mapping and EDS (its frames are then what :attr:`pieces` gets)."""
        import foxglove.messages as fox
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        self.geom = geom
        self._fox = fox
        self._start_ns = time.time_ns() if start_ns is None else start_ns
        created = not self.path.exists()
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - held for the run, closed by close()
        try:
            self._start(fox, Writer, CompressionType, urdf, reference_xy, protocol, models, can_layout)
        except BaseException:
            self._file.close()
            if created and self.path.is_file():  # never a device or a file that was there before
                self.path.unlink(missing_ok=True)
            raise

    def _start(self, fox: Any, writer: Any, compression: Any, urdf: str | None, reference_xy: FloatArray | None,
               protocol: int, models: Mapping[int, ModelSpec] | None, can_layout: FrameLayout | None) -> None:
        geom = self.geom
        self._writer = writer(self._file, compression=compression.ZSTD, chunk_size=CHUNK_BYTES)
        self._writer.start(profile="", library="snake_hil")
        self._channels: dict[str, int] = {}
        self._sequence = 0
        schema_ids: dict[str, int] = {}
        for topic, schema in (("/tf", fox.FrameTransforms), ("/tf_static", fox.FrameTransforms),
                              ("/scene/reference", fox.SceneUpdate), ("/scene/head_path", fox.SceneUpdate),
                              ("/scene/tracked_points", fox.SceneUpdate), ("/log", fox.Log)):
            proto = schema.get_schema()
            if proto.name not in schema_ids:
                schema_ids[proto.name] = self._writer.register_schema(proto.name, proto.encoding, proto.data)
            self._channels[topic] = self._writer.register_channel(topic, "protobuf", schema_ids[proto.name])
        for topic in ("/tracking", "/robot_description"):
            self._json_channel(topic)
        self.t = 0.0
        self._closed = False
        if urdf is not None:  # an attachment, and a message for the 3D panel's URDF layer (source: topic)
            self._writer.add_attachment(self._start_ns, self._start_ns, f"snake{geom.n}.urdf", "application/xml",
                                        urdf.encode("utf-8"))
            self._write_json("/robot_description", {"data": urdf}, 0.0)
        self._packets = PacketStream(protocol, models)
        self._can_frames = None if can_layout is None else CanFrameStream(can_layout)
        self._joint_list = self._joints()
        moving = [joint for joint in self._joint_list if joint[4] != 0]
        turned = [(parent, child, origin, axis) for parent, child, origin, axis, _ in moving]
        self._tf = FrameTransformsEncoder(["link1"], turned)  # the measured state
        self._tf_truth = FrameTransformsEncoder(["link1", MEASURED_HEAD], turned)  # the plant's, and the measured head
        self._axle_height = _wheel_radius(urdf)
        # where each moving joint's angle is in (phi, psi) put end to end
        self._angle_index = np.array([k - 1 if k > 0 else self.geom.n - 1 + (-k - 1) for *_, k in moving],
                                     dtype=np.intp)
        #: the port's pieces of bytes since the last tick's message, (direction, data) in order (the
        #: SDK reads a reply in pieces: each direction's run of pieces is put together at the flush);
        #: on a CAN bus, one piece per frame (appended from the bus's receiving thread too)
        self.pieces: list[tuple[str, bytes]] = []
        self._head_path: list[tuple[float, float]] = []
        self._next_path = 0.0
        self._ticks = 0
        self._tracking_formats: dict[tuple[int | bool, ...], str] = {}
        if reference_xy is not None and len(reference_xy):
            self._write_proto("/scene/reference",
                              self._scene([self._line("reference", reference_xy, (0.3, 0.3, 0.3, 1.0))]))

    # --- low level ------------------------------------------------------------------------------
    def _stamp(self, t: float) -> int:
        return self._start_ns + round(t * 1e9)

    def _timestamp(self, t: float) -> Any:
        ns = self._stamp(t)
        return self._fox.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def _json_channel(self, topic: str) -> int:
        """A JSON topic's channel, registered with its schema (:data:`_JSON_TOPICS`) on first use: a
        run without a Dynamixel chain has no /dynamixel/packets."""
        json_schema = _JSON_TOPICS[topic]
        schema_id = self._writer.register_schema(str(json_schema["title"]), "jsonschema",
                                                 json.dumps(json_schema).encode())
        channel: int = self._writer.register_channel(topic, "json", schema_id)
        self._channels[topic] = channel
        return channel

    def _write(self, topic: str, data: bytes, t: float) -> None:
        if self._closed:
            return
        stamp = self._stamp(t)
        self._sequence += 1
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._json_channel(topic)
        self._writer.add_message(channel, stamp, data, stamp, self._sequence)

    def _write_proto(self, topic: str, message: Any) -> None:
        self._write(topic, message.encode(), self.t)

    def _write_json(self, topic: str, record: dict[str, Any], t: float) -> None:
        self._write(topic, json.dumps(json_safe(record), separators=(",", ":")).encode(), t)

    # --- the robot -------------------------------------------------------------------------------
    def _joints(self) -> list[tuple[str, str, tuple[float, float, float], str, int]]:
        """The generated URDF's joints (:mod:`snake_hil.sim.urdf`'s tree): parent, child, origin,
        axis, and which measured angle turns it (k: phi_k+1; -k: psi_k; 0: none, a wheel)."""
        g = self.geom
        joints: list[tuple[str, str, tuple[float, float, float], str, int]] = []
        parent = "link1"
        for i in range(2, g.n + 1):
            front, rear = f"link{i}", f"link{i}_rear"
            offset = -(g.link_length if parent == "link1" else g.l_b)
            joints.append((parent, front, (offset, 0.0, 0.0), "z", i - 1))
            joints.append((front, rear, (-g.l_f, 0.0, 0.0), "y", -(i - 1)))
            for side, y in (("left", g.l_w), ("right", -g.l_w)):
                joints.append((rear, f"wheel{i}_{side}", (0.0, y, 0.0), "y", 0))
            parent = rear
        return joints

    def _wheel_frames(self) -> Any:
        """The wheels' joints, at 0 (they are not measured)."""
        fox = self._fox
        stamp = self._timestamp(self.t)
        identity = fox.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
        return fox.FrameTransforms(transforms=[
            fox.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                               translation=fox.Vector3(x=origin[0], y=origin[1], z=origin[2]), rotation=identity)
            for parent, child, origin, _, angle_of in self._joint_list if angle_of == 0])

    def _frames(self, w: FloatArray, phi: FloatArray, psi: FloatArray, truth: PlantTruth | None) -> bytes:
        """world -> link1 and every yaw and pitch joint of the URDF (:mod:`~snake_hil.recording.frames`):
        the plant's truth when there is one (and the measured head pose as ``head_measured``), else
        the measured state with the head at the wheels' axle height."""
        theta = float(w[2])
        measured = (float(w[0]), float(w[1]), self._axle_height, 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta))
        if truth is None:
            angles = np.concatenate((phi, psi))[self._angle_index]
            return self._tf.encode(self._stamp(self.t), measured, angles)
        angles = np.concatenate((truth.phi, truth.psi))[self._angle_index]
        poses = np.concatenate((truth.head_position, truth.head_orientation, measured))
        return self._tf_truth.encode(self._stamp(self.t), poses, angles)

    def _line(self, entity: str, points: Sequence[Any] | FloatArray, rgba: tuple[float, float, float, float]) -> Any:
        fox = self._fox
        line = fox.LinePrimitive(type=fox.LinePrimitiveLineType.LineStrip, thickness=0.004, scale_invariant=False,
                                 pose=fox.Pose(position=fox.Vector3(x=0.0, y=0.0, z=0.0),
                                               orientation=fox.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                                 points=[fox.Point3(x=float(p[0]), y=float(p[1]), z=0.0) for p in points],
                                 color=fox.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]))
        return fox.SceneEntity(timestamp=self._timestamp(self.t), frame_id="world", id=entity, lines=[line])

    def _points(self, entity: str, points: FloatArray) -> Any:
        fox = self._fox
        spheres = [fox.SpherePrimitive(pose=fox.Pose(position=fox.Vector3(x=float(p[0]), y=float(p[1]), z=0.0),
                                                     orientation=fox.Quaternion(x=0, y=0, z=0, w=1)),
                                       size=fox.Vector3(x=0.012, y=0.012, z=0.012),
                                       color=fox.Color(r=0.9, g=0.6, b=0.1, a=1.0)) for p in points]
        return fox.SceneEntity(timestamp=self._timestamp(self.t), frame_id="world", id=entity, spheres=spheres)

    def _scene(self, entities: list[Any]) -> Any:
        return self._fox.SceneUpdate(entities=entities)

    # --- per tick, per event, per packet -----------------------------------------------------------
    def at(self, t: float) -> None:
        """A control tick starts at run time t: the last tick's packets go out as its message, and
        the packets from now on are stamped t."""
        self._flush_packets()
        self.t = t

    def tick(self, t: float, w: FloatArray, phi: FloatArray, psi: FloatArray, out: Any,
             truth: PlantTruth | None = None) -> None:
        """One control tick: the robot's frames, what the controller saw and decided, the paths."""
        self.t = t
        if self._ticks == 0:  # on a topic of their own: a viewer that seeks still finds them
            self._write_proto("/tf_static", self._wheel_frames())
        self._write("/tf", self._frames(w, phi, psi, truth), t)
        self._write("/tracking", self._tracking(t, w, phi, psi, out, truth), t)
        if self._ticks % PATH_DECIMATION == 0:
            self._head_path.append((float(w[0]), float(w[1])))
        if self._ticks % SCENE_DECIMATION == 0:
            points = ChainPose(self.geom, np.concatenate([w, phi])).anterior
            self._write_proto("/scene/tracked_points", self._scene([self._points("tracked_points", points)]))
        self._ticks += 1
        if t >= self._next_path and len(self._head_path) > 1:
            self._next_path = t + PATH_EVERY
            self._write_proto("/scene/head_path",
                              self._scene([self._line("head_path", self._head_path, (0.85, 0.3, 0.2, 1.0))]))

    def _tracking(self, t: float, w: FloatArray, phi: FloatArray, psi: FloatArray, out: Any,
                  truth: PlantTruth | None) -> bytes:
        """The /tracking message: what the controller saw and decided, and with a plant's truth
        its ``plant`` (the head's true position; per wheeled link its wheel load, sideways and
        forward speed and floor contact). The numbers are written like log.csv's (9 significant
        digits) by one format string for the tick's shape: JSON's own float formatting cost the
        run 1 % by itself, and one message a tick for both costs less than two. A value that is
        not finite is written as null."""
        grounded = getattr(out, "grounded", None)
        w_d = getattr(out, "w_d", None)
        arrays = [w, () if w_d is None else w_d, phi, psi, out.f, (out.d, out.k)]
        if truth is not None:
            arrays += [truth.head_position, truth.load, truth.slip, truth.forward]
        values = [float(v) for v in itertools.chain.from_iterable(arrays)]
        touching = () if truth is None else [1 if touch else 0 for touch in truth.touching]
        if not math.isfinite(sum(values)):
            record: dict[str, Any] = {
                "t": t, "w": _floats(w), "w_d": None if w_d is None else _floats(w_d), "phi": _floats(phi),
                "psi": _floats(psi), "f": _floats(out.f), "sigma": int(out.sigma),
                "grounded": None if grounded is None else [int(g) for g in grounded],
                "d": _float(out.d), "k": _float(out.k)}
            if truth is not None:
                record["plant"] = {"head": _floats(truth.head_position), "load": _floats(truth.load),
                                   "slip": _floats(truth.slip), "forward": _floats(truth.forward),
                                   "touching": touching}
            return json.dumps(json_safe(record), separators=(",", ":")).encode()
        shape = (*(len(array) for array in arrays), w_d is None)
        template = self._tracking_formats.get(shape)
        if template is None:
            template = self._tracking_format(shape)
        text = template % (float(t), *values[:sum(shape[:5])], int(out.sigma),
                           "null" if grounded is None else "[" + ",".join(str(int(g)) for g in grounded) + "]",
                           *values[sum(shape[:5]):], *touching)
        return text.encode()

    def _tracking_format(self, shape: tuple[int | bool, ...]) -> str:
        """The /tracking format for a shape: the arrays' lengths, then whether w_d is missing."""
        no_w_d = bool(shape[-1])

        def numbers(count: int) -> str:
            return "[" + ",".join(["%.9g"] * count) + "]"

        template = ('{"t":%r,"w":' + numbers(shape[0]) + ',"w_d":' + ("null" if no_w_d else numbers(shape[1]))
                    + ',"phi":' + numbers(shape[2]) + ',"psi":' + numbers(shape[3]) + ',"f":' + numbers(shape[4])
                    + ',"sigma":%d,"grounded":%s,"d":%.9g,"k":%.9g')
        if len(shape) > 7:  # with the plant's truth
            links = int(shape[7])
            template += (',"plant":{"head":' + numbers(3) + ',"load":' + numbers(links) + ',"slip":'
                         + numbers(links) + ',"forward":' + numbers(links) + ',"touching":['
                         + ",".join(["%d"] * links) + "]}")
        template += "}"
        self._tracking_formats[shape] = template
        return template

    def event(self, t: float, kind: str, data: dict[str, Any], encoded_fields: str | None = None) -> None:
        """An event of the run (the same as its ``events.jsonl`` line: ``encoded_fields`` from
        :func:`snake_hil.runs.encode_fields`, appended as they are) as a log message."""
        fox = self._fox
        level = (fox.LogLevel.Error if kind in _ERRORS else fox.LogLevel.Warning if kind in _WARNINGS
                 else fox.LogLevel.Info)
        text = json.dumps(json_safe(data), separators=(",", ":"), default=str)
        if encoded_fields:
            text = f"{text[:-1]}{', ' if len(text) > 2 else ''}{encoded_fields}}}"
        message = fox.Log(timestamp=self._timestamp(t), level=level, message=f"{kind} {text}", name="snake_hil")
        self._write("/log", message.encode(), t)

    def _flush_packets(self) -> None:
        """Decode the bytes since the last flush into packets: one message at the tick's time, if
        any packet completed. The packets' JSON objects are joined as they are (decoded once per
        distinct packet: :meth:`PacketStream.json_objects`)."""
        pending = take_pieces(self.pieces)
        if self._closed or not pending:
            return  # a port still tapped after the close: nothing grows
        stamp = json.dumps(round(self.t, 6))
        if self._can_frames is not None:
            texts = self._can_frames.json_objects(pending)
            self._write("/can/frames", f'{{"t":{stamp},"frames":[{",".join(texts)}]}}'.encode(), self.t)
            return
        texts = []
        for direction, run in itertools.groupby(pending, _DIRECTION):  # each direction's run of pieces, put together
            texts += self._packets.json_objects(direction, b"".join(map(_PIECE, run)))
        if texts:
            self._write("/dynamixel/packets", f'{{"t":{stamp},"packets":[{",".join(texts)}]}}'.encode(), self.t)

    def close(self) -> None:
        """The last packets, the summary and the index; the file is complete. Never raises twice."""
        if self._closed:
            return
        try:
            self._flush_packets()
        finally:
            self._closed = True
            self.pieces.clear()
            try:
                self._writer.finish()
            finally:
                self._file.close()


def take_pieces(pieces: list[tuple[str, bytes]]) -> list[tuple[str, bytes]]:
    """The pieces in ``pieces`` so far, taken out of it; one appended meanwhile (by another thread:
    a CAN bus's receiver) stays for the next take. ``pieces`` stays the same list: a tap holds its
    append."""
    count = len(pieces)
    taken = pieces[:count]
    del pieces[:count]
    return taken


def read_packets(path: str | Path, notes: list[str] | None = None) -> list[dict[str, Any]]:
    """The Dynamixel packets of a ``run.mcap``, in order. A file that is cut short (a killed
    recorder, a full disk) or damaged (a CRC that does not match) is read up to there, and
    ``notes`` says so; ValueError (one line naming the file) if nothing of it can be read."""
    return _read_listed(path, "/dynamixel/packets", "packets", notes)


def read_can_frames(path: str | Path, notes: list[str] | None = None) -> list[dict[str, Any]]:
    """The CAN frames of a ``run.mcap``, in order, each with its tick's time ``t``; a cut or
    damaged file as :func:`read_packets` reads it."""
    return _read_listed(path, "/can/frames", "frames", notes)


def _read_listed(path: str | Path, topic: str, key: str, notes: list[str] | None) -> list[dict[str, Any]]:
    """Every message of ``topic`` by the file's index (CRCs checked); where the index cannot be
    read, record by record from the start, up to the first record that cannot."""
    from mcap.reader import NonSeekingReader, SeekingReader

    path = Path(path)
    items: list[dict[str, Any]] = []
    try:
        with path.open("rb") as handle:
            for _, _, message in SeekingReader(handle, validate_crcs=True).iter_messages(topics=[topic]):
                record = json.loads(message.data)
                items += [{"t": record["t"], **item} for item in record[key]]
        return items
    except OSError as err:
        if not path.is_file():
            raise ValueError(f"{path}: cannot read it ({err.strerror or err})") from None
        complete_error: BaseException = err
    except Exception as err:  # the mcap reader raises what its parser meets on a cut or damaged file
        complete_error = err
    items = []
    records = 0
    stop: BaseException | None = None
    try:
        with path.open("rb") as handle:
            reader = NonSeekingReader(handle, validate_crcs=True)
            for _, channel, message in reader.iter_messages(log_time_order=False):
                records += 1
                if channel.topic == topic:
                    record = json.loads(message.data)
                    items += [{"t": record["t"], **item} for item in record[key]]
    except Exception as err:
        stop = err
    if records == 0:
        raise ValueError(f"{path}: not a readable MCAP recording ({_why(stop or complete_error)})") from None
    if notes is not None:
        notes.append(f"{path}: the recording is incomplete or damaged ({_why(stop or complete_error)}): read up to "
                     f"there, {records} messages")
    return items


def _why(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__
