"""Train / val / test by scene, seeded, with similar scenes kept together (splits.json); and the time
split within one recording (head_count).

Rule:
  * Scenes with fewer than 2 keyframes are excluded (as the authors do: such a scene has no pair to
    learn or evaluate); splits.json lists them under "excluded" with the reason.
  * A group is a scene with its similar scenes (another recording of the same place). A whole group
    goes to one split: a test scene whose twin is in train would be seen in training through the twin.
  * Explicit assignments (``--split scene=test``) come first; the rest of the scene's group follows it.
    Assigning two members of one group to different splits is an error.
  * The other groups are shuffled (numpy, seeded) and dealt: test first, then val, the rest train, until
    each split holds round(fraction x groups) groups counting the assigned ones. With few groups the
    command still works: 1 group -> train only; 2 -> train + test; from 3 on, val and test get at least
    one group each when their fraction is > 0, and train keeps at least one unless assigned otherwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from model.data.build.config import SPLITS, SplitConfig
from model.data.build.errors import BuildError

SPLITS_FILE = "splits.json"


def head_count(frames: int, fraction: float) -> int:
    """How many leading frames (in time order) of a `frames`-frame sequence the first `fraction` is:
    round(fraction x frames), the cut of the dense map protocol (service.retrieval_eval.DenseProtocol),
    so a dataset built from the head of a sequence holds exactly that protocol's map-side frames and
    none of its queries."""
    if not 0.0 < fraction <= 1.0:
        raise BuildError(f"a head fraction must lie in (0, 1], got {fraction}")
    return int(round(frames * fraction))


@dataclass(frozen=True)
class Splits:
    """scene lists per split (sorted), the groups they were dealt in, and excluded scenes with reasons."""

    train: tuple[str, ...]
    val: tuple[str, ...]
    test: tuple[str, ...]
    groups: tuple[tuple[str, ...], ...]
    excluded: dict[str, str]

    def split_of(self, scene: str) -> str | None:
        """ "train", "val", "test", or None for an excluded or unknown scene."""
        for name in SPLITS:
            if scene in getattr(self, name):
                return name
        return None

    def to_json(self, cfg: SplitConfig) -> dict[str, Any]:
        """splits.json: the lists, the groups, the exclusions and the rule's inputs."""
        return {
            "train": list(self.train),
            "val": list(self.val),
            "test": list(self.test),
            "excluded": dict(sorted(self.excluded.items())),
            "groups": [list(g) for g in self.groups],
            "seed": cfg.seed,
            "val_fraction": cfg.val_fraction,
            "test_fraction": cfg.test_fraction,
            "assigned": dict(sorted(cfg.assign)),
        }


def _quota(groups: int, fraction: float, minimum_groups: int) -> int:
    """Groups a split should get: round(fraction x groups), at least 1 from minimum_groups groups on."""
    if fraction <= 0 or groups == 0:
        return 0
    want = int(round(fraction * groups))
    return max(want, 1) if groups >= minimum_groups else want


def assign_splits(
    keyframes: dict[str, int], groups: Sequence[Sequence[str]], cfg: SplitConfig | None = None
) -> Splits:
    """Split the scenes (keyframes: scene -> keyframe count) by the module's rule.

    groups: similar-scene groups covering the scenes (a scene alone is its own group).
    """
    cfg = SplitConfig() if cfg is None else cfg
    excluded = {s: f"{n} keyframe(s); at least 2 needed" for s, n in keyframes.items() if n < 2}
    usable = sorted(s for s in keyframes if s not in excluded)
    group_of: dict[str, tuple[str, ...]] = {}
    for group in groups:
        members = tuple(sorted(s for s in group if s in keyframes and s not in excluded))
        for s in members:
            group_of[s] = members
    for s in usable:
        group_of.setdefault(s, (s,))
    all_groups = sorted(set(group_of.values()))

    assigned: dict[tuple[str, ...], str] = {}
    for scene, split in cfg.assign:
        if scene not in keyframes:
            raise BuildError(f"--split names unknown scene {scene!r}; scenes: {sorted(keyframes)}")
        if scene in excluded:
            raise BuildError(f"--split {scene}={split}: the scene is excluded ({excluded[scene]})")
        group = group_of[scene]
        if assigned.get(group, split) != split:
            raise BuildError(
                f"--split puts similar scenes {list(group)} in different splits ({assigned[group]} and "
                f"{split}); similar scenes share a split so val/test do not leak through a twin"
            )
        assigned[group] = split

    count = len(all_groups)
    quotas = {
        "test": _quota(count, cfg.test_fraction, 2),
        "val": _quota(count, cfg.val_fraction, 3),
    }
    free = [g for g in all_groups if g not in assigned]
    order = np.random.default_rng(cfg.seed).permutation(len(free))
    result = {name: [g for g, s in assigned.items() if s == name] for name in SPLITS}
    train_left = not result["train"]
    for position, index in enumerate(order):
        group = free[index]
        remaining = len(order) - position
        for name in ("test", "val"):
            # Keep one group for train when nothing else goes there.
            if len(result[name]) < quotas[name] and not (train_left and remaining == 1):
                result[name].append(group)
                break
        else:
            result["train"].append(group)
            train_left = False
    return Splits(
        train=tuple(sorted(s for g in result["train"] for s in g)),
        val=tuple(sorted(s for g in result["val"] for s in g)),
        test=tuple(sorted(s for g in result["test"] for s in g)),
        groups=tuple(all_groups),
        excluded=excluded,
    )
