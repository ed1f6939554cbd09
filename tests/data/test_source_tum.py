"""TUM RGB-D reader: association rule on a written sequence, and frame counts of the real sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from model.data.errors import DatasetFormatError
from model.data.sources.tum import TUM_INTRINSICS, TUMOptions, TUMSource
from model.geometry.frame import Intrinsics

# Frames each shared TUM folder yields under the documented association rule (README: fr1/rpy 720).
REAL_COUNTS = {
    "rgbd_dataset_freiburg1_rpy": 720,
    "rgbd_dataset_freiburg1_xyz_first10": 10,
    "rgbd_dataset_freiburg3_cabinet_keyframes": 58,
}


def test_association_on_a_written_sequence(tmp_path: Path, writers) -> None:
    written = writers.tum(tmp_path)
    source = TUMSource(written.root)
    assert source.name == "rgbd_dataset_freiburg2_tiny"
    assert source.intrinsics == TUM_INTRINSICS["freiburg2"] == written.intrinsics
    assert source.frame_ids == written.ids  # frame 3 has no colour, frame 4 sits in a ground-truth hole
    assert source.dropped_without_color == [pytest.approx(1000.3)]
    assert source.dropped_without_pose == [pytest.approx(1000.4)]
    frames = list(source)
    assert len(frames) == len(source) == source.count() == 3
    for frame in frames:
        assert frame.depth.dtype == np.uint16 and frame.depth_scale == 5000.0
        assert np.array_equal(frame.depth, written.depths[frame.frame_id])
        assert np.array_equal(frame.color, written.colors[frame.frame_id])
        assert frame.pose.shape == (4, 4) and frame.pose.dtype == np.float64
        assert np.allclose(frame.pose, written.poses[frame.frame_id], atol=1e-6)  # interpolated at depth time
        assert frame.timestamp == pytest.approx(
            float(frame.frame_id.removeprefix("depth/").removesuffix(".png"))
        )
    assert source[-1].frame_id == written.ids[-1]
    with pytest.raises(IndexError):
        source[3]


def test_options_override_intrinsics_and_skip_colour(tmp_path: Path, writers) -> None:
    written = writers.tum(tmp_path, name="my_own_recording")
    with pytest.raises(DatasetFormatError, match="freiburg1, freiburg2 or freiburg3"):
        TUMSource(written.root)
    mine = Intrinsics(500.0, 501.0, 3.0, 2.0)
    source = TUMSource(written.root, TUMOptions(intrinsics=mine, load_color=False))
    frame = source[0]
    assert frame.intrinsics == mine and frame.color is None


def test_counting_decodes_no_image(tmp_path: Path, writers, monkeypatch: pytest.MonkeyPatch) -> None:
    written = writers.tum(tmp_path)
    opened: list[str] = []
    real_open = Image.open

    def counting_open(fp, *args, **kwargs):
        opened.append(str(fp))
        return real_open(fp, *args, **kwargs)

    monkeypatch.setattr(Image, "open", counting_open)
    source = TUMSource(written.root)
    assert len(source) == 3 and len(source.frame_ids) == 3
    assert opened == []
    next(iter(source))
    assert len(opened) == 2  # depth + colour of the first frame only


@pytest.mark.data
@pytest.mark.parametrize("name", sorted(REAL_COUNTS))
def test_real_sequence_counts(shared_data: Path, name: str) -> None:
    source = TUMSource(shared_data / "tum" / name)
    assert len(source) == REAL_COUNTS[name]
    assert source.frame_ids[0].startswith("depth/") and source.frame_ids[0].endswith(".png")
    assert len(set(source.frame_ids)) == len(source)


@pytest.mark.slow
@pytest.mark.data
def test_fr1_rpy_drops_exactly_the_frames_the_rule_says(shared_data: Path) -> None:
    source = TUMSource(shared_data / "tum" / "rgbd_dataset_freiburg1_rpy")
    assert source.dropped_without_color == []
    assert source.dropped_without_pose == pytest.approx([1305031244.881801, 1305031244.981800])
    assert len(TUMSource(source.root, TUMOptions(gt_reference="depth"))) == 719
    frame = source[0]
    assert frame.frame_id == "depth/1305031229.528784.png"
    assert frame.timestamp == pytest.approx(1305031229.528784)
    assert frame.depth.shape == (480, 640) and frame.color.shape == (480, 640, 3)
    assert frame.intrinsics == TUM_INTRINSICS["freiburg1"]


@pytest.mark.data
def test_xyz_first10_first_frame_id(shared_data: Path) -> None:
    source = TUMSource(
        shared_data / "tum" / "rgbd_dataset_freiburg1_xyz_first10", TUMOptions(load_color=False)
    )
    assert source.frame_ids[0] == "depth/1305031102.160407.png"
