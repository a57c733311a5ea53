"""The robot's frames of one tick as a Foxglove ``FrameTransforms`` message, in protobuf's wire
format written directly: what ``/tf`` carries every tick. Pure.

foxglove-sdk's message objects cost ~30 us a tick to build for an 8-link robot (45 objects); here
the message is laid out once (frame names, joint origins) and each tick fills in its timestamps
and rotations by index. It decodes to the message foxglove-sdk builds from the same transforms
(a test compares them with foxglove's own schema).

Field numbers (foxglove's ``FrameTransform.proto``): FrameTransforms.transforms = 1;
FrameTransform: timestamp = 1, parent_frame_id = 2, child_frame_id = 3, translation = 4,
rotation = 5; Timestamp: sec = 1, nsec = 2; Vector3: x, y, z = 1-3; Quaternion: x, y, z, w = 1-4.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

__all__ = ["FrameTransformsEncoder", "Joint"]

_DOUBLE = struct.Struct("<d").pack
#: (parent frame, child frame, origin (x, y, z) in the parent, axis "y" or "z")
Joint = tuple[str, str, tuple[float, float, float], str]


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (field numbers below 16)."""
    length = len(payload)
    if length < 0x80:
        return bytes((number << 3 | 2, length)) + payload
    return bytes((number << 3 | 2,)) + _varint(length) + payload


def _doubles(values: Sequence[float]) -> bytes:
    """Fields 1, 2, ... of doubles, the zeros left out (proto3's defaults)."""
    return b"".join(bytes((number << 3 | 1,)) + _DOUBLE(value)
                    for number, value in enumerate(values, start=1) if value != 0.0)


def _timestamp(ns: int) -> bytes:
    sec, nsec = divmod(ns, 1_000_000_000)
    return (b"\x08" + _varint(sec) if sec else b"") + (b"\x10" + _varint(nsec) if nsec else b"")


class FrameTransformsEncoder:
    """``encode(ns, poses, angles)``: each of ``roots`` (frames under ``world``) at its pose (x, y, z
    and a quaternion x, y, z, w), then each joint turned by its angle about its axis, all stamped
    ``ns``.

    The message is laid out once per length of the timestamp's encoding, with every double
    present (zeros too); each tick fills the timestamps and the doubles in by index. Its bytes
    differ from foxglove-sdk's only by the zeros it writes out: both decode to the same message."""

    def __init__(self, roots: Sequence[str], joints: Sequence[Joint]) -> None:
        self._roots = [_field(2, b"world") + _field(3, root.encode()) for root in roots]
        self._static = [(_field(2, parent.encode()) + _field(3, child.encode()) + _field(4, _doubles(origin)),
                         axis == "y") for parent, child, origin, axis in joints]
        count = len(self._static)
        self.joints = count
        # the doubles of a message in order: each root's translation and quaternion, then each
        # joint's quaternion (x, y, z, w: sin and cos of the half angle, at y or z by the axis)
        free = 7 * len(roots)
        about_y = np.array([about for _, about in self._static], dtype=bool)
        self._sin_at = free + 4 * np.arange(count) + np.where(about_y, 1, 2)
        self._cos_at = free + 4 * np.arange(count) + 3
        self._free = free
        self._doubles = np.zeros(free + 4 * count)
        self._layouts: dict[int, tuple[npt.NDArray[np.uint8], npt.NDArray[np.intp], npt.NDArray[np.intp]]] = {}

    def _layout(self, stamp_length: int) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.intp], npt.NDArray[np.intp]]:
        """(the message with zeros, where the timestamps' bytes go, where the doubles' bytes go)."""
        message = bytearray()
        stamp_at: list[int] = []
        double_at: list[int] = []
        placeholder = b"".join(bytes((number << 3 | 1,)) + bytes(8) for number in range(1, 5))  # 4 doubles

        def transform(static: bytes, translation: bool) -> None:
            """One transform; the places of its timestamp's bytes and of its doubles' bytes kept."""
            stamp = _field(1, bytes(stamp_length))
            moved = _field(4, placeholder[:27]) if translation else b""  # x, y, z
            body = stamp + static + moved + _field(5, placeholder)
            head = _field(1, body)[:-len(body)]
            start = len(message) + len(head)
            stamp_at.extend(range(start + len(stamp) - stamp_length, start + len(stamp)))
            fields = []
            if translation:
                fields += [start + len(stamp) + len(static) + 2 + 9 * k for k in range(3)]
            rotation = start + len(body) - 36
            fields += [rotation + 9 * k for k in range(4)]
            double_at.extend(at + 1 + byte for at in fields for byte in range(8))
            message.extend(head + body)

        for root in self._roots:
            transform(root, True)
        for static, _ in self._static:
            transform(static, False)
        layout = (np.frombuffer(bytes(message), dtype=np.uint8).copy(), np.array(stamp_at, dtype=np.intp),
                  np.array(double_at, dtype=np.intp))
        self._layouts[stamp_length] = layout
        return layout

    def encode(self, ns: int, poses: npt.ArrayLike, angles: npt.ArrayLike) -> bytes:
        """``poses``: one row (x, y, z, qx, qy, qz, qw) per root; ``angles``: one per joint [rad]."""
        halves = 0.5 * np.asarray(angles, dtype=float)
        free = np.asarray(poses, dtype=float).ravel()
        if halves.shape != (self.joints,) or free.shape != (self._free,):
            raise ValueError(f"{self._free // 7} poses of 7 numbers and {self.joints} joint angles expected, "
                             f"got {free.size} numbers and {halves.size} angles")
        stamp = _timestamp(ns)
        layout = self._layouts.get(len(stamp)) or self._layout(len(stamp))
        message, stamp_at, double_at = layout
        values = self._doubles
        values[:self._free] = free
        values[self._sin_at] = np.sin(halves)
        values[self._cos_at] = np.cos(halves)
        out = message.copy()
        out[double_at] = values.astype("<f8", copy=False).view(np.uint8)
        if stamp:
            out[stamp_at] = np.frombuffer(stamp * (len(self._roots) + self.joints), dtype=np.uint8)
        return out.tobytes()
