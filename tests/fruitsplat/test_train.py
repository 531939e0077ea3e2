"""Splat training on a small simulated turntable scan with known poses and true masks."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from dexfruit.fruitsplat.cameras import read_transforms
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.evaluate import evaluate_views
from dexfruit.fruitsplat.frames import load_image
from dexfruit.fruitsplat.train import (
    TrainConfig,
    View,
    _densify,
    _Trainable,
    bruise_edges,
    initial_splat,
    pixel_footprint,
    quick_config,
    scene_frame,
    train_splat,
)
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit


def _mask(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("L"), dtype=np.float32) / 255.0


@pytest.fixture(scope="module")
def scan_views(tmp_path_factory: pytest.TempPathFactory) -> list[View]:
    out = tmp_path_factory.mktemp("scan")
    scan_fruit("strawberry", "large", 3, out, 6, ScanConfig(frames=16, image_size=64), False)
    views = []
    for cam in read_transforms(out / "transforms.json"):
        stem = cam.name.removeprefix("frame_")
        views.append(
            View(
                cam,
                load_image(cam.image_path),
                _mask(out / "masks" / f"fruit_{stem}.png"),
                _mask(out / "masks" / f"bruise_{stem}.png"),
            )
        )
    return views


def test_scene_frame_finds_the_orbit_centre(scan_views: list[View]) -> None:
    centre, scale = scene_frame([v.camera for v in scan_views])
    # The scan circles the fruit at the world origin, 2.5 fruit lengths away.
    assert np.linalg.norm(centre) < 0.05 * scale
    assert 0.1 < scale < 0.3


def _scores(views: list[View], steps: int) -> tuple[dict, object]:
    config = quick_config(steps=steps, init_gaussians=1500, densify_start=100, seed=1)
    result = train_splat(views, config, progress=False)
    scores = evaluate_views(
        result.splat,
        [v.camera for v in views],
        [v.image for v in views],
        [v.fruit for v in views],
        [v.bruise for v in views],
        background=tuple(result.background),
    )
    return scores, result


def test_training_fits_colour_and_fruit_channel(scan_views: list[View]) -> None:
    untrained, _ = _scores(scan_views, 1)
    trained, result = _scores(scan_views, 300)
    assert trained["psnr"] > untrained["psnr"] + 6.0  # measured: 21.3 -> 32.1 dB
    assert trained["psnr"] > 28.0
    assert trained["fruit_iou"] > 0.9 > untrained["fruit_iou"]
    splat = result.splat
    assert len(splat) == result.history[-1]["n_gaussians"] and len(splat) > 0
    # Returned in the scan's frame (metres, fruit at the origin): within the fruit's size.
    assert torch.linalg.norm(splat.means.mean(0)) < 0.02
    assert torch.isfinite(splat.means).all()
    assert splat.fruit_prob.median() > 0.7


def test_densification_keeps_the_optimiser_state_aligned(scan_views: list[View]) -> None:
    config = TrainConfig(sh_degree=1)
    points = np.random.default_rng(0).normal(size=(50, 3)) * 0.05
    state = _Trainable(initial_splat(points, np.full((50, 3), 0.5), config), config, "cpu")
    loss = sum(p.sum() for p in state.params.values())
    loss.backward()
    state.optimizer.step()
    clone = torch.zeros(50, dtype=torch.bool)
    split = torch.zeros(50, dtype=torch.bool)
    prune = torch.zeros(50, dtype=torch.bool)
    clone[:5], split[5:10], prune[10:13] = True, True, True
    state.grow_and_prune(clone, split, prune)
    assert len(state) == 50 - 5 - 3 + 5 + 10
    for group in state.optimizer.param_groups:
        param = group["params"][0]
        moments = state.optimizer.state[param]
        assert moments["exp_avg"].shape == param.shape
        assert param.shape[0] == len(state)
    split_scale = state.params["log_scales"][-10:].detach()
    original = initial_splat(points, np.full((50, 3), 0.5), config).log_scales[5]
    assert math.isclose(float(split_scale[0, 0]), float(original[0]) - math.log(1.6), abs_tol=1e-2)


def _grid_with_bruised_disc() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A 21 x 21 grid of fruit points (spacing 0.01) bruised within radius 0.05 of the
    centre, plus one non-fruit point on the disc's edge."""
    axis = torch.arange(-10, 11, dtype=torch.float32) * 0.01
    xy = torch.cartesian_prod(axis, axis)
    means = torch.cat([xy, torch.zeros(len(xy), 1)], dim=1)
    means = torch.cat([means, torch.tensor([[0.05, 0.0, 0.0]])])
    radius = means[:, :2].norm(dim=1)
    bruise = torch.where(radius < 0.05, 0.9, 0.05)
    fruit = torch.full((len(means),), 0.95)
    fruit[-1] = 0.05
    return means, fruit, bruise


def test_bruise_edges_are_the_outline_of_the_bruise() -> None:
    means, fruit, bruise = _grid_with_bruised_disc()
    edge = bruise_edges(means, fruit, bruise)
    radius = means[:, :2].norm(dim=1)
    assert edge[(radius - 0.05).abs() < 0.006][:-1].all()  # every point at the outline
    assert not edge[(radius - 0.05).abs() > 0.03].any()  # none deep inside or far outside
    assert not edge[-1]  # not fruit: never an edge
    assert not bruise_edges(means, fruit, torch.full_like(bruise, 0.05)).any()  # no bruise


def test_densify_splits_bruise_edges_down_to_the_pixel_size() -> None:
    means, fruit, bruise = _grid_with_bruised_disc()
    n = len(means)
    config = TrainConfig(sh_degree=0, prune_opacity=0.0)
    splat = initial_splat(means.numpy(), np.full((n, 3), 0.5), config)
    splat.fruit_logits.copy_(torch.logit(fruit))
    splat.bruise_logits.copy_(torch.logit(bruise))
    splat.log_scales.fill_(math.log(0.004))
    no_gradient = torch.zeros(n)
    edge = int(bruise_edges(means, fruit, bruise).sum())
    assert edge > 20

    def grown(config: TrainConfig, pixel_size: float) -> int:
        state = _Trainable(splat, config, "cpu")
        _densify(state, no_gradient, config, extent=0.5, pixel_size=pixel_size)
        return len(state) - n

    assert grown(config, pixel_size=0.004) == edge  # each edge Gaussian split in two
    assert grown(config, pixel_size=0.01) == 0  # already finer than half a pixel
    assert grown(replace(config, split_bruise_edges=False), pixel_size=0.004) == 0


def test_pixel_footprint_is_distance_over_focal(scan_views: list[View]) -> None:
    cameras = [v.camera for v in scan_views]
    viewmats = [c.viewmat() for c in cameras]
    distance = np.linalg.norm(cameras[0].viewmat()[:3, 3])
    expected = distance / cameras[0].K[0, 0]
    assert pixel_footprint(viewmats, cameras) == pytest.approx(expected, rel=0.05)


def test_full_scene_mode_seeds_the_background_too(scan_views: list[View]) -> None:
    config = quick_config(steps=120, init_gaussians=800, densify_start=1000, object_only=False)
    result = train_splat(scan_views, config, progress=False)
    assert len(result.splat) == 2 * 800  # hull seeds + as many random scene seeds
    # The background seeds lie around the fruit, far beyond its ~3 cm radius.
    assert torch.linalg.norm(result.splat.means, dim=1).max() > 0.1
    scores = evaluate_views(
        result.splat,
        [v.camera for v in scan_views],
        [v.image for v in scan_views],
        None,
        None,
        background=tuple(result.background),
    )
    assert scores["psnr"] > 20.0


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a CPU-only machine")
def test_asking_for_cuda_without_a_gpu_fails_clearly(scan_views: list[View]) -> None:
    with pytest.raises(FruitSplatError, match="no CUDA GPU"):
        train_splat(scan_views, quick_config(steps=1, device="cuda"), progress=False)
