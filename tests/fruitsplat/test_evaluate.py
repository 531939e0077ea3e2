"""Evaluation: PSNR and IoU definitions, and renders that follow the camera conventions."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dexfruit.fruitsplat.cameras import Camera, intrinsics
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.evaluate import evaluate_views, iou, psnr, render_view
from dexfruit.fruitsplat.rasterize import spherical_harmonics
from dexfruit.fruitsplat.splat import GaussianSplat

W, H = 48, 40


def blob_splat(means: list[list[float]], sh: torch.Tensor, bruise: list[float]) -> GaussianSplat:
    """Round, nearly opaque Gaussians of std 0.05."""
    n = len(means)
    return GaussianSplat(
        means=torch.tensor(means),
        quats=torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1),
        log_scales=torch.full((n, 3), math.log(0.05)),
        opacity_logits=torch.full((n,), 6.0),
        sh=sh,
        fruit_logits=torch.full((n,), 6.0),
        bruise_logits=torch.logit(torch.tensor(bruise)),
    )


def camera_at(eye: list[float], name: str = "view") -> Camera:
    """An OpenGL camera-to-world at `eye` looking at the origin, world +z up (or +y if on z)."""
    eye_v = np.asarray(eye, dtype=np.float64)
    back = eye_v / np.linalg.norm(eye_v)  # OpenGL camera z points away from the target
    up = np.array([0.0, 1.0, 0.0]) if abs(back[2]) > 0.99 else np.array([0.0, 0.0, 1.0])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, np.cross(back, right), back], axis=1)
    c2w[:3, 3] = eye_v
    return Camera(name, Path(f"{name}.png"), intrinsics(40.0, 40.0, W / 2, H / 2), W, H, c2w)


def test_psnr() -> None:
    a = np.zeros((4, 4, 3))
    assert psnr(a, a + 0.1) == pytest.approx(20.0)
    assert psnr(a, a) == 100.0  # identical: capped so JSON stays finite
    with pytest.raises(ValueError):
        psnr(a, np.zeros((4, 3, 3)))


def test_iou() -> None:
    pred = np.array([[0.9, 0.6], [0.2, 0.1]])
    assert iou(pred, np.array([[1, 0], [1, 0]], np.uint8)) == pytest.approx(1 / 3)
    assert iou(pred, np.array([[255, 255], [0, 0]], np.uint8)) == 1.0
    assert iou(pred, np.array([[0.7, 0.4], [0.0, 0.0]])) == pytest.approx(0.5)  # float: > 0.5
    assert iou(pred, np.array([[True, True], [False, False]]), threshold=0.7) == 0.5
    empty = np.zeros((2, 2))
    assert iou(empty, empty) == 1.0  # nothing predicted, nothing there: correct
    assert iou(empty, np.eye(2, dtype=bool)) == 0.0


def centroid(weight: np.ndarray) -> np.ndarray:
    """(row, col) of a weight image, in pixel-centre coordinates (pixel j spans [j, j + 1])."""
    rows, cols = np.indices(weight.shape) + 0.5
    return np.array([(rows * weight).sum(), (cols * weight).sum()]) / weight.sum()


def test_render_view_follows_camera_conventions() -> None:
    """World +x is image right and +z image up for a camera on -y looking at the origin."""
    sh = torch.zeros(1, 1, 3)
    sh[0, 0] = torch.tensor([1.7, -1.7, -1.7])  # red
    cam = camera_at([0.0, -2.0, 0.0])
    right = render_view(blob_splat([[0.3, 0.0, 0.0]], sh, [0.9]), cam)
    top = render_view(blob_splat([[0.0, 0.0, 0.3]], sh, [0.01]), cam)
    assert right["rgb"].shape == (H, W, 3) and right["rgb"].dtype == np.uint8
    assert right["fruit"].shape == right["bruise"].shape == (H, W)
    # Pinhole: 0.3 off-axis at depth 2 lands 40 * 0.3 / 2 = 6 px from the principal point.
    np.testing.assert_allclose(centroid(right["fruit"]), [H / 2, W / 2 + 6], atol=0.1)
    np.testing.assert_allclose(centroid(top["fruit"]), [H / 2 - 6, W / 2], atol=0.1)
    i, j = H // 2, W // 2 + 6  # 0.7 px off the centre: alpha 0.78 over white
    assert right["bruise"][i, j] > 0.6 and top["bruise"].max() < 0.05
    assert right["rgb"][i, j, 0] > 240 and right["rgb"][i, j, 1:].max() < 80
    assert right["fruit"][0, 0] == 0.0 and tuple(right["rgb"][0, 0]) == (255, 255, 255)


def test_render_view_uses_view_direction_for_sh() -> None:
    """A degree-1 colour seen from opposite sides differs, as the SH of camera -> Gaussian."""
    sh = torch.zeros(1, 4, 3)
    sh[0, 3] = torch.tensor([0.8, 0.0, -0.8])  # varies with the x of the view direction
    splat = blob_splat([[0.0, 0.0, 0.0]], sh, [0.01])
    for eye in ([2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]):
        out = render_view(splat, camera_at(eye), background=(0.0, 0.0, 0.0))
        direction = -torch.tensor([eye])
        expected = spherical_harmonics(1, direction, sh)[0] * out["fruit"][H // 2, W // 2]
        centre = out["rgb"][H // 2, W // 2] / 255.0
        np.testing.assert_allclose(centre, expected.numpy(), atol=2 / 255)
    assert abs(expected[0] - expected[2]) > 0.5  # the two sides are far apart


def test_evaluate_views_on_its_own_renders() -> None:
    sh = torch.zeros(2, 1, 3)
    splat = blob_splat([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]], sh, [0.9, 0.01])
    cams = [camera_at([0.0, -2.0, 0.0], "front"), camera_at([0.0, 2.0, 0.0], "back")]
    renders = [render_view(splat, cam) for cam in cams]
    images = [r["rgb"] for r in renders]
    fruit = [r["fruit"] > 0.5 for r in renders]
    bruise = [r["bruise"] > 0.5 for r in renders]
    result = evaluate_views(splat, cams, images, fruit, bruise)
    assert result["psnr"] == 100.0 and result["fruit_iou"] == result["bruise_iou"] == 1.0
    assert result["per_view"]["name"] == ["front", "back"]

    # GT says nothing is bruised in either view: the bruised blob now costs IoU 0 in both.
    no_bruise = [np.zeros((H, W), bool)] * 2
    result = evaluate_views(splat, cams, images, None, no_bruise)
    assert result["bruise_iou"] == 0.0 and result["fruit_iou"] is None
    assert result["per_view"]["fruit_iou"] is None

    # An unbruised splat against unbruised GT: empty vs empty is a perfect 1.0.
    clean = blob_splat([[0.3, 0.0, 0.0], [-0.3, 0.0, 0.0]], sh, [0.01, 0.01])
    assert evaluate_views(clean, cams, images, None, no_bruise)["bruise_iou"] == 1.0

    darker = [np.clip(im.astype(int) - 20, 0, 255).astype(np.uint8) for im in images]
    assert evaluate_views(splat, cams, darker)["psnr"] == pytest.approx(
        psnr(0.0, 20 / 255), abs=0.5
    )


def test_evaluate_views_resizes_scaled_frames_and_refuses_wrong_aspect() -> None:
    splat = blob_splat([[0.0, 0.0, 0.0]], torch.zeros(1, 1, 3), [0.01])
    cam = camera_at([0.0, -2.0, 0.0])
    out = render_view(splat, cam)
    double = np.repeat(np.repeat(out["rgb"], 2, 0), 2, 1)
    mask = np.repeat(np.repeat(out["fruit"] > 0.5, 2, 0), 2, 1)
    result = evaluate_views(splat, [cam], [double], [mask])
    assert result["psnr"] > 40 and result["fruit_iou"] > 0.95
    with pytest.raises(FruitSplatError, match="aspect ratio"):
        evaluate_views(splat, [cam], [out["rgb"][:, : W // 2]])
    with pytest.raises(ValueError, match="2 images for 1 cameras"):
        evaluate_views(splat, [cam], [out["rgb"]] * 2)


def test_evaluate_views_refuses_float_frames() -> None:
    splat = blob_splat([[0.0, 0.0, 0.0]], torch.zeros(1, 1, 3), [0.01])
    with pytest.raises(ValueError, match="uint8"):
        evaluate_views(splat, [camera_at([0.0, -2.0, 0.0])], [np.ones((H, W, 3))])
