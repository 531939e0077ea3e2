"""Video or image folder -> sharp, evenly spaced frames as `frame_00000.png`, ...

A hand-held webcam orbit has motion-blurred frames; structure-from-motion and the splat
both do better without them. So ~1.5x the wanted number of candidates are sampled evenly,
the blurriest share (lowest variance of the Laplacian) is dropped, and the survivors are
thinned back to the wanted count, evenly.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, UnidentifiedImageError
from tqdm import tqdm

from dexfruit.fruitsplat.errors import FruitSplatError

log = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
MIN_FRAMES = 8
"""Fewer views than this cannot cover a fruit for structure-from-motion or a splat."""
OVERSAMPLE = 1.5


def load_image(path: Path) -> np.ndarray:
    """An image file as uint8 HxWx3 RGB (alpha dropped, greyscale expanded)."""
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError) as err:
        raise FruitSplatError(f"cannot read image {path} ({err}); is it a PNG or JPEG?") from err


def sharpness(image: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image: low = blurred."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return float(cv2.Laplacian(grey, cv2.CV_64F).var())


def extract_frames(
    source: Path,
    out_dir: Path,
    n_frames: int = 60,
    max_size: int | None = None,
    blur_drop: float = 0.1,
    progress: bool = True,
) -> list[Path]:
    """Write ~`n_frames` sharp frames of `source` (video or image folder) to `out_dir`.

    Frames are downscaled so the longer side is <= `max_size` (aspect kept). The folder is
    written next to `out_dir` and renamed into place, so a failure leaves no partial folder;
    an existing `out_dir` is replaced.
    """
    source, out_dir = Path(source), Path(out_dir)
    if not source.exists():
        raise FruitSplatError(f"{source} does not exist; pass a video file or a folder of images")
    if n_frames < MIN_FRAMES:
        raise FruitSplatError(f"n_frames={n_frames} is too few; use at least {MIN_FRAMES}")
    if source.resolve() == out_dir.resolve():
        raise FruitSplatError(f"{out_dir} is the source folder; write the frames elsewhere")
    n_candidates = max(n_frames, round(n_frames * OVERSAMPLE)) if blur_drop > 0 else n_frames
    if source.is_dir():
        candidates = _folder_candidates(source, n_candidates, max_size, progress)
    elif source.suffix.lower() in VIDEO_SUFFIXES:
        candidates = _video_candidates(source, n_candidates, max_size, progress)
    else:
        raise FruitSplatError(
            f"{source} is neither a folder nor a video ({', '.join(VIDEO_SUFFIXES)})"
        )
    if len(candidates) < MIN_FRAMES:
        raise FruitSplatError(
            f"only {len(candidates)} usable frames in {source}; FruitSplat needs at least "
            f"{MIN_FRAMES}: film a longer orbit around the fruit or add more images"
        )
    images = select_sharp(candidates, n_frames, blur_drop)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}-", dir=out_dir.parent))
    tmp.chmod(0o755)  # mkdtemp makes it private; the frames are ordinary output
    try:
        paths = []
        for i, image in enumerate(tqdm(images, desc="frames", unit="frame", disable=not progress)):
            name = f"frame_{i:05d}.png"
            Image.fromarray(image).save(tmp / name)
            paths.append(out_dir / name)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        tmp.rename(out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return paths


def select_sharp(candidates: list[np.ndarray], n_frames: int, blur_drop: float) -> list[np.ndarray]:
    """Drop the `blur_drop` share of least sharp candidates, then keep `n_frames` of the
    rest evenly spread over the sequence (their order kept)."""
    n_drop = min(int(round(blur_drop * len(candidates))), max(len(candidates) - n_frames, 0))
    scores = np.array([sharpness(c) for c in candidates])
    keep = np.sort(np.argsort(scores, kind="stable")[n_drop:])
    if len(keep) > n_frames:
        keep = keep[np.round(np.linspace(0, len(keep) - 1, n_frames)).astype(int)]
    if n_drop:
        log.info("dropped %d blurriest of %d candidate frames", n_drop, len(candidates))
    return [candidates[i] for i in keep]


def _downscale(image: np.ndarray, max_size: int | None) -> np.ndarray:
    h, w = image.shape[:2]
    if max_size is None or max(h, w) <= max_size:
        return image
    scale = max_size / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def even_indices(n_total: int, n: int) -> np.ndarray:
    """Indices of `n` evenly spaced items of `n_total` (all of them if fewer)."""
    if n_total <= n:
        return np.arange(n_total)
    return np.unique(np.round(np.linspace(0, n_total - 1, n)).astype(int))


def _folder_candidates(
    folder: Path, n: int, max_size: int | None, progress: bool
) -> list[np.ndarray]:
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise FruitSplatError(
            f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}; pass a folder of frames "
            "or a video file"
        )
    chosen = [files[i] for i in even_indices(len(files), n)]
    sizes = sorted({_image_size(p) for p in chosen})
    if len(sizes) > 1:
        listed = ", ".join(f"{w}x{h}" for w, h in sizes)
        raise FruitSplatError(
            f"images in {folder} have mixed sizes ({listed}); one camera is assumed: "
            "use frames from a single camera at a single resolution"
        )
    bar = tqdm(chosen, desc="read", unit="img", disable=not progress)
    return [_downscale(load_image(p), max_size) for p in bar]


def _image_size(path: Path) -> tuple[int, int]:
    """(width, height) from the header, without decoding the pixels."""
    try:
        with Image.open(path) as im:
            return im.size
    except (UnidentifiedImageError, OSError) as err:
        raise FruitSplatError(f"cannot read image {path} ({err}); is it a PNG or JPEG?") from err


def _video_candidates(
    video: Path, n: int, max_size: int | None, progress: bool
) -> list[np.ndarray]:
    """Evenly spaced frames of a video, downscaled as they are read (memory). Container
    frame counts are unreliable (truncated files, variable frame rate), so a first pass
    counts frames without decoding them and a second decodes only the chosen ones."""
    total = 0
    with _open_video(video) as cap:
        while cap.grab():
            total += 1
    if total == 0:
        raise FruitSplatError(_unreadable(video, "it holds zero decodable frames"))
    wanted = set(even_indices(total, n).tolist())
    frames = []
    with _open_video(video) as cap:
        for index in tqdm(range(total), desc="decode", unit="frame", disable=not progress):
            if not cap.grab():
                break
            if index in wanted:
                ok, bgr = cap.retrieve()
                if ok:
                    frames.append(_downscale(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), max_size))
    return frames


@contextmanager
def _open_video(video: Path) -> Iterator[cv2.VideoCapture]:
    cap = cv2.VideoCapture(str(video))
    try:
        if not cap.isOpened():
            raise FruitSplatError(_unreadable(video, "no decoder could open it"))
        yield cap
    finally:
        cap.release()


def _unreadable(video: Path, why: str) -> str:
    return (
        f"cannot read video {video}: {why}; the file may be corrupt or truncated. "
        "Try re-exporting it as H.264 .mp4, or extract the frames to a folder of PNG/JPEG "
        "images and pass the folder"
    )
