"""The hand-laid /tf message decodes to the FrameTransforms foxglove-sdk builds from the same
transforms (its own schema, read by protobuf): long robots, long names, every timestamp length."""

from __future__ import annotations

import math
import random

import pytest

from snake_hil.recording.frames import FrameTransformsEncoder


@pytest.fixture(scope="module")
def frame_transforms() -> type:
    import foxglove.messages as fox
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    schema = fox.FrameTransforms.get_schema()
    pool = descriptor_pool.DescriptorPool()
    for file in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _foxglove(roots: list[str], joints: list, ns: int, poses: list[list[float]], angles: list[float]) -> bytes:
    import foxglove.messages as fox

    stamp = fox.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)
    transforms = [fox.FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id=root,
                                     translation=fox.Vector3(x=p[0], y=p[1], z=p[2]),
                                     rotation=fox.Quaternion(x=p[3], y=p[4], z=p[5], w=p[6]))
                  for root, p in zip(roots, poses, strict=True)]
    for (parent, child, origin, axis), angle in zip(joints, angles, strict=True):
        s, c = math.sin(0.5 * angle), math.cos(0.5 * angle)
        rotation = fox.Quaternion(x=0.0, y=s, z=0.0, w=c) if axis == "y" else fox.Quaternion(x=0.0, y=0.0, z=s, w=c)
        transforms.append(fox.FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                                             translation=fox.Vector3(x=origin[0], y=origin[1], z=origin[2]),
                                             rotation=rotation))
    return bytes(fox.FrameTransforms(transforms=transforms).encode())


@pytest.mark.parametrize("links", [2, 6, 16])
def test_the_message_is_foxglove_sdks(frame_transforms: type, links: int) -> None:
    rng = random.Random(links)
    joints = []
    for i in range(2, links + 1):
        joints.append((f"link{i - 1}_rear" if i > 2 else "link1", f"link{i}", (-0.09, 0.0, 0.0), "z"))
        joints.append((f"link{i}", f"link{i}_rear" + "_x" * (60 if i == links else 0), (-0.05, 0.0, 0.0), "y"))
    roots = ["link1", "head_measured"]
    encoder = FrameTransformsEncoder(roots, joints)
    stamps = [0, 5, 999_999_999, 1_000_000_000, 1_234_567_890_123, 2**40 + 17, 1_797_528_954_652_500_665]
    for ns in stamps:  # every length of the timestamp's encoding, zero fields included
        poses = [[rng.uniform(-3, 3), rng.uniform(-3, 3), 0.025, 0.0, 0.0, 0.6, 0.8], [0.0] * 6 + [1.0]]
        angles = [0.0 if k % 3 == 0 else rng.uniform(-2, 2) for k in range(len(joints))]
        ours = frame_transforms.FromString(encoder.encode(ns, poses, angles))
        theirs = frame_transforms.FromString(_foxglove(roots, joints, ns, poses, angles))
        assert ours == theirs, ns
        assert len(ours.transforms) == 2 + 2 * (links - 1)


def test_wrong_counts_are_refused() -> None:
    encoder = FrameTransformsEncoder(["link1"], [("link1", "link2", (-0.1, 0.0, 0.0), "z")])
    with pytest.raises(ValueError, match="1 poses of 7 numbers and 1 joint angles expected, got 7 numbers and 2"):
        encoder.encode(0, [0.0] * 7, [0.1, 0.2])
