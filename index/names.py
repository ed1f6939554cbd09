"""Validation of map names and frame ids.

Map names become folder names, so the pattern is strict: lower-case ASCII, digits and `_ . -`, starting
with a letter or digit (so `.`/`..`, hidden names and our own `.staging` folder can never be a map), at
most 64 characters, no separators. Frame ids are user strings that travel in URLs and in Lance
filters, so they are bounded in length and may not hold control characters.
"""

from __future__ import annotations

import re

from index.errors import InvalidMapName, InvalidRecord

MAP_NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")
MAX_FRAME_ID_LENGTH = 256


def validate_map_name(name: object) -> str:
    """Return `name` if it is a valid map name, else raise `InvalidMapName`."""
    if not isinstance(name, str):
        raise InvalidMapName(name, "must be a string")
    # fullmatch, not match: `$` alone would accept a trailing newline.
    if not MAP_NAME_PATTERN.fullmatch(name):
        raise InvalidMapName(name, f"must match {MAP_NAME_PATTERN.pattern}")
    return name


def validate_frame_id(frame_id: object) -> str:
    """Return `frame_id` if it is a valid frame id, else raise `InvalidRecord` naming `frame_id`."""
    if not isinstance(frame_id, str):
        raise InvalidRecord(frame_id, "frame_id", f"must be a string, got {type(frame_id).__name__}")
    if not frame_id:
        raise InvalidRecord(frame_id, "frame_id", "must not be empty")
    if len(frame_id) > MAX_FRAME_ID_LENGTH:
        raise InvalidRecord(
            frame_id[:32] + "...", "frame_id", f"longer than {MAX_FRAME_ID_LENGTH} characters"
        )
    if any(ord(c) < 0x20 or ord(c) == 0x7F for c in frame_id):
        raise InvalidRecord(frame_id, "frame_id", "must not contain control characters")
    return frame_id
