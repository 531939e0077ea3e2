"""Cameras in the nerfstudio `transforms.json` convention, read and written.

One convention through the whole pipeline: intrinsics K in pixels and a camera-to-world
matrix in OpenGL axes (x right, y up, looking along -z), as nerfstudio and the simulated
scans write them. `Camera.viewmat` gives the OpenCV world-to-camera matrix rasterizers use.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dexfruit.fruitsplat.errors import FruitSplatError

log = logging.getLogger(__name__)

_OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h")
_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


@dataclass
class Camera:
    """One calibrated view of the fruit."""

    name: str
    """The image file's stem (ties the camera to its masks)."""
    image_path: Path
    K: np.ndarray
    """(3, 3) float64 intrinsics in pixels."""
    width: int
    height: int
    c2w: np.ndarray
    """(4, 4) float64 camera-to-world, OpenGL axes (nerfstudio convention)."""

    def viewmat(self) -> np.ndarray:
        """(4, 4) world-to-camera in OpenCV axes (x right, y down, z forward)."""
        return np.linalg.inv(self.c2w @ _OPENGL_TO_OPENCV)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(4, 4) world-to-camera in OpenCV axes for a camera at `eye` looking at `target`,
    with world `up` pointing up in the image (it must not be parallel to the view)."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    viewmat = np.eye(4)
    viewmat[:3, :3] = np.stack([right, down, forward])
    viewmat[:3, 3] = -viewmat[:3, :3] @ eye
    return viewmat


def intrinsics(fl_x: float, fl_y: float, cx: float, cy: float) -> np.ndarray:
    """The pinhole K matrix."""
    return np.array([[fl_x, 0.0, cx], [0.0, fl_y, cy], [0.0, 0.0, 1.0]])


def read_transforms(path: Path) -> list[Camera]:
    """Cameras from a nerfstudio transforms.json (global or per-frame intrinsics).

    Image paths are relative to the json's folder, as nerfstudio writes them.
    """
    path = Path(path)
    if not path.is_file():
        raise FruitSplatError(
            f"no transforms file at {path}; pass a nerfstudio transforms.json "
            "or leave out --poses to estimate poses with structure-from-motion"
        )
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise FruitSplatError(f"{path} is not valid JSON ({err}); check the file") from err
    frames = data.get("frames") if isinstance(data, dict) else None
    if not frames:
        raise FruitSplatError(f"{path} has no 'frames' list; is it a nerfstudio transforms.json?")
    cameras, missing = [], []
    distorted = 0
    for i, frame in enumerate(frames):
        merged = {**data, **frame}
        distorted += any(float(merged.get(k, 0.0)) != 0.0 for k in _DISTORTION_KEYS)
        absent = [k for k in (*_INTRINSIC_KEYS, "file_path", "transform_matrix") if k not in merged]
        if absent:
            raise FruitSplatError(
                f"frame {i} of {path} lacks {', '.join(absent)} (neither global nor per frame); "
                "nerfstudio's transforms.json needs fl_x, fl_y, cx, cy, w, h and per-frame "
                "file_path and transform_matrix"
            )
        c2w = np.asarray(merged["transform_matrix"], dtype=np.float64)
        if c2w.shape == (3, 4):
            c2w = np.vstack([c2w, [0.0, 0.0, 0.0, 1.0]])
        if c2w.shape != (4, 4):
            raise FruitSplatError(
                f"frame {i} of {path}: transform_matrix has shape {c2w.shape}, expected 4x4"
            )
        numbers = [merged[k] for k in _INTRINSIC_KEYS]
        if not (np.isfinite(c2w).all() and np.isfinite(np.asarray(numbers, np.float64)).all()):
            raise FruitSplatError(
                f"frame {i} of {path} ({merged['file_path']}): its transform_matrix or "
                "intrinsics hold NaN or infinity; fix or drop that frame"
            )
        image_path = path.parent / merged["file_path"]
        if not image_path.is_file():
            missing.append(str(merged["file_path"]))
            continue
        cameras.append(
            Camera(
                name=image_path.stem,
                image_path=image_path,
                K=intrinsics(merged["fl_x"], merged["fl_y"], merged["cx"], merged["cy"]),
                width=int(merged["w"]),
                height=int(merged["h"]),
                c2w=c2w,
            )
        )
    if distorted:
        log.warning(
            "%d of %d frames in %s have lens distortion coefficients; FruitSplat uses a "
            "pinhole model and ignores them (undistort the frames first if they matter)",
            distorted,
            len(frames),
            path,
        )
    if missing:
        raise FruitSplatError(
            f"{len(missing)} of {len(frames)} images named in {path} do not exist "
            f"(first: {missing[0]}); file_path is relative to the json's folder"
        )
    return cameras


def write_transforms(path: Path, cameras: list[Camera], extra: dict | None = None) -> None:
    """Write cameras as a nerfstudio transforms.json; `extra` keys go at the top level.

    Shared intrinsics (one webcam) are written once at the top, otherwise per frame; image
    paths are relative to the json's folder where possible, as nerfstudio expects.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    per_frame = [_intrinsic_record(cam) for cam in cameras]
    shared = bool(per_frame) and all(rec == per_frame[0] for rec in per_frame)
    frames = []
    for cam, rec in zip(cameras, per_frame, strict=True):
        try:
            file_path = Path(cam.image_path).resolve().relative_to(path.parent.resolve())
        except ValueError:
            file_path = Path(cam.image_path).resolve()
        frame = {"file_path": file_path.as_posix()}
        if not shared:
            frame.update(rec)
        frame["transform_matrix"] = np.asarray(cam.c2w, dtype=np.float64).tolist()
        frames.append(frame)
    data = {"camera_model": "PINHOLE", **(per_frame[0] if shared else {}), **(extra or {})}
    data["frames"] = frames
    path.write_text(json.dumps(data, indent=1))


def _intrinsic_record(cam: Camera) -> dict:
    return {
        "fl_x": float(cam.K[0, 0]),
        "fl_y": float(cam.K[1, 1]),
        "cx": float(cam.K[0, 2]),
        "cy": float(cam.K[1, 2]),
        "w": int(cam.width),
        "h": int(cam.height),
    }
