"""`placerec.v1.Frame` <-> `service.frames.FrameInput`, both ways (server and clients build the same frames).

Empty proto fields mean "not sent" (proto3 has no null for bytes and repeated fields): an empty ``color``
is no colour image, an empty ``pose`` is no pose. Fields proto3 marks ``optional`` (depth_scale,
timestamp) are unset when absent, so an explicit 0 still reaches validation and is refused there.
"""

from __future__ import annotations

from proto.placerec.v1 import placerec_pb2 as pb
from service.frames import FrameInput

_DEFAULT_DEPTH_SCALE = FrameInput().depth_scale


def frame_from_proto(message: pb.Frame) -> FrameInput:
    """A received Frame as the transport-neutral FrameInput (nothing is decoded or validated here)."""
    points = message.points if message.HasField("points") else None
    image_size = None
    if points is not None and (points.image_width or points.image_height):
        image_size = (int(points.image_width), int(points.image_height))
    intrinsics = None
    if message.HasField("intrinsics"):
        k = message.intrinsics
        intrinsics = (k.fx, k.fy, k.cx, k.cy)
    return FrameInput(
        frame_id=message.frame_id or None,
        color=message.color or None,
        depth=message.depth or None,
        depth_scale=message.depth_scale if message.HasField("depth_scale") else _DEFAULT_DEPTH_SCALE,
        intrinsics=intrinsics,
        pose=tuple(message.pose) if len(message.pose) else None,
        timestamp=message.timestamp if message.HasField("timestamp") else None,
        points_xyz=None if points is None else bytes(points.xyz),
        points_rgb=None if points is None or not points.rgb else bytes(points.rgb),
        points_normals=None if points is None or not points.normals else bytes(points.normals),
        image_size=image_size,
    )


def frame_to_proto(frame: FrameInput) -> pb.Frame:
    """A FrameInput as the Frame message a client sends."""
    message = pb.Frame(frame_id=frame.frame_id or "", depth_scale=frame.depth_scale)
    if frame.color is not None:
        message.color = frame.color
    if frame.depth is not None:
        message.depth = frame.depth
    if frame.intrinsics is not None:
        fx, fy, cx, cy = frame.intrinsics
        message.intrinsics.CopyFrom(pb.Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy))
    if frame.pose is not None:
        message.pose.extend(float(v) for v in frame.pose)
    if frame.timestamp is not None:
        message.timestamp = frame.timestamp
    if frame.points_xyz is not None:
        width, height = frame.image_size or (0, 0)
        message.points.CopyFrom(
            pb.Points(
                xyz=frame.points_xyz,
                rgb=frame.points_rgb or b"",
                normals=frame.points_normals or b"",
                image_width=width,
                image_height=height,
            )
        )
    return message
