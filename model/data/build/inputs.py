"""The scenes a build is asked for: their names, how to read their frames, and which are similar.

A scene is one input folder opened with a reader of model.data.sources (named after the folder), or one
procedural scene of model.data.synthetic. Readers are opened when the inputs are resolved, so a
missing or malformed folder fails the build before any scene is written (DatasetFormatError).

Reading. Algorithm 1 needs every frame's depth but only the keyframes' colour, so a reader is opened
twice where it can be: without colour for the walk over all frames, with colour for the keyframes
(decoding colour is a third of the read time on TUM). When the two readers do not yield the same
frames (a layout that drops frames without colour), the colour reader is used for everything.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from model.data.build.config import BuildConfig
from model.data.build.errors import BuildError
from model.geometry.frame import RGBDFrame

SYNTHETIC = "synthetic"


@dataclass(frozen=True)
class FramePass:
    """One walk over a scene's frames: ``frames`` yields them in order (colour may be missing),
    ``with_color(index, frame)`` returns the same frame with its colour, ``total`` counts them."""

    frames: Iterable[RGBDFrame]
    total: int
    with_color: Callable[[int, RGBDFrame], RGBDFrame]


@dataclass(frozen=True)
class SceneInput:
    """One scene to build.

    name: the scene's name (folder under scenes/; labels.json "scene").
    source: the reader name ("tum", ..., "synthetic").
    identity: what the scene is made from (input path, or generator seed and index); part of the
        scene's fingerprint, so a different input under the same name is rebuilt.
    similar: the scene's similar scenes after grouping (filled by resolve_inputs).
    open: starts a FramePass.
    frames: how many frames the source yields (schedules the biggest scenes first).
    """

    name: str
    source: str
    identity: dict[str, Any]
    open: Callable[[], FramePass] = field(compare=False)
    frames: int = 0
    similar: tuple[str, ...] = ()
    declared_similar: tuple[str, ...] = ()


def _reader_input(source: str, path: Path) -> SceneInput:
    from model.data.sources import open_source

    colour_reader = open_source(source, path)
    # The scene is named after its input: the folder (TUM, 7-Scenes, ...) or the file stem (a .sens).
    resolved = path.resolve()
    name = resolved.name if resolved.is_dir() else resolved.stem

    def open_pass() -> FramePass:
        depth_reader = open_source(source, path, load_color=False)
        if depth_reader.frame_ids == colour_reader.frame_ids:
            return FramePass(
                iter(depth_reader), len(depth_reader), lambda index, _frame: colour_reader[index]
            )
        return FramePass(iter(colour_reader), len(colour_reader), lambda _index, frame: frame)

    return SceneInput(
        name=name, source=source, identity={"path": str(resolved)}, open=open_pass, frames=len(colour_reader)
    )


def _headed(scene: SceneInput, fraction: float) -> SceneInput:
    """scene cut to its first head_count(frames, fraction) frames (BuildConfig.head)."""
    from itertools import islice

    from model.data.build.splits import head_count

    count = head_count(scene.frames, fraction)

    def open_pass() -> FramePass:
        full = scene.open()
        return FramePass(islice(full.frames, count), min(count, full.total), full.with_color)

    identity = {**scene.identity, "head": {"fraction": fraction, "frames": count}}
    return dataclasses.replace(scene, identity=identity, open=open_pass, frames=count)


def _synthetic_inputs(cfg: BuildConfig) -> list[SceneInput]:
    try:
        from model.data.synthetic import SyntheticConfig, synthetic_scenes
    except ImportError as error:
        raise BuildError(f"the synthetic scene generator is not available ({error})") from error
    synthetic_cfg = (
        SyntheticConfig() if cfg.synthetic_frames is None else SyntheticConfig(frames=cfg.synthetic_frames)
    )
    inputs = []
    for scene in synthetic_scenes(cfg.synthetic_scenes, cfg.seed, synthetic_cfg):

        def open_pass(scene: Any = scene) -> FramePass:
            # Rendering makes colour anyway: one walk, the frames already carry it.
            return FramePass(iter(scene), len(scene), lambda _index, frame: frame)

        inputs.append(
            SceneInput(
                name=str(scene.name),
                source=SYNTHETIC,
                identity={"generator": SYNTHETIC, "config": _jsonable(dataclasses.asdict(scene.cfg))},
                open=open_pass,
                frames=len(scene),
                declared_similar=tuple(str(s) for s in scene.similar_scenes),
            )
        )
    return inputs


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


def _components(names: list[str], groups: Iterable[Iterable[str]]) -> dict[str, set[str]]:
    """Union-find over names and the given groups -> name -> its component (names outside `names` too)."""
    parent: dict[str, str] = {}

    def find(x: str) -> str:
        parent.setdefault(x, x)
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for name in names:
        find(name)
    for group in groups:
        members = list(group)
        for other in members[1:]:
            parent[find(other)] = find(members[0])
    components: dict[str, set[str]] = {}
    for name in list(parent):
        components.setdefault(find(name), set()).add(name)
    return {name: components[find(name)] for name in parent}


def _check_name(name: str, where: str) -> None:
    if not name or name.startswith(".") or "/" in name or "\\" in name:
        raise BuildError(f"{where}: scene name {name!r} cannot name a folder (empty, leading dot or slash)")


def resolve_inputs(cfg: BuildConfig) -> list[SceneInput]:
    """The scenes of cfg with their similar scenes; raises BuildError / DatasetFormatError when bad."""
    from model.data.sources import SOURCES

    if cfg.source == SYNTHETIC:
        inputs = _synthetic_inputs(cfg)
    elif cfg.source in SOURCES:
        inputs = [_reader_input(cfg.source, Path(path)) for path in cfg.inputs]
    else:
        raise BuildError(
            f"unknown source {cfg.source!r}; choose one of: {', '.join(sorted(SOURCES) + [SYNTHETIC])}"
        )
    names = [scene.name for scene in inputs]
    heads = dict(cfg.head)
    unknown_heads = sorted(set(heads) - set(names))
    if unknown_heads:
        raise BuildError(f"--head names unknown scene(s) {unknown_heads}; scenes of this build: {names}")
    inputs = [_headed(scene, heads[scene.name]) if scene.name in heads else scene for scene in inputs]
    for scene in inputs:
        _check_name(scene.name, scene.identity.get("path", scene.source))
    duplicates = sorted({name for name in names if names.count(name) > 1})
    if duplicates:
        raise BuildError(
            f"several inputs give the same scene name(s) {duplicates}; scene names must be unique"
        )
    for group in cfg.similar:
        unknown = sorted(set(group) - set(names))
        if unknown:
            raise BuildError(f"--similar names unknown scene(s) {unknown}; scenes of this build: {names}")
    declared = [(scene.name, *scene.declared_similar) for scene in inputs]
    components = _components(names, list(cfg.similar) + declared)
    return [
        SceneInput(
            name=scene.name,
            source=scene.source,
            identity=scene.identity,
            open=scene.open,
            frames=scene.frames,
            similar=tuple(sorted(components[scene.name] - {scene.name})),
            declared_similar=scene.declared_similar,
        )
        for scene in inputs
    ]


def similar_groups(inputs: list[SceneInput]) -> list[list[str]]:
    """The scenes of the build grouped by similarity (each scene once), groups and members sorted."""
    names = {scene.name for scene in inputs}
    groups: dict[frozenset[str], None] = {}
    for scene in inputs:
        groups[frozenset(({scene.name} | set(scene.similar)) & names)] = None
    return sorted(sorted(group) for group in groups)
