"""GIF / MP4 output, the one video writer of rollouts, episode viewers and scans, and the
one layout of their sensor frames."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from dexfruit.images import resize_square
from dexfruit.tactile.keys import TACTILE_KEYS, tactile_differences

VIDEO_SUFFIXES = (".gif", ".mp4")


def check_video_path(path: str | Path) -> Path:
    """Refuse a video path that could not be written, before any frame is made (a bad path
    found after the last episode would lose the whole run)."""
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"video {path}: the name must end in one of {', '.join(VIDEO_SUFFIXES)}")
    if path.is_dir():
        raise ValueError(f"video {path} is a directory; name a file in it, e.g. {path / 'run.mp4'}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"video {path}: cannot create its folder ({err})") from err
    if not os.access(path.parent, os.W_OK):
        raise ValueError(f"video {path}: its folder {path.parent} is not writable")
    return path


def sensor_mosaic(frames: Mapping[str, np.ndarray], size: int) -> np.ndarray:
    """The wrist view and both tactile images over a blank tile and the two difference images
    (2 x 3 tiles of `size` px), the layout of every rollout clip and episode video.

    `frames` holds one step (H, W, 3) or a stack (T, H, W, 3) of each observation key and
    the tactile references; returns (..., 2 * size, 3 * size, 3) uint8.
    """
    diffs = [np.repeat(d[..., None], 3, -1) for d in tactile_differences(frames)]
    top = [frames["wrist_rgb"], *(frames[k] for k in TACTILE_KEYS)]
    top, bottom = ([resize_square(np.asarray(im), size) for im in row] for row in (top, diffs))
    bottom.insert(0, np.zeros_like(top[0]))
    return np.concatenate([np.concatenate(top, axis=-2), np.concatenate(bottom, axis=-2)], -3)


def write_video(path: str | Path, frames: list[np.ndarray] | np.ndarray, fps: float) -> Path:
    """Write RGB frames as GIF or MP4 (chosen by the suffix) via a temporary file, so a
    crash leaves the earlier video or none, never a truncated one."""
    import imageio.v3 as iio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial" + path.suffix)
    if path.suffix.lower() == ".gif":
        iio.imwrite(tmp, np.stack(frames), duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(tmp, np.stack(frames), fps=fps, codec="libx264", macro_block_size=1)
    tmp.replace(path)
    return path
