"""The synthetic reader: a FrameSource of rendered RGB-D frames, and the list of scenes of a run.

    from model.data.synthetic import SyntheticConfig, SyntheticSource, synthetic_scenes
    sources = synthetic_scenes(20, seed=7, cfg=SyntheticConfig(frames=300))
    src = sources[0]; src.name, src.similar_scenes, len(src), src[0].depth.shape

A source behaves like the dataset readers: lazy, indexable, frames in order. Building it costs nothing;
the scene (floor plan, furniture, lights) and the camera path are made on first use (tens of ms), and
each frame is rendered when asked for. Frame ``i`` has id ``"%06d" % i``, timestamp ``i / fps``, depth
uint16 millimetres (depth_scale 1000), colour uint8 RGB of the same size, Kinect-like intrinsics
scaled to the image size, and its camera->world pose (world z up, OpenCV camera axes, metres).
The same config always gives byte-identical frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from model.data.sources.source import FrameSource
from model.data.synthetic.noise import (
    DepthNoiseConfig,
    ideal_color,
    ideal_depth_mm,
    noise_pool,
    noisy_color,
    noisy_depth_mm,
)
from model.data.synthetic.raycast import Renderer, RenderResult, kinect_intrinsics
from model.data.synthetic.scene import Scene, build_scene, scene_name, stream, variant_kind
from model.data.synthetic.trajectory import Trajectory, TrajectoryConfig, make_trajectory
from model.geometry.frame import Intrinsics, RGBDFrame

DEPTH_SCALE = 1000.0
# Random streams of a source (scene.py uses 1-6).
_TRAJECTORY, _NOISE, _GROUP = 11, 12, 13


@dataclass(frozen=True)
class SyntheticConfig:
    """One synthetic sequence.

    scene_index, variant: which scene of the run (variant 0 is the base scene, 1 its "_b" variant...).
    seed: the run's seed; materials and furniture sets depend on it alone, so scenes of one seed share them.
    width, height: image size in pixels (depth and colour); intrinsics are a Kinect's scaled to it.
    frames: poses along the tour (evenly spaced in time); fps: timestamp of frame i is i / fps.
    noise: apply the sensor model (noise.py); off gives ideal depth (millimetre rounding only) and colour.
    """

    scene_index: int = 0
    variant: int = 0
    seed: int = 0
    width: int = 320
    height: int = 240
    frames: int = 300
    fps: float = 10.0
    noise: bool = True
    depth_noise: DepthNoiseConfig = field(default_factory=DepthNoiseConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16:
            raise ValueError(f"image size must be at least 16 x 16, got {self.width} x {self.height}")
        if self.frames < 1 or not self.fps > 0:
            raise ValueError(f"need frames >= 1 and fps > 0, got frames={self.frames}, fps={self.fps}")
        if self.scene_index < 0 or self.variant < 0 or self.variant > 25:
            raise ValueError(
                f"scene_index must be >= 0 and variant in 0..25, got {self.scene_index}, {self.variant}"
            )


def variant_count(seed: int, index: int) -> int:
    """How many variants scene ``index`` of run ``seed`` has (0-2; scene 0 always has at least one,
    so every run of two or more scenes holds a similar pair)."""
    draw = stream(seed, index, _GROUP).random()
    count = 0 if draw < 0.55 else 1 if draw < 0.85 else 2
    return max(count, 1) if index == 0 else count


class SyntheticSource(FrameSource):
    """Rendered frames of one synthetic scene along its camera tour.

    name: the scene name (``synth_0003``, ``synth_0003_b``); similar_scenes: names of the other
    variants of the same floor plan (the ScanNet "same sceneXXXX" relation); variant_kind: "base",
    "rearranged" or "relit".
    """

    def __init__(self, cfg: SyntheticConfig, similar_scenes: tuple[str, ...] | None = None) -> None:
        self.cfg = cfg
        self.name = scene_name(cfg.scene_index, cfg.variant)
        self.variant_kind = variant_kind(cfg.seed, cfg.scene_index, cfg.variant)
        if similar_scenes is None:
            group = [
                scene_name(cfg.scene_index, v) for v in range(variant_count(cfg.seed, cfg.scene_index) + 1)
            ]
            similar_scenes = tuple(n for n in group if n != self.name)
        self.similar_scenes = tuple(similar_scenes)
        self.intrinsics: Intrinsics = kinect_intrinsics(cfg.width, cfg.height)

    @cached_property
    def frame_ids(self) -> list[str]:
        return [f"{i:06d}" for i in range(self.cfg.frames)]

    @cached_property
    def scene(self) -> Scene:
        """The scene description (built on first use)."""
        return build_scene(self.cfg.seed, self.cfg.scene_index, self.cfg.variant)

    @cached_property
    def trajectory(self) -> Trajectory:
        """The camera tour (planned on first use)."""
        rng = stream(self.cfg.seed, self.cfg.scene_index, _TRAJECTORY, self.cfg.variant)
        return make_trajectory(self.scene, self.cfg.frames, rng, self.cfg.trajectory)

    @cached_property
    def renderer(self) -> Renderer:
        return Renderer(self.scene, self.intrinsics, self.cfg.width, self.cfg.height)

    @property
    def poses(self) -> np.ndarray:
        """Camera->world poses [N x 4 x 4] float64 of all frames (no rendering)."""
        return self.trajectory.poses

    def render(self, index: int) -> RenderResult:
        """The noise-free rendering of frame ``index`` (float depth, colour and incidence)."""
        return self.renderer.render(self.trajectory.poses[index])

    def _read(self, index: int) -> RGBDFrame:
        cfg = self.cfg
        pose = self.trajectory.poses[index].copy()
        result = self.renderer.render(pose)
        if cfg.noise:
            rng = np.random.default_rng(
                np.random.SeedSequence([cfg.seed, cfg.scene_index, _NOISE, cfg.variant, index])
            )
            pool = noise_pool(cfg.seed, cfg.width * cfg.height)
            depth = noisy_depth_mm(
                result.depth, result.cos_incidence, rng, pool, cfg.depth_noise, color=result.color
            )
            color = noisy_color(result.color, rng, pool, cfg.depth_noise)
        else:
            depth, color = ideal_depth_mm(result.depth), ideal_color(result.color)
        return RGBDFrame(
            frame_id=self.frame_ids[index],
            depth=depth,
            depth_scale=DEPTH_SCALE,
            intrinsics=self.intrinsics,
            color=color,
            pose=pose,
            timestamp=index / cfg.fps,
        )


def synthetic_scenes(num_scenes: int, seed: int, cfg: SyntheticConfig | None = None) -> list[SyntheticSource]:
    """``num_scenes`` sources of run ``seed``: scenes 0, 1, ... each followed by its variants.

    cfg gives the image size, frame count, noise... (its scene_index, variant and seed are replaced).
    similar_scenes of each source lists the other members of its group that are in the returned list
    (the last group may be cut short by num_scenes).
    """
    cfg = cfg or SyntheticConfig()
    members: list[tuple[int, int]] = []
    index = 0
    while len(members) < num_scenes:
        members += [(index, v) for v in range(variant_count(seed, index) + 1)]
        index += 1
    members = members[:num_scenes]
    names = {m: scene_name(*m) for m in members}
    sources = []
    for index, variant in members:
        similar = tuple(names[m] for m in members if m[0] == index and m[1] != variant)
        sources.append(SyntheticSource(replace(cfg, scene_index=index, variant=variant, seed=seed), similar))
    return sources
