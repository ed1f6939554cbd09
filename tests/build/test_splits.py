"""Scene splits: seeded, similar scenes together, explicit assignments, few scenes still work."""

from __future__ import annotations

import pytest

from model.data.build.config import SplitConfig
from model.data.build.errors import BuildError
from model.data.build.splits import assign_splits


def _all(splits) -> list[str]:
    return sorted(splits.train + splits.val + splits.test)


def test_many_scenes_follow_the_fractions_and_the_seed() -> None:
    keyframes = {f"s{k:02d}": 10 for k in range(20)}
    groups = [[f"s{k:02d}"] for k in range(20)]
    first = assign_splits(keyframes, groups, SplitConfig(seed=1))
    assert (len(first.train), len(first.val), len(first.test)) == (14, 3, 3)
    assert _all(first) == sorted(keyframes)
    assert assign_splits(keyframes, groups, SplitConfig(seed=1)) == first
    assert assign_splits(keyframes, groups, SplitConfig(seed=2)).test != first.test


def test_similar_scenes_share_a_split() -> None:
    keyframes = {name: 5 for name in ["a", "a_b", "a_c", "b", "c", "d", "e", "f"]}
    groups = [["a", "a_b", "a_c"], ["b"], ["c"], ["d"], ["e"], ["f"]]
    for seed in range(10):
        splits = assign_splits(keyframes, groups, SplitConfig(seed=seed))
        homes = {splits.split_of(name) for name in ("a", "a_b", "a_c")}
        assert len(homes) == 1


@pytest.mark.parametrize(
    ("count", "expected"), [(1, (1, 0, 0)), (2, (1, 0, 1)), (3, (1, 1, 1)), (4, (2, 1, 1))]
)
def test_few_scenes_still_give_usable_splits(count: int, expected: tuple[int, int, int]) -> None:
    keyframes = {f"s{k}": 3 for k in range(count)}
    splits = assign_splits(keyframes, [[name] for name in keyframes], SplitConfig())
    assert (len(splits.train), len(splits.val), len(splits.test)) == expected


def test_explicit_assignments_win_and_pull_their_similar_scenes_along() -> None:
    keyframes = {"rpy": 100, "xyz": 2, "cabinet": 40}
    groups = [["rpy", "xyz"], ["cabinet"]]
    splits = assign_splits(keyframes, groups, SplitConfig(assign=(("xyz", "val"),)))
    assert splits.val == ("rpy", "xyz")
    assert splits.train == ("cabinet",)  # the one group left keeps train non-empty


def test_conflicting_assignments_of_similar_scenes_are_an_error() -> None:
    with pytest.raises(BuildError, match="similar scenes"):
        assign_splits(
            {"a": 3, "b": 3, "c": 3}, [["a", "b"], ["c"]], SplitConfig(assign=(("a", "test"), ("b", "train")))
        )
    with pytest.raises(BuildError, match="unknown scene"):
        assign_splits({"a": 3}, [["a"]], SplitConfig(assign=(("z", "test"),)))
    with pytest.raises(BuildError, match="one of"):
        SplitConfig(assign=(("a", "holdout"),))


def test_scenes_with_fewer_than_two_keyframes_are_excluded() -> None:
    splits = assign_splits({"a": 1, "b": 5, "c": 0}, [["a"], ["b"], ["c"]], SplitConfig())
    assert splits.train == ("b",)
    assert set(splits.excluded) == {"a", "c"}


def test_head_count_is_the_dense_protocols_cut() -> None:
    from model.data.build.splits import head_count
    from service.retrieval_eval import DenseProtocol

    for frames in (1, 7, 10, 723, 798):
        cut = head_count(frames, 0.6)
        map_idx, query_idx = DenseProtocol().split(frames)
        # Every map frame of the protocol is in the head, every query after it.
        assert all(i < cut for i in map_idx) and all(i >= cut for i in query_idx)
    assert head_count(10, 1.0) == 10
    with pytest.raises(BuildError):
        head_count(10, 0.0)


def test_a_headed_build_keeps_only_the_first_frames_in_time_order(tmp_path, kit) -> None:
    import json

    from typer.testing import CliRunner

    from service.cli.app import app

    folder = kit.write_sevenscenes(tmp_path / "room", kit.tiny_scene_frames())
    base = ["dataset", "build", "--source", "7scenes", str(folder), "--workers", "1", "--json"]
    result = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "ds"), "--head", "room=0.5"])
    assert result.exit_code == 0, result.output
    scene = json.loads(result.output)["scenes"][0]
    assert scene["frames_in_source"] == 2 and scene["keyframes"] == 2
    labels = json.loads((tmp_path / "ds" / "scenes" / "room" / "labels.json").read_text())
    assert [f["id"] for f in labels["frames"]] == ["000000", "000001"]
    for bad in ("room=0", "room=1.5", "nothere=0.5", "room"):
        result = CliRunner().invoke(app, [*base, "--out", str(tmp_path / "bad"), "--head", bad])
        assert result.exit_code != 0 and "head" in result.output, (bad, result.output)
