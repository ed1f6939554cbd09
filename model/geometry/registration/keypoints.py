"""RGB-D keypoints: ORB features of the colour image lifted to 3D with the depth image, and their matches.

A frame's keypoints are what verifies a retrieved candidate (``keypoint_pose``): the query's keypoints
are matched with the candidate's stored ones by descriptor, and the 3D positions of the matches give
3D-3D correspondences for RANSAC.

Detection (OpenCV ORB, oriented FAST + rotated BRIEF, 256-bit descriptors) runs on the grey colour
image, optionally at a reduced scale (``image_scale``: at 0.75 ORB takes about half the time of full
VGA for the same number of keypoints). A keypoint is lifted with the depth camera's intrinsics: its
colour pixel is mapped to the depth image by the ratio of the image sizes (colour and depth are
assumed registered, as TUM, ScanNet and ARKit deliver them), and its depth is the median of the valid
depths in a small window around it. Keypoints with no valid depth in the window, or on a depth
discontinuity (the window's depths spread more than ``max_depth_spread``), are dropped: their 3D
position would belong to either surface.

Unregistered pairs (the 7-Scenes layout: the colour camera sits a few centimetres beside the depth
camera and the pose belongs to the depth camera) are lifted the same way, with the depth camera's
geometry. The colour pixel then samples the depth of a ray that is off by the stereo disparity
(f * b / z: about 7 px for b = 2.5 cm at 2 m), so a keypoint's 3D position is off by up to the
baseline, mostly on depth edges (which the spread test drops) and in the same direction in every frame
of the rig; map and query frames share that bias, so the relative pose absorbs most of it, and the
ICP refinement on the depth points (which have no such error) removes what remains.

Matching (``match_keypoints``): exact Hamming two nearest neighbours with FAISS ``IndexBinaryFlat``
(1.9 ms for 600 x 600 descriptors on one core here, 5x faster than OpenCV 5's brute-force matcher; a
register-blocked popcount kernel of our own measured 2.1 ms, so none is kept), Lowe's ratio test and
an absolute distance gate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.geometry.errors import GeometryError
from model.geometry.frame import Intrinsics, RGBDFrame
from model.geometry.rgbd import depth_to_metres

#: Bytes per ORB descriptor (256 bits).
ORB_BYTES = 32
#: Images with a shorter side (after image_scale) have no room for ORB's 31-pixel patch.
MIN_IMAGE_SIDE = 32


@dataclass(frozen=True)
class KeypointConfig:
    """Keypoint detection and lifting.

    max_keypoints: ORB's feature budget (the strongest by FAST/Harris response are kept).
    image_scale: the grey image is resized by this before detection (coordinates are mapped back).
    fast_threshold, levels, scale_factor: ORB's FAST threshold and image pyramid.
    depth_window: side of the square window (odd, pixels of the depth image) whose valid depths' median
        is the keypoint's depth.
    max_depth_spread: metres; a window whose valid depths span more than this (and more than
        ``relative_spread`` of the depth) sits on a depth edge, and the keypoint is dropped.
    min_depth, max_depth: metres; depths outside are dropped (Kinect-class sensors are unreliable
        beyond ~6 m, and the noise grows with the square of the depth).
    """

    max_keypoints: int = 600
    image_scale: float = 0.75
    fast_threshold: int = 20
    levels: int = 8
    scale_factor: float = 1.2
    depth_window: int = 3
    max_depth_spread: float = 0.03
    relative_spread: float = 0.02
    min_depth: float = 0.1
    max_depth: float = 6.0

    def __post_init__(self) -> None:
        if self.max_keypoints < 1 or not 0.1 <= self.image_scale <= 1.0:
            raise ValueError("max_keypoints must be >= 1 and image_scale in [0.1, 1]")
        if self.depth_window < 1 or self.depth_window % 2 == 0:
            raise ValueError("depth_window must be a positive odd number of pixels")
        if not 0 < self.min_depth < self.max_depth:
            raise ValueError("need 0 < min_depth < max_depth")


@dataclass(frozen=True, eq=False)
class FrameKeypoints:
    """Keypoints of one frame: xyz [K x 3] float32 (camera frame, metres, OpenCV axes), descriptors
    [K x 32] uint8 (ORB), uv [K x 2] float32 (depth-image pixels; diagnostics only, not stored)."""

    xyz: np.ndarray
    descriptors: np.ndarray
    uv: np.ndarray

    def __len__(self) -> int:
        return int(self.xyz.shape[0])

    @classmethod
    def empty(cls) -> FrameKeypoints:
        """No keypoints (a frame without colour, or without texture)."""
        return cls(
            np.zeros((0, 3), np.float32), np.zeros((0, ORB_BYTES), np.uint8), np.zeros((0, 2), np.float32)
        )


def _grey(color: np.ndarray) -> np.ndarray:
    import cv2

    img = np.asarray(color)
    if img.ndim == 2:
        grey = img
    elif img.ndim == 3 and img.shape[2] in (3, 4):
        grey = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    else:
        raise GeometryError(f"colour must be [H x W], [H x W x 3] or [H x W x 4], got shape {img.shape}")
    if grey.dtype != np.uint8:
        if grey.dtype.kind == "f":
            grey = np.clip(grey * 255.0, 0, 255)
        elif grey.dtype == np.uint16:
            grey = grey / 257.0
        grey = grey.astype(np.uint8)
    return np.ascontiguousarray(grey)


def _orb(cfg: KeypointConfig):  # noqa: ANN202 (cv2 types)
    import cv2

    # One thread: callers parallelise over frames and requests, and OpenCV's own pool competing with
    # them (and with ONNX Runtime's) made ORB slower here, not faster.
    if cv2.getNumThreads() != 1:
        cv2.setNumThreads(1)
    return cv2.ORB_create(
        nfeatures=cfg.max_keypoints,
        scaleFactor=cfg.scale_factor,
        nlevels=cfg.levels,
        fastThreshold=cfg.fast_threshold,
    )


def extract_keypoints(
    color: np.ndarray | None,
    depth_m: np.ndarray,
    intrinsics: Intrinsics,
    cfg: KeypointConfig | None = None,
) -> FrameKeypoints:
    """ORB keypoints of ``color`` lifted with ``depth_m`` [H x W] float32 metres (NaN or <= 0: invalid).

    ``intrinsics`` are the depth image's. ``color`` may have another size than the depth image (its
    pixels are mapped by the size ratio); None gives no keypoints.
    """
    cfg = KeypointConfig() if cfg is None else cfg
    if color is None:
        return FrameKeypoints.empty()
    import cv2

    grey = _grey(color)
    if min(grey.shape) * cfg.image_scale < MIN_IMAGE_SIDE:
        # Smaller than ORB's descriptor patch: nothing can be detected (and resizing would fail).
        return FrameKeypoints.empty()
    try:
        if cfg.image_scale != 1.0:
            grey = cv2.resize(
                grey, None, fx=cfg.image_scale, fy=cfg.image_scale, interpolation=cv2.INTER_LINEAR
            )
        keypoints, descriptors = _orb(cfg).detectAndCompute(grey, None)
    except cv2.error as exc:
        raise GeometryError(f"keypoint detection failed on a {color.shape} colour image: {exc}") from exc
    if descriptors is None or not keypoints:
        return FrameKeypoints.empty()
    pts = np.array([kp.pt for kp in keypoints], dtype=np.float64)
    depth = np.asarray(depth_m, dtype=np.float32)
    if depth.ndim != 2:
        raise GeometryError(f"depth must be a 2-D image, got shape {depth.shape}")
    h, w = depth.shape
    # Colour pixel centre -> depth pixel (both scaled images share the field of view).
    sx, sy = w / (grey.shape[1]), h / (grey.shape[0])
    u = (pts[:, 0] + 0.5) * sx - 0.5
    v = (pts[:, 1] + 0.5) * sy - 0.5
    z = _window_depth(depth, u, v, cfg)
    ok = np.isfinite(z)
    u, v, z = u[ok], v[ok], z[ok]
    xyz = np.stack(
        [(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z], axis=1
    ).astype(np.float32)
    return FrameKeypoints(
        xyz=np.ascontiguousarray(xyz),
        descriptors=np.ascontiguousarray(descriptors[ok], dtype=np.uint8),
        uv=np.stack([u, v], axis=1).astype(np.float32),
    )


def frame_keypoints(frame: RGBDFrame, cfg: KeypointConfig | None = None) -> FrameKeypoints:
    """extract_keypoints of an RGBDFrame (its depth in metres, its depth intrinsics; none without colour)."""
    if frame.color is None:
        return FrameKeypoints.empty()
    return extract_keypoints(
        frame.color, depth_to_metres(frame.depth, frame.depth_scale), frame.intrinsics, cfg
    )


def _window_depth(depth: np.ndarray, u: np.ndarray, v: np.ndarray, cfg: KeypointConfig) -> np.ndarray:
    """Median valid depth of the window around each (u, v); NaN where none is valid or on an edge."""
    h, w = depth.shape
    r = cfg.depth_window // 2
    ui = np.clip(np.rint(u).astype(np.int64), 0, w - 1)
    vi = np.clip(np.rint(v).astype(np.int64), 0, h - 1)
    offsets = np.arange(-r, r + 1)
    rows = np.clip(vi[:, None, None] + offsets[None, :, None], 0, h - 1)
    cols = np.clip(ui[:, None, None] + offsets[None, None, :], 0, w - 1)
    win = depth[rows, cols].reshape(len(u), -1).astype(np.float32)
    win[~((win >= cfg.min_depth) & (win <= cfg.max_depth))] = np.nan
    # Sorting puts NaN last, so the valid depths of each row are its first `count` entries: their
    # (lower) median and spread without nanmedian's per-row machinery (3x faster here).
    win.sort(axis=1)
    count = np.isfinite(win).sum(axis=1)
    z = np.full(len(u), np.nan, dtype=np.float32)
    valid = count > 0
    if valid.any():
        rows_v = np.nonzero(valid)[0]
        n = count[valid]
        med = win[rows_v, (n - 1) // 2]
        spread = win[rows_v, n - 1] - win[rows_v, 0]
        edge = spread > np.maximum(cfg.max_depth_spread, cfg.relative_spread * med)
        med[edge] = np.nan
        z[rows_v] = med
    return z


@dataclass(frozen=True)
class KeypointMatchConfig:
    """Descriptor matching: Lowe's ratio test on Hamming distances, and an absolute gate (bits of 256)."""

    ratio: float = 0.8
    max_distance: int = 80

    def __post_init__(self) -> None:
        if not 0 < self.ratio <= 1 or not 0 < self.max_distance <= 256:
            raise ValueError("need 0 < ratio <= 1 and 0 < max_distance <= 256")


class QueryMatcher:
    """The query's descriptors indexed once, matched against any number of candidates' descriptors."""

    def __init__(self, descriptors: np.ndarray, cfg: KeypointMatchConfig | None = None) -> None:
        self.cfg = KeypointMatchConfig() if cfg is None else cfg
        desc = np.ascontiguousarray(descriptors, dtype=np.uint8)
        if desc.ndim != 2 or desc.shape[1] != ORB_BYTES:
            raise GeometryError(f"descriptors must be [K x {ORB_BYTES}] uint8, got {desc.shape}")
        self.count = desc.shape[0]
        import faiss

        self._index = faiss.IndexBinaryFlat(ORB_BYTES * 8)
        if self.count:
            self._index.add(desc)

    def match(self, candidate_descriptors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(query indices, candidate indices) of the accepted matches, each candidate keypoint at most once
        and each query keypoint at most once (the closest wins)."""
        cand = np.ascontiguousarray(candidate_descriptors, dtype=np.uint8)
        empty = np.zeros(0, np.int64)
        if self.count < 2 or cand.shape[0] == 0:
            return empty, empty
        import faiss

        # Per calling thread (OpenMP): a few hundred thousand distances do not pay for a thread team.
        faiss.omp_set_num_threads(1)
        dist, idx = self._index.search(cand, 2)
        best, second = dist[:, 0].astype(np.float64), dist[:, 1].astype(np.float64)
        ok = (best <= self.cfg.max_distance) & (best < self.cfg.ratio * second)
        c_idx = np.nonzero(ok)[0]
        q_idx = idx[ok, 0].astype(np.int64)
        if len(q_idx) == 0:
            return empty, empty
        # One candidate keypoint per query keypoint: keep the closest of those that chose it.
        order = np.lexsort((best[c_idx], q_idx))
        q_sorted, c_sorted = q_idx[order], c_idx[order]
        first = np.ones(len(q_sorted), dtype=bool)
        first[1:] = q_sorted[1:] != q_sorted[:-1]
        return q_sorted[first], c_sorted[first]


def match_keypoints(
    query: np.ndarray, candidate: np.ndarray, cfg: KeypointMatchConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Matches between two descriptor sets ([K x 32] uint8 each); see QueryMatcher.match."""
    return QueryMatcher(query, cfg).match(candidate)
