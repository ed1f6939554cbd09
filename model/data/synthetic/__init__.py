"""Procedural indoor scenes rendered as RGB-D sequences, for training place recognition.

    from model.data.synthetic import SyntheticConfig, synthetic_scenes
    for source in synthetic_scenes(num_scenes=10, seed=0, cfg=SyntheticConfig(frames=300)):
        source.name, source.similar_scenes      # "synth_0000", ("synth_0000_b",)
        for frame in source: ...               # RGBDFrame: uint16 mm depth, uint8 rgb, pose

World frame: metres, **z up**, floor at z = 0; poses are camera->world [4 x 4] with OpenCV camera axes
(x right, y down, z forward). One concept per module: textures (procedural materials), layout (floor
plans of rooms and doors), primitives (boxes, cylinders), furniture (item builders and the library of
furniture sets), lighting, scene (placement and variants), freespace (where a camera may stand),
raycast (the renderer), noise (the depth sensor model), trajectory (hand-held tours), source (the
reader).
"""

from model.data.synthetic.noise import DepthNoiseConfig
from model.data.synthetic.raycast import Renderer, RenderResult, kinect_intrinsics, look_pose
from model.data.synthetic.scene import Scene, build_scene, scene_name
from model.data.synthetic.source import SyntheticConfig, SyntheticSource, synthetic_scenes, variant_count
from model.data.synthetic.trajectory import Trajectory, TrajectoryConfig, make_trajectory

__all__ = [
    "DepthNoiseConfig",
    "RenderResult",
    "Renderer",
    "Scene",
    "SyntheticConfig",
    "SyntheticSource",
    "Trajectory",
    "TrajectoryConfig",
    "build_scene",
    "kinect_intrinsics",
    "look_pose",
    "make_trajectory",
    "scene_name",
    "synthetic_scenes",
    "variant_count",
]
