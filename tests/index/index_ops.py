"""The deterministic stream of map operations used by the crash and cross-process tests.

Operation i (tagged "op-<i>" in the map's versions) is a pure function of i, so a checker that knows
the last operation a map acknowledged knows its exact expected content:
  i % 6 in {0, 1, 3, 4}  add frames "<i>-0" .. "<i>-5" (generation 0)
  i % 6 == 2             re-send op i-2's frames with new content (generation i) plus frame "<i>-0"
  i % 6 == 5             delete op i-1's frames
"""

from __future__ import annotations

from functools import cache

FRAMES_PER_ADD = 6


def op(i: int) -> tuple[str, list[tuple[str, int]]]:
    """("add", [(frame_id, generation)]) or ("delete", [(frame_id, 0)]) for operation i."""
    kind = i % 6
    if kind == 2:
        return "add", [(f"{i - 2}-{j}", i) for j in range(FRAMES_PER_ADD)] + [(f"{i}-0", 0)]
    if kind == 5:
        return "delete", [(f"{i - 1}-{j}", 0) for j in range(FRAMES_PER_ADD)]
    return "add", [(f"{i}-{j}", 0) for j in range(FRAMES_PER_ADD)]


@cache
def state_after(i: int) -> dict[str, int]:
    """frame_id -> generation after operations 0..i (i = -1: the empty map)."""
    if i < 0:
        return {}
    state = dict(state_after(i - 1))
    kind, frames = op(i)
    for fid, gen in frames:
        if kind == "add":
            state[fid] = gen
        else:
            state.pop(fid, None)
    return state


def op_of_tag(tag: str | None) -> int:
    """The operation index of a version tag ("op-<i>"), -1 for an untagged (create) version."""
    return int(tag.split("-", 1)[1]) if tag else -1
