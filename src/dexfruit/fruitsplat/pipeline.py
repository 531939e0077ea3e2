"""`fruitsplat run`: video or frames -> poses -> masks -> splat -> PLY + bruise report.

Each stage writes into the run folder (frames/, masks/, sfm/, transforms.json), so a user
can inspect or replace any of them. `report.json`, `splat.ply` and `index.html` are
written last. A folder that already holds them is refused unless ``overwrite``; then the
earlier run (its results and its stages' outputs) is set aside and put back if the new
run fails, so a failed run loses nothing and leaves no result that looks like its own.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from PIL import Image

from dexfruit.fruitsplat.analysis import BruiseThresholds, bruise_metrics
from dexfruit.fruitsplat.cameras import Camera, read_transforms, write_transforms
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.evaluate import evaluate_views
from dexfruit.fruitsplat.frames import MIN_FRAMES, even_indices, extract_frames, load_image
from dexfruit.fruitsplat.masks import (
    BruiseMasker,
    FruitMasker,
    compute_masks,
    make_bruise_masker,
    make_fruit_masker,
)
from dexfruit.fruitsplat.ply import write_ply
from dexfruit.fruitsplat.report import write_run_report
from dexfruit.fruitsplat.sfm import estimate_poses
from dexfruit.fruitsplat.train import (
    TrainConfig,
    TrainResult,
    View,
    keep_mask,
    quick_config,
    scene_frame,
    train_splat,
)

T = TypeVar("T")


@dataclass(frozen=True)
class RunConfig:
    """Everything `fruitsplat run` does, saved as DIR/config.json beside its results."""

    n_frames: int = 60
    max_size: int | None = None
    """Downscale frames so the longer side is at most this (None: keep)."""
    blur_drop: float = 0.1
    """Share of candidate frames dropped as the blurriest (variance of Laplacian)."""
    poses: str | None = None
    """A known transforms.json: skip SfM and use `n_frames` of its frames, evenly spread."""
    fruit_masks: str = "colour"
    bruise_masks: str = "colour"
    holdout_every: int = 8
    """Every k-th frame is held out for evaluation (nerfstudio's split); 0 = none."""
    train: TrainConfig = field(default_factory=TrainConfig)
    thresholds: BruiseThresholds = field(default_factory=BruiseThresholds)

    def __post_init__(self) -> None:
        if self.n_frames < MIN_FRAMES:
            raise FruitSplatError(f"n_frames={self.n_frames} is too few; use at least {MIN_FRAMES}")
        if self.max_size is not None and self.max_size < MIN_SIDE:
            raise FruitSplatError(
                f"max_size={self.max_size} px is too small; use at least {MIN_SIDE} (or none)"
            )
        if self.holdout_every < 0:
            raise FruitSplatError(f"holdout_every={self.holdout_every} must be 0 (none) or more")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


MIN_SIDE = 16
"""Smallest frame side (px) a run downscales to: below it a fruit is a few pixels."""


def quick_run_config(**overrides: Any) -> RunConfig:
    """The CPU setting: frames at <= 160 px and `quick_config` training."""
    return RunConfig(**({"max_size": 160, "train": quick_config()} | overrides))


def _scaled(camera: Camera, image_path: Path, height: int, width: int) -> Camera:
    """The camera for a copy of its frame resized to (height, width)."""
    k = camera.K.copy()
    k[0] *= width / camera.width
    k[1] *= height / camera.height
    return Camera(camera.name, image_path, k, width, height, camera.c2w)


def _known_pose_frames(
    source: Path, poses: Path, frames_dir: Path, n_frames: int, max_size: int | None
) -> tuple[list[Camera], int]:
    """Copy (and downscale) ``n_frames`` of the frames a transforms.json lists, evenly
    spread (all if it lists fewer); cameras follow the copies. Returns them and how many
    frames the file lists, so the report can state both.

    The frames must be the ones in ``source``, so that the report's source is what was
    reconstructed.
    """
    listed = read_transforms(poses)
    cameras = [listed[i] for i in even_indices(len(listed), n_frames)]
    outside = [
        c.image_path for c in cameras if not c.image_path.resolve().is_relative_to(source.resolve())
    ]
    if not source.is_dir() or outside:
        raise FruitSplatError(
            f"with --poses, INPUT must be the folder of the frames {poses} lists, but "
            + (
                f"{source} is not a folder"
                if not source.is_dir()
                else f"{outside[0]} ({len(outside)} of {len(cameras)} used) is not in {source}"
            )
        )
    frames_dir.mkdir(parents=True, exist_ok=True)
    out = []
    for cam in cameras:
        image = Image.fromarray(load_image(cam.image_path))
        if max_size and max(image.size) > max_size:
            factor = max_size / max(image.size)
            size = (round(image.width * factor), round(image.height * factor))
            image = image.resize(size, Image.Resampling.LANCZOS)
        path = frames_dir / f"{cam.name}.png"
        image.save(path)
        out.append(_scaled(cam, path, image.height, image.width))
    return out, len(listed)


def upright(cameras: list[Camera]) -> tuple[list[Camera], np.ndarray]:
    """SfM's world frame is arbitrary: move the point the cameras look at to the origin and
    turn the mean camera up-vector to +z (as nerfstudio's auto-orient), scale unchanged, so
    that report views and the optional bounding box mean the same for every run. Returns
    the cameras and the 4x4 world transform applied."""
    centre, _ = scene_frame(cameras)
    up = np.mean([c.c2w[:3, 1] for c in cameras], axis=0)
    up /= np.linalg.norm(up)
    z = np.array([0.0, 0.0, 1.0])
    axis, cos = np.cross(up, z), float(up @ z)
    if np.linalg.norm(axis) < 1e-9:
        rotation = np.eye(3) if cos > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rotation = np.eye(3) + k + k @ k / (1 + cos)  # Rodrigues: turns `up` onto +z
    transform = np.eye(4)
    transform[:3, :3] = rotation
    transform[:3, 3] = -rotation @ centre
    moved = [
        Camera(c.name, c.image_path, c.K, c.width, c.height, transform @ c.c2w) for c in cameras
    ]
    return moved, transform


def _read_mask(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("L"), dtype=np.float32) / 255.0


def load_views(cameras: list[Camera], masks: list[tuple[Path, Path]]) -> list[View]:
    return [
        View(cam, load_image(cam.image_path), _read_mask(f), _read_mask(b))
        for cam, (f, b) in zip(cameras, masks, strict=True)
    ]


def holdout_split(items: list[T], holdout_every: int) -> tuple[list[T], list[T]]:
    """(train, held out): every `holdout_every`-th item (from the middle of each block)."""
    if holdout_every <= 0:
        return items, []
    held = [x for i, x in enumerate(items) if i % holdout_every == holdout_every // 2]
    return [x for i, x in enumerate(items) if i % holdout_every != holdout_every // 2], held


RESULTS = ("report.json", "splat.ply", "index.html")
"""A run's results, written last (`run`): a folder holding them holds a finished run."""
STAGES = ("config.json", "frames", "masks", "sfm", "transforms.json")
"""What a run writes before its results: set aside with them when a run is replaced."""


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    else:
        path.unlink(missing_ok=True)


def run(
    source: Path, out: Path, config: RunConfig, progress: bool = True, overwrite: bool = False
) -> dict[str, Any]:
    """The whole pipeline; returns the report written to `out/report.json`.

    An ``out`` holding an earlier run's results is refused unless ``overwrite``. A failed
    run into a new folder leaves its stages' outputs there to inspect; one that replaces
    an earlier run (or what an earlier run left) leaves that as it was, and nothing of its
    own.
    """
    source, out = Path(source), Path(out)
    if not source.exists():
        raise FruitSplatError(f"{source} does not exist (give a video or a folder of frames)")
    if out.exists() and not out.is_dir():
        raise FruitSplatError(f"--out {out} is a file; a run writes a folder")
    finished = [name for name in RESULTS if (out / name).exists()]
    if finished and not overwrite:
        raise FruitSplatError(
            f"{out} holds an earlier run ({finished[0]}); pass --overwrite to replace it, "
            "or choose another --out (nothing was changed)"
        )
    earlier = [out / name for name in (*RESULTS, *STAGES) if (out / name).exists()]
    inputs = [source, *([Path(config.poses)] if config.poses else [])]
    for path in earlier:
        inside = [p for p in inputs if p.resolve().is_relative_to(path.resolve())]
        if inside:
            raise FruitSplatError(
                f"{inside[0]} is part of the earlier run in {out}, which this run would "
                "replace; copy it out of the run folder first (nothing was changed)"
            )
    # Built first, so that a mistyped masker or missing weights fail before any work.
    maskers = make_fruit_masker(config.fruit_masks), make_bruise_masker(config.bruise_masks)
    out.mkdir(parents=True, exist_ok=True)
    kept = [path.with_name(path.name + ".previous") for path in earlier]
    for path, previous in zip(earlier, kept, strict=True):
        os.replace(path, previous)
    try:
        report = _run(source, out, config, maskers, progress)
    except BaseException:
        for name in (*RESULTS, *STAGES) if earlier else (*RESULTS, "config.json"):
            _remove(out / name)
        for path, previous in zip(earlier, kept, strict=True):
            os.replace(previous, path)
        raise
    for previous in kept:
        _remove(previous)
    return report


def _run(
    source: Path,
    out: Path,
    config: RunConfig,
    maskers: tuple[FruitMasker, BruiseMasker],
    progress: bool,
) -> dict[str, Any]:
    (out / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    timings: dict[str, float] = {}
    started = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal started
        now = time.perf_counter()
        timings[name] = round(now - started, 2)
        started = now

    frames_dir = out / "frames"
    sfm_info: dict[str, Any] = {"poses": "known" if config.poses else "sfm"}
    if config.poses:
        cameras, listed = _known_pose_frames(
            source, Path(config.poses), frames_dir, config.n_frames, config.max_size
        )
        frames = [c.image_path for c in cameras]
        sfm_info["listed"] = listed
    else:
        frames = extract_frames(
            source, frames_dir, config.n_frames, config.max_size, config.blur_drop, progress
        )
    lap("frames")
    masks = compute_masks(frames, out / "masks", *maskers, progress)
    lap("masks")
    scene_points = None
    if not config.poses:
        result = estimate_poses(frames, out / "sfm", [f for f, _ in masks], progress=progress)
        by_name = {f.stem: m for f, m in zip(frames, masks, strict=True)}
        cameras, transform = upright(result.cameras)
        scene_points = (result.points @ transform[:3, :3].T + transform[:3, 3], result.colors)
        masks = [by_name[c.name] for c in cameras]
        sfm_info |= {"registered": result.n_registered, "images": result.n_images}
    write_transforms(out / "transforms.json", cameras)  # the cameras of the frames used
    lap("poses")
    views = load_views(cameras, masks)
    train_views, held_out = holdout_split(views, config.holdout_every)
    trained = train_splat(train_views, config.train, progress, scene_points)
    lap("train")
    evaluation = _evaluate(trained, held_out or train_views, config)
    lap("evaluate")
    write_ply(out / "splat.ply", trained.splat)
    metrics = bruise_metrics(trained.splat, config.thresholds)
    extra = {
        "psnr": evaluation["psnr"],
        "evaluation": evaluation,
        "evaluated_on": "held-out frames" if held_out else "training frames (none held out)",
        "n_frames": len(views),
        "n_train": len(train_views),
        "background": trained.background.tolist(),
        **sfm_info,
        "timings_s": timings,
        "source": str(source),
    }
    write_run_report(out, metrics, extra)
    return json.loads((out / "report.json").read_text())


def _evaluate(trained: TrainResult, views: list[View], config: RunConfig) -> dict[str, Any]:
    """PSNR on the training target's definition (object-only: the backdrop colour outside
    `keep_mask`) and rendered-mask IoU against the 2D masks the run used."""
    background = tuple(float(c) for c in trained.background)
    backdrop = np.round(np.asarray(background) * 255).astype(np.uint8)
    images = [np.where(keep_mask(v, config.train)[..., None], v.image, backdrop) for v in views]
    return evaluate_views(
        trained.splat,
        [v.camera for v in views],
        images,
        [v.fruit for v in views],
        [v.bruise for v in views],
        background=background,
        backend=config.train.backend,
    )
