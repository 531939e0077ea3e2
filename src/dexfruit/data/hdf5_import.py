"""Import the paper's real teleoperation recordings (``episode_{n}.hdf5``) into a store.

Each file holds ``pose`` (T, 7: xyz m + w-first quaternion, the *commanded* teleop
target), ``gripper`` (T,) and LZF images (T, 3, H, W) uint8: ``rs_wrist_rgb``,
``dt_left``, ``dt_right``. The recorded ``dt_*_diff`` images are not imported: the
store recomputes contact energy from the raw frames and each episode's reference (its
first sensor frame) with `dexfruit.tactile`, the code training and inference use.
"""

from __future__ import annotations

import re
from dataclasses import asdict
from pathlib import Path
from typing import Any, Literal

import h5py
import numpy as np
from tqdm import tqdm

from dexfruit.data.config import HDF5ImportConfig
from dexfruit.data.store import EpisodeStore, StoreConfig
from dexfruit.images import resize_square
from dexfruit.rotations import matrix_to_rot6d, quat_to_matrix
from dexfruit.tactile import TACTILE_KEYS

IMAGE_SOURCES = {
    "wrist_rgb": "rs_wrist_rgb",
    "tactile_left": "dt_left",
    "tactile_right": "dt_right",
}
"""Store key -> HDF5 dataset of the raw (T, 3, H, W) frames."""
XARM_OPEN = 850.0
"""xArm gripper position of a fully open gripper (0 = closed)."""
_EPISODE_NAME = re.compile(r"^episode_(\d+)\.hdf5$")
_BLOCK = 64
"""Frames read and resized at a time, to bound memory for 360x640 recordings."""


class HDF5ImportError(ValueError):
    """A recording cannot be imported; the message names the file and the key."""


def episode_files(directory: str | Path) -> list[Path]:
    """``episode_{n}.hdf5`` files of a directory, sorted by n (2 before 10).

    A path that is no directory is an `HDF5ImportError` naming it (a mistyped path is the
    commonest import error, and ``iterdir``'s own error does not say what was expected).
    """
    directory = Path(directory)
    if not directory.is_dir():
        what = "is a file" if directory.exists() else "does not exist"
        raise HDF5ImportError(
            f"{directory} {what}; pass the directory that holds the episode_{{n}}.hdf5 files"
        )
    files = [p for p in directory.iterdir() if _EPISODE_NAME.match(p.name)]
    return sorted(files, key=lambda p: int(_EPISODE_NAME.match(p.name).group(1)))


def gripper_to_unit(
    raw: np.ndarray, units: Literal["auto", "xarm", "unit"]
) -> tuple[np.ndarray, str]:
    """Gripper readings -> [0, 1] with 0 = open, and the units used."""
    raw = np.asarray(raw, dtype=np.float64)
    if units == "auto":
        units = "xarm" if raw.size and np.max(raw) > 1.5 else "unit"
    if units == "xarm":
        return np.clip(1.0 - raw / XARM_OPEN, 0.0, 1.0), units
    if units == "unit":
        return np.clip(raw, 0.0, 1.0), units
    raise ValueError(f"gripper_units must be 'auto', 'xarm' or 'unit', got {units!r}")


def pose_to_pose10(pose7: np.ndarray, gripper: np.ndarray) -> np.ndarray:
    """(T, 7) xyz + w-first quaternion and (T,) gripper in [0, 1] -> (T, 10) float32."""
    rot6d = matrix_to_rot6d(quat_to_matrix(pose7[:, 3:7]))
    return np.concatenate([pose7[:, :3], rot6d, gripper[:, None]], axis=1).astype(np.float32)


def convert_episode(
    path: Path, config: HDF5ImportConfig
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, Any]]:
    """Read and convert one recording: (episode, references, info) for `append_episode`.

    The whole file is read before anything is written, so a broken file never leaves a
    partial episode behind.
    """
    try:
        f = h5py.File(path, "r")
    except OSError as error:
        raise HDF5ImportError(f"{path}: unreadable or corrupt HDF5 file ({error})") from error
    with f:
        length = _dataset(f, path, "pose").shape[0]
        pose7 = _read(f, path, "pose", length, config.every, (7,)).astype(np.float64)
        raw_gripper = _read(f, path, "gripper", length, config.every, ())
        images = {
            key: _read_images(f, path, name, length, config.every, config.size)
            for key, name in IMAGE_SOURCES.items()
        }
    if length == 0:
        raise HDF5ImportError(f"{path}: 'pose' has no steps")
    if not np.all(np.isfinite(pose7)) or np.any(np.linalg.norm(pose7[:, 3:], axis=1) < 1e-6):
        raise HDF5ImportError(f"{path}: 'pose' has non-finite values or a zero quaternion")
    gripper, units = gripper_to_unit(raw_gripper, config.gripper_units)
    pose = pose_to_pose10(pose7, gripper)
    # The action at a kept step is the next kept commanded pose; the last repeats itself.
    action = np.concatenate([pose[1:], pose[-1:]])
    references = {key: images[key][0] for key in TACTILE_KEYS}
    info = {
        "success": True,  # recordings are the kept (successful) demonstrations
        "source_file": path.name,
        "episode_number": int(_EPISODE_NAME.match(path.name).group(1)),
        "source_steps": int(length),
        "gripper_units": units,
        "fruit": config.fruit,
        "size": config.size_class,
    }
    return images | {"pose": pose, "action": action}, references, info


def _dataset(f: h5py.File, path: Path, key: str) -> h5py.Dataset:
    if key not in f:
        raise HDF5ImportError(f"{path}: missing key {key!r} (file has {sorted(f.keys())})")
    return f[key]


def _read(
    f: h5py.File, path: Path, key: str, length: int, every: int, step: tuple[int, ...]
) -> np.ndarray:
    """Every ``every``-th step of a (length, *step) dataset."""
    data = _dataset(f, path, key)
    if data.shape != (length, *step):
        raise HDF5ImportError(
            f"{path}: key {key!r} has shape {data.shape}, expected {(length, *step)} "
            "(one entry per step of 'pose')"
        )
    try:
        return np.asarray(data[::every])
    except (OSError, ValueError) as error:
        raise HDF5ImportError(f"{path}: key {key!r} cannot be read ({error})") from error


def _read_images(
    f: h5py.File, path: Path, key: str, length: int, every: int, size: int
) -> np.ndarray:
    """Every ``every``-th frame of (T, 3, H, W) uint8 -> (T', size, size, 3), in blocks."""
    data = _dataset(f, path, key)
    if data.ndim != 4 or data.shape[:2] != (length, 3) or data.dtype != np.uint8:
        raise HDF5ImportError(
            f"{path}: key {key!r} is {data.dtype} {data.shape}, expected uint8 "
            f"({length}, 3, H, W) (one frame per step of 'pose')"
        )
    kept = np.arange(0, length, every)
    out = np.empty((kept.size, size, size, 3), dtype=np.uint8)
    for start in range(0, kept.size, _BLOCK):
        first, last = kept[start], kept[min(start + _BLOCK, kept.size) - 1]
        try:
            block = data[first : last + 1 : every]
        except (OSError, ValueError) as error:
            raise HDF5ImportError(f"{path}: key {key!r} cannot be read ({error})") from error
        out[start : start + len(block)] = resize_square(block.transpose(0, 2, 3, 1), size)
    return out


def import_hdf5(
    directory: str | Path,
    out_store: str | Path,
    config: HDF5ImportConfig | None = None,
    *,
    progress: bool = True,
) -> dict[str, Any]:
    """Import every ``episode_{n}.hdf5`` of ``directory`` into ``out_store``; return a summary.

    Re-running into an existing store (made with the same config) resumes: files already
    imported are skipped. A broken file raises `HDF5ImportError` after the episodes before
    it have been committed.
    """
    config = config or HDF5ImportConfig()
    if config.every < 1 or config.size < 1:
        raise ValueError(f"every and size must be positive, got {config.every}, {config.size}")
    files = episode_files(directory)
    if not files:
        raise HDF5ImportError(f"{directory}: no episode_{{n}}.hdf5 files")
    out_store = Path(out_store)
    settings = asdict(config)
    if out_store.exists():
        store = EpisodeStore.open(out_store, mode="a")
        if store.attrs.get("import") != settings:
            store.close()
            raise ValueError(
                f"{out_store} was imported with {store.attrs.get('import')}, not {settings}; "
                "import into a new store"
            )
    else:
        store_config = StoreConfig(
            image_size=config.size,
            tactile_size=config.size,
            control_hz=config.source_hz / config.every,
            source="hdf5-import",
            fruit=config.fruit,
            sizes=(config.size_class,) if config.size_class else (),
            attrs={"import": settings, "import_directory": str(Path(directory).resolve())},
        )
        store = EpisodeStore.create(out_store, store_config)
    with store:
        done = {store.episode_info(i)["source_file"] for i in range(store.n_episodes)}
        todo = [p for p in files if p.name not in done]
        units: dict[str, int] = {}
        for path in tqdm(todo, desc="import hdf5", unit="episode", disable=not progress):
            episode, references, info = convert_episode(path, config)
            store.append_episode(episode, references, info)
            units[info["gripper_units"]] = units.get(info["gripper_units"], 0) + 1
        return {
            "store": str(out_store),
            "imported": len(todo),
            "skipped": len(files) - len(todo),
            "episodes": store.n_episodes,
            "frames": store.n_frames,
            "control_hz": store.attrs["control_hz"],
            "gripper_units": units,
        }
