"""How well a splat reproduces its views: PSNR of the colour, IoU of the fruit and bruise masks.

Every view is rendered with five channels, colour then P(fruit) then P(bruise), each
alpha-composited like colour (the label channels over a background of 0), so a pixel's
label value is the opacity-weighted label of the surface it sees.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from PIL import Image

from dexfruit.fruitsplat.cameras import Camera
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.render import render
from dexfruit.fruitsplat.splat import GaussianSplat

MAX_PSNR = 100.0
"""PSNR of identical images (MSE floored at 1e-10), so reports stay finite JSON."""


def psnr(pred: np.ndarray, target: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB of two same-shape images with values in [0, 1]."""
    pred, target = np.asarray(pred, np.float64), np.asarray(target, np.float64)
    if pred.shape != target.shape:
        raise ValueError(f"psnr of images of shapes {pred.shape} and {target.shape}")
    mse = max(float(np.mean((pred - target) ** 2)), 10 ** (-MAX_PSNR / 10))
    return -10.0 * math.log10(mse)


def _as_bool(mask: np.ndarray) -> np.ndarray:
    """A mask as bool: floats (probabilities, 0/1) above 0.5; integers (0/1, 0/255) above 0."""
    mask = np.asarray(mask)
    return mask > 0.5 if np.issubdtype(mask.dtype, np.floating) else mask > 0


def iou(pred_prob: np.ndarray, target_mask: np.ndarray, threshold: float = 0.5) -> float:
    """Intersection over union of `pred_prob > threshold` and the target mask.

    Two empty masks agree perfectly, so their IoU is 1.0 (not 0/0): a view with no
    bruise that the splat also renders without bruise is a correct prediction.
    """
    pred = np.asarray(pred_prob) > threshold
    target = _as_bool(target_mask)
    if pred.shape != target.shape:
        raise ValueError(f"iou of masks of shapes {pred.shape} and {target.shape}")
    union = int(np.logical_or(pred, target).sum())
    return float(np.logical_and(pred, target).sum() / union) if union else 1.0


def render_pose(
    splat: GaussianSplat,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    background: tuple[float, float, float] = (1.0, 1.0, 1.0),
    backend: str = "auto",
) -> dict[str, np.ndarray]:
    """Render from a (4, 4) world-to-camera OpenCV `viewmat` and (3, 3) `K`.

    Returns "rgb" (H, W, 3) uint8 over `background`, and "fruit" and "bruise" (H, W)
    float32: the composited label probabilities (0 where nothing is seen).
    """
    device = splat.means.device
    view = torch.as_tensor(np.asarray(viewmat), dtype=torch.float32, device=device)
    k = torch.as_tensor(np.asarray(K), dtype=torch.float32, device=device)
    bg = torch.tensor(background, dtype=torch.float32, device=device)
    with torch.no_grad():
        image, _ = render(splat, view, k, int(width), int(height), bg, splat.sh_degree, backend)
    image = image.float().clamp(0.0, 1.0).cpu().numpy()
    return {
        "rgb": np.round(image[..., :3] * 255.0).astype(np.uint8),
        "fruit": image[..., 3].copy(),
        "bruise": image[..., 4].copy(),
    }


def render_view(
    splat: GaussianSplat,
    camera: Camera,
    background: tuple[float, float, float] = (1.0, 1.0, 1.0),
    backend: str = "auto",
) -> dict[str, np.ndarray]:
    """`render_pose` from a calibrated camera, at the camera's width x height."""
    return render_pose(
        splat, camera.viewmat(), camera.K, camera.width, camera.height, background, backend
    )


def _fit(array: np.ndarray, height: int, width: int, what: str) -> np.ndarray:
    """A uint8 image or 0/1 mask resized to the render's size (nearest for masks): frames
    may be stored scaled vs the intrinsics. A different aspect ratio means the image does
    not belong to the camera, and is refused."""
    h, w = array.shape[:2]
    if (h, w) == (height, width):
        return array
    if abs(h * width - w * height) > 0.01 * h * width:
        raise FruitSplatError(
            f"{what} is {w}x{h} but its camera renders {width}x{height}, a different aspect "
            "ratio; the images and cameras do not match"
        )
    resample = Image.Resampling.NEAREST if array.ndim == 2 else Image.Resampling.BILINEAR
    return np.asarray(Image.fromarray(array).resize((width, height), resample))


def evaluate_views(
    splat: GaussianSplat,
    cameras: list[Camera],
    images: list[np.ndarray],
    fruit_masks: list[np.ndarray] | None = None,
    bruise_masks: list[np.ndarray] | None = None,
    background: tuple[float, float, float] = (1.0, 1.0, 1.0),
    backend: str = "auto",
) -> dict:
    """Mean and per-view PSNR, fruit IoU and bruise IoU over `cameras`.

    `images` are (H, W, 3) uint8; masks (H, W) bool, 0/1, 0/255 or probabilities (floats
    count above 0.5). The rendered label channels are thresholded at 0.5. A view whose
    ground truth and render both show no bruise scores bruise IoU 1.0 (see `iou`), so
    unbruised views reward a splat that keeps them unbruised instead of being skipped.
    An IoU is None when its masks were not given. Compare PSNR only between runs
    rendered over the same `background`.
    """
    given = {"images": images, "fruit": fruit_masks, "bruise": bruise_masks}
    for what, items in given.items():
        if items is not None and len(items) != len(cameras):
            raise ValueError(f"{len(items)} {what} for {len(cameras)} cameras")
    if not cameras:
        raise FruitSplatError("no views to evaluate the splat on")
    names, psnrs = [], []
    ious: dict[str, list[float]] = {"fruit": [], "bruise": []}
    for i, camera in enumerate(cameras):
        out = render_view(splat, camera, background, backend)
        h, w = out["fruit"].shape
        image = np.asarray(images[i])
        if image.dtype != np.uint8:
            raise ValueError(f"image {camera.name} is {image.dtype}; pass uint8 frames")
        image = _fit(image[..., :3], h, w, f"image {camera.name}")
        names.append(camera.name)
        psnrs.append(psnr(out["rgb"] / 255.0, image / 255.0))
        for key in ious:
            if given[key] is not None:
                target = _as_bool(given[key][i]).astype(np.uint8)
                ious[key].append(iou(out[key], _fit(target, h, w, f"{key} mask {camera.name}")))
    per_view: dict = {"name": names, "psnr": psnrs}
    result: dict = {"psnr": float(np.mean(psnrs))}
    for key, values in ious.items():
        per_view[f"{key}_iou"] = values if given[key] is not None else None
        result[f"{key}_iou"] = float(np.mean(values)) if given[key] is not None else None
    result["per_view"] = per_view
    return result
