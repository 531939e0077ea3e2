"""GIF / MP4 output, the one video writer of rollouts, episode viewers and scans."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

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
