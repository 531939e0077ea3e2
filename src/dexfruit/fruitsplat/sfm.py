"""Structure-from-motion with pycolmap: frames (+ fruit masks) -> cameras and sparse points.

One webcam: one shared SIMPLE_PINHOLE camera (square pixels); SIFT on the CPU. A plain
backdrop or a turntable gives SfM nothing (or the wrong thing: a static background "seen"
by a turning fruit) to track, so fruit masks are passed to feature extraction and only the
fruit's own texture is used. Small frames are upscaled first (SIFT needs the pixels).
Matching: exhaustive for short captures (a 360-degree orbit closes its loop without a
vocabulary tree, which would need a download), otherwise a circular window of neighbours,
which also joins the last frames to the first.
"""

from __future__ import annotations

import logging
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from dexfruit.fruitsplat.cameras import Camera, intrinsics
from dexfruit.fruitsplat.errors import FruitSplatError

log = logging.getLogger(__name__)

EXHAUSTIVE_UP_TO = 30
"""Match all pairs up to this many images; beyond, the circular window (60 frames: 600
pairs instead of 1770, half the SfM time at equal accuracy on the simulated orbits)."""
WINDOW = 10
"""Successors matched per image, wrapping round: 60 degrees of a 60-frame orbit."""

MIN_SIZE = 640
"""Smaller images are upscaled (integer factor) to about this size first: SIFT finds next
to no keypoints on a fruit a hundred pixels across, hundreds after upscaling."""
PEAK_THRESHOLD = 0.002
"""SIFT contrast threshold (COLMAP's default 0.0067): fruit skin is low in contrast."""

INIT_MIN_INLIERS = 30

_OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass
class SfmResult:
    cameras: list[Camera]
    """The registered views, in input order."""
    points: np.ndarray
    """(M, 3) sparse points (world frame of the reconstruction: arbitrary similarity)."""
    colors: np.ndarray
    """(M, 3) uint8 RGB of the points."""
    n_registered: int
    n_images: int


def estimate_poses(
    images: list[Path],
    work_dir: Path,
    masks: list[Path] | None = None,
    min_registered: float = 0.6,
    progress: bool = True,
) -> SfmResult:
    """Recover a camera per image with COLMAP's incremental mapper (largest model kept).

    `masks` (one per image, same order; white = use, black = ignore) restrict features to
    the fruit. Unregistered images are dropped (logged). Raises FruitSplatError when fewer
    than `min_registered` of the images register. `work_dir` holds COLMAP's database and
    model, replaced on each call.
    """
    images = [Path(p) for p in images]
    if not images:
        raise FruitSplatError("no images given to structure-from-motion")
    if masks is not None and len(masks) != len(images):
        raise FruitSplatError(f"{len(masks)} masks for {len(images)} images; need one each")
    work_dir = Path(work_dir)
    if work_dir.exists():
        shutil.rmtree(work_dir)
    work_dir.mkdir(parents=True)
    missing = [p for p in images if not p.is_file()]
    if missing:
        raise FruitSplatError(
            f"{len(missing)} of {len(images)} images missing (first: {missing[0]})"
        )
    sizes = {_size(p) for p in images}
    if len(sizes) > 1:
        raise FruitSplatError(f"images have mixed sizes {sorted(sizes)}; SfM assumes one camera")
    scale = max(1, int(np.ceil(MIN_SIZE / max(sizes.pop()))))
    image_dir, names = _sfm_images(images, work_dir, scale)
    start = time.perf_counter()
    with (
        _quiet_colmap(),
        tqdm(total=len(images), desc="sfm", unit="img", disable=not progress) as bar,
    ):
        models = _reconstruct(image_dir, names, masks, work_dir, scale, bar)
    log.info("SfM on %d images took %.1f s", len(images), time.perf_counter() - start)
    best = max(models.values(), key=lambda r: r.num_reg_images(), default=None)
    n_registered = best.num_reg_images() if best is not None else 0
    if n_registered < min_registered * len(images) or n_registered < 2:
        raise FruitSplatError(
            f"{n_registered} of {len(images)} frames registered; try: more frames, slower "
            "camera motion, more texture/light, a plain background, or pass known poses "
            "with --poses transforms.json"
        )
    if n_registered < len(images):
        log.warning(
            "%d of %d frames did not register and are dropped",
            len(images) - n_registered,
            len(images),
        )
    cameras = _cameras(best, images, names, scale)
    points = np.array([p.xyz for p in best.points3D.values()], dtype=np.float64).reshape(-1, 3)
    colors = np.array([p.color for p in best.points3D.values()], dtype=np.uint8).reshape(-1, 3)
    return SfmResult(cameras, points, colors, n_registered, len(images))


def _reconstruct(
    image_dir: Path, names: list[str], masks: list[Path] | None, work_dir: Path, scale: int, bar
) -> dict:
    """COLMAP: SIFT features -> matches -> incremental mapping; `bar` counts registrations."""
    import pycolmap

    database = work_dir / "database.db"
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "SIMPLE_PINHOLE"
    if masks is not None:
        reader.mask_path = str(_write_masks(masks, names, work_dir / "masks", scale))
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.use_gpu = False
    extraction.max_image_size = -1
    extraction.sift.peak_threshold = PEAK_THRESHOLD
    # Threaded extraction writes images to the database in finishing order, so their ids,
    # and with them the matcher's and mapper's order, changed between runs: on 12 frames a
    # camera moved 6 % of the orbit radius (CI, 12-25). One thread: the same poses, bit for
    # bit, at ~10 % more SfM time on 32 frames here.
    extraction.num_threads = 1
    pycolmap.set_random_seed(0)
    bar.set_postfix_str("features")
    pycolmap.extract_features(
        database,
        image_dir,
        image_names=names,
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    bar.set_postfix_str("matching")
    matching = pycolmap.FeatureMatchingOptions()
    matching.use_gpu = False
    # Geometric verification draws its RANSAC samples per thread, so threaded matching gave
    # other poses on every run (in 2 of 8 runs on the 32-frame test scan, 5 frames fewer);
    # one thread makes SfM reproducible at ~3 % more time on this 2-core machine.
    matching.num_threads = 1
    if len(names) <= EXHAUSTIVE_UP_TO:
        pycolmap.match_exhaustive(database, matching_options=matching, device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.ImportedPairingOptions()
        pairing.match_list_path = str(_write_circular_pairs(names, work_dir / "pairs.txt"))
        pycolmap.match_image_pairs(
            database, matching_options=matching, pairing_options=pairing, device=pycolmap.Device.cpu
        )
    bar.set_postfix_str("mapping")
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = 0  # the pipeline's own seed (default -1: random)
    options.mapper.random_seed = 0
    # Threaded mapping still gave other poses from the same database now and then under load
    # (3 of 140 runs with two busy cores here; CI, 12-25: a camera 0.74 off); one thread:
    # none of 300, and mapping 12 frames took no longer.
    options.num_threads = 1
    # A fruit is small in the frame: COLMAP's defaults (100 inliers to start a model, 30 to
    # add an image) are made for scenes filling it.
    options.mapper.init_min_num_inliers = INIT_MIN_INLIERS
    options.mapper.init_min_tri_angle = 8.0
    options.mapper.abs_pose_min_num_inliers = 15
    return pycolmap.incremental_mapping(
        database,
        image_dir,
        work_dir / "sparse",
        options,
        initial_image_pair_callback=lambda: bar.update(2),
        next_image_callback=lambda: bar.update(1),
    )


@contextmanager
def _quiet_colmap() -> Iterator[None]:
    """COLMAP logs every image at INFO level; keep its errors only, for the call."""
    import pycolmap

    level = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = level


def _cameras(model, images: list[Path], names: list[str], scale: int) -> list[Camera]:
    """Registered images as Cameras, in input order, intrinsics back at the input
    resolution; COLMAP's cam_from_world (OpenCV) becomes an OpenGL camera-to-world."""
    by_name = {img.name: img for img in model.images.values() if img.has_pose}
    cameras = []
    for path, name in zip(images, names, strict=True):
        image = by_name.get(name)
        if image is None:
            continue
        cam = model.cameras[image.camera_id]
        fx, fy, cx, cy = (v / scale for v in _pinhole(cam))
        w2c = np.eye(4)
        w2c[:3] = image.cam_from_world().matrix()
        cameras.append(
            Camera(
                name=path.stem,
                image_path=path,
                K=intrinsics(fx, fy, cx, cy),
                width=int(cam.width) // scale,
                height=int(cam.height) // scale,
                c2w=np.linalg.inv(w2c) @ _OPENCV_TO_OPENGL,
            )
        )
    return cameras


def _pinhole(cam) -> tuple[float, float, float, float]:
    params = np.asarray(cam.params, dtype=np.float64)
    if cam.model.name == "SIMPLE_PINHOLE":
        return params[0], params[0], params[1], params[2]
    return params[0], params[1], params[2], params[3]


def _sfm_images(images: list[Path], work_dir: Path, scale: int) -> tuple[Path, list[str]]:
    """One folder holding all images (COLMAP reads them relative to one root) and their
    names in it: the images' own folder if possible, else copies, upscaled by `scale`."""
    parents = {p.resolve().parent for p in images}
    names = [p.name for p in images]
    if scale == 1 and len(parents) == 1 and len(set(names)) == len(names):
        return parents.pop(), names
    folder = work_dir / "images"
    folder.mkdir()
    names = [f"{i:05d}_{p.stem}.png" for i, p in enumerate(images)]
    for path, name in zip(images, names, strict=True):
        with Image.open(path) as im:
            rgb = im.convert("RGB")
            rgb.resize((rgb.width * scale, rgb.height * scale), Image.BICUBIC).save(folder / name)
    return folder, names


def _size(path: Path) -> tuple[int, int]:
    with Image.open(path) as im:
        return im.size


def _write_masks(masks: list[Path], names: list[str], folder: Path, scale: int) -> Path:
    """COLMAP's mask layout: `<image name>.png` per image, black = ignore."""
    folder.mkdir()
    for mask, name in zip(masks, names, strict=True):
        with Image.open(mask) as im:
            binary = (np.asarray(im.convert("L")) > 127).astype(np.uint8)
        binary = np.kron(binary, np.ones((scale, scale), np.uint8)) * 255
        Image.fromarray(binary).save(folder / f"{name}.png")
    return folder


def _write_circular_pairs(names: list[str], path: Path) -> Path:
    """Each image with its WINDOW successors, wrapping round (an orbit ends where it began)."""
    n = len(names)
    pairs = {tuple(sorted((i, (i + k) % n))) for i in range(n) for k in range(1, WINDOW + 1)}
    path.write_text("".join(f"{names[i]} {names[j]}\n" for i, j in sorted(pairs)))
    return path
