"""Recognizer results (`service.results`) <-> placerec.v1 messages.

A message is built from the result's JSON form (`to_json`, the REST body): placerec.v1 names its fields
like it, protobuf's constructors take nested dicts and enum names, and nulls are left unset;
`localize_result` reads a LocalizeResponse back through json_format. So the two transports cannot drift
apart: a field is named and converted once, in service/results.py. (The constructor, not
json_format.ParseDict: a 10-match answer in 0.5 ms instead of 3.8 ms on the event loop.)
"""

from __future__ import annotations

from typing import Any

from google.protobuf import json_format

from proto.placerec.v1 import placerec_pb2 as pb
from service.results import FrameMeta, IngestOutcome, LocalizeResult, MapSummary


def map_info(summary: MapSummary) -> pb.MapInfo:
    """A MapSummary as MapInfo (its JSON form)."""
    return pb.MapInfo(**summary.to_json())


def frame_info(map_id: str, meta: FrameMeta) -> pb.FrameInfo:
    """A stored frame's FrameMeta as FrameInfo."""
    k = meta.intrinsics
    message = pb.FrameInfo(
        map_id=map_id,
        frame_id=meta.frame_id,
        pose=list(meta.pose),
        intrinsics=pb.Intrinsics(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"]),
        image_width=int(k.get("width", 0)),
        image_height=int(k.get("height", 0)),
        model_fingerprint=meta.model_fingerprint,
        num_points=meta.num_points,
        map_version=meta.map_version,
    )
    if meta.timestamp is not None:
        message.timestamp = meta.timestamp
    return message


def frame_outcome(outcome: IngestOutcome, index: int) -> pb.FrameOutcome:
    """One ingested frame's outcome (its JSON form); ``index`` is its position in the call."""
    return pb.FrameOutcome(**_without_nulls(outcome.to_json(index)))


def _without_nulls(value: Any) -> Any:
    """A JSON value without its null members (the fields a message leaves unset)."""
    if isinstance(value, dict):
        return {k: _without_nulls(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_without_nulls(v) for v in value]
    return value


def localize_response(result: LocalizeResult, request_id: str = "") -> pb.LocalizeResponse:
    """A LocalizeResult as LocalizeResponse (its JSON form, field by field), echoing ``request_id``."""
    return pb.LocalizeResponse(**_without_nulls(result.to_json()), request_id=request_id)


def localize_result(message: pb.LocalizeResponse) -> LocalizeResult:
    """The LocalizeResult a LocalizeResponse carries (the inverse of `localize_response`)."""
    return LocalizeResult.from_json(json_format.MessageToDict(message, preserving_proto_field_name=True))


def localize_response_dict(message: pb.LocalizeResponse) -> dict[str, Any]:
    """A LocalizeResponse as the result's JSON form (the REST body; a batch job's JSON line)."""
    return localize_result(message).to_json()
