"""What the CAN frames of a run say, for people: the frames a CANopen chain sent and received, as
JSON objects for ``run.mcap``'s ``/can/frames``. Pure.

Each frame comes as (direction, :func:`~snake_hil.wire.canopen.describe.pack_frame` bytes) from the
chain's trace (the same frames as ``bus.asc``, from the bus's opening on) and is described by
:func:`~snake_hil.wire.canopen.describe.describe_frame`, with the chain's PDO mapping and its EDS. A
run repeats most of its frames (SYNC, heartbeats, a drive at rest): each distinct frame is decoded
once and its text kept.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from snake_hil.runs import json_safe
from snake_hil.wire.canopen.describe import FrameLayout, describe_frame, unpack_frame
from snake_hil.wire.canopen.dictionary import EdsError, ObjectDictionary, load_eds

__all__ = ["CAN_FRAME_SCHEMA", "CanFrameStream"]

#: distinct frames kept decoded (a run's set of distinct frames is small; a noisy bus is not kept)
_KEPT = 50_000

CAN_FRAME_SCHEMA: dict[str, Any] = {
    "type": "object",
    "title": "snake_hil.CanFrames",
    "properties": {"t": {"type": "number"}, "frames": {"type": "array", "items": {
        "type": "object",
        "properties": {
            "direction": {"type": "string", "enum": ["tx", "rx"]},
            "cob_id": {"type": "integer"}, "kind": {"type": "string"}, "node": {"type": ["integer", "null"]},
            "bytes": {"type": "string"},
        },
    }}},
}


class CanFrameStream:
    """Frames in, their JSON objects' texts out (see the module's docstring)."""

    def __init__(self, layout: FrameLayout | None = None) -> None:
        self.layout = layout or FrameLayout()
        try:
            self.dictionary: ObjectDictionary | None = load_eds(1, self.layout.eds)
        except EdsError:
            self.dictionary = None  # frames are still shown, objects by their index
        self._texts: dict[tuple[str, bytes], str] = {}

    def describe(self, direction: str, packed: bytes) -> dict[str, Any]:
        """One frame as a dictionary: direction, COB-ID, kind, node, bytes, then its fields."""
        frame = unpack_frame(packed)
        kind, node, fields = describe_frame(frame, self.dictionary, self.layout)
        return {"direction": direction, "cob_id": frame.arbitration_id, "kind": kind, "node": node,
                "bytes": frame.data.hex(" "), **fields}

    def json_objects(self, pieces: Sequence[tuple[str, bytes]]) -> list[str]:
        """Each frame's JSON object's text, in order (a frame seen before is not decoded again)."""
        texts = self._texts
        out = []
        for piece in pieces:
            text = texts.get(piece)
            if text is None:
                try:
                    record = self.describe(*piece)
                except ValueError as err:  # a piece that is not a frame: shown, never a failure
                    record = {"direction": piece[0], "kind": "unreadable", "error": str(err)}
                text = json.dumps(json_safe(record), separators=(",", ":"))
                if len(texts) < _KEPT:
                    texts[piece] = text
            out.append(text)
        return out
