"""Bruise % of a splat: the paper's count-based figure and an area-weighted one.

The paper (and the authors' code) keeps the Gaussians that are visible (opacity >= 1/255)
and fruit (P(fruit) > 0.5), optionally inside a box, and reports the share of those with
P(bruise) > 0.3. Counting Gaussians makes that figure depend on how finely the optimiser
happened to split each region: a bruise rendered by many small Gaussians counts more
than the same bruise rendered by a few large ones, and hidden Gaussians inside the fruit
count as much as its skin. We report it for comparison with the paper and add
`bruise_pct_area`, the same share weighted by the surface area each Gaussian shows.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from dexfruit.fruitsplat.cameras import look_at
from dexfruit.fruitsplat.rasterize import rasterize
from dexfruit.fruitsplat.splat import GaussianSplat

METRIC_KEYS = ("bruise_pct", "bruise_pct_area")


@dataclass(frozen=True)
class BruiseThresholds:
    """Which Gaussians count as fruit, and which of those as bruised."""

    fruit: float = 0.5
    """Keep Gaussians with P(fruit) strictly above this."""
    bruise: float = 0.3
    """A kept Gaussian is bruised when P(bruise) is strictly above this (the authors' 0.3)."""
    min_opacity: float = 1 / 255
    """Keep Gaussians with opacity at least this (below it a Gaussian is invisible)."""
    box: float | None = None
    """Half-size of a cube centred on the world origin (world units) that kept Gaussians'
    centres must lie in (inclusive); None keeps them wherever they are."""

    def __post_init__(self) -> None:
        for name in ("fruit", "bruise", "min_opacity"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"threshold {name} must be in [0, 1], got {value}")
        if self.box is not None and not self.box > 0.0:
            raise ValueError(f"box half-size must be positive or None, got {self.box}")


def fruit_mask(splat: GaussianSplat, thresholds: BruiseThresholds) -> torch.Tensor:
    """(N,) bool: the Gaussians kept as fruit surface."""
    keep = (splat.opacities >= thresholds.min_opacity) & (splat.fruit_prob > thresholds.fruit)
    if thresholds.box is not None:
        keep &= (splat.means.abs() <= thresholds.box).all(dim=1)
    return keep


SPHERE_VIEWS = 42
"""Virtual views of the fruit for `shown_area`, evenly spread over a sphere."""
VIEW_PIXELS = 128
"""Their width and height; the fruit spans ~80 % of it."""


def sphere_viewmats(centre: np.ndarray, distance: float, n: int) -> list[np.ndarray]:
    """n (4, 4) OpenCV world->camera matrices on a Fibonacci sphere, looking at `centre`."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    ring = np.sqrt(1.0 - z**2)
    outward = np.stack([ring * np.cos(phi), ring * np.sin(phi), z], axis=1)
    z_up, y_up = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    return [
        look_at(centre + d * distance, centre, z_up if abs(d[2]) < 0.9 else y_up) for d in outward
    ]


def enclosing_sphere(splat: GaussianSplat) -> tuple[torch.Tensor, float]:
    """Centre and radius of a sphere that holds the splat, for framing virtual views.

    Median centre; radius the 98th percentile of centre distance plus three standard
    deviations of each Gaussian, so a few stray Gaussians neither move the centre nor blow
    the fruit down to a dot.
    """
    centre = splat.means.median(dim=0).values
    extent = (splat.means - centre).norm(dim=1) + 3.0 * splat.scales.max(dim=1).values
    return centre, max(float(extent.quantile(0.98)), 1e-6)


def shown_area(
    splat: GaussianSplat, views: int = SPHERE_VIEWS, size: int = VIEW_PIXELS
) -> torch.Tensor:
    """(N,) the image area, in pixels summed over `views` virtual views evenly spread on a
    sphere around the splat, that each Gaussian shows: its alpha-compositing weight.

    This is the surface each Gaussian accounts for, seen from every side alike. A Gaussian
    hidden inside the fruit shows ~0 and one behind a half-transparent layer shows only
    its share; splitting a Gaussian into smaller ones that render the same image keeps
    the sum. (The weights are the gradient of the rendered image of a one-channel splat
    of ones with respect to those ones, so any rasterizer backend gives them.)
    """
    s = splat.detach()
    n = len(s.means)
    if n == 0:
        return s.means.new_zeros(0)
    centre, radius = enclosing_sphere(s)
    focal = 100.0
    distance = radius * focal / (0.4 * size) + radius  # outside the splat, ~80 % of the frame
    k = torch.tensor(
        [[focal, 0.0, size / 2], [0.0, focal, size / 2], [0.0, 0.0, 1.0]], device=s.means.device
    )
    total = s.means.new_zeros(n)
    for viewmat_np in sphere_viewmats(centre.double().cpu().numpy(), distance, views):
        viewmat = torch.as_tensor(viewmat_np, dtype=torch.float32, device=s.means.device)
        ones = s.means.new_ones(n, 1).requires_grad_(True)
        out = rasterize(
            s.means,
            s.quats,
            s.scales,
            s.opacities,
            ones,
            viewmat,
            k,
            size,
            size,
            background=s.means.new_zeros(1),
            geometry_channels=0,
        )
        out.image.sum().backward()
        total += ones.grad[:, 0]
    return total


def bruise_metrics(splat: GaussianSplat, thresholds: BruiseThresholds = BruiseThresholds()) -> dict:
    """Bruise % of the kept fruit Gaussians, by count (the paper) and by the surface area
    they show (`shown_area` of the kept Gaussians rendered on their own, so neither the
    background nor anything else in a full-scene splat hides the fruit).

    Percentages are in [0, 100]. With no Gaussian kept as fruit both are 0.0 (and
    n_fruit is 0): "no bruise found" rather than NaN, which JSON cannot hold and which
    would poison a before/after difference; n_fruit says the figure rests on nothing.
    """
    s = splat.detach()
    kept = fruit_mask(s, thresholds)
    bruised = kept & (s.bruise_prob > thresholds.bruise)
    n_fruit, n_bruised = int(kept.sum()), int(bruised.sum())
    area = shown_area(s.select(kept)).double()
    area_bruised = float(area[bruised[kept]].sum())
    # Total = bruised + clean (not area.sum(), summed in another order) and the ratio taken
    # before the * 100, so that an all-bruised fruit is 100 %, not 100.00000000000001 %.
    area_fruit = area_bruised + float(area[~bruised[kept]].sum())
    return {
        "bruise_pct": 100.0 * n_bruised / n_fruit if n_fruit else 0.0,
        "bruise_pct_area": 100.0 * (area_bruised / area_fruit) if area_fruit else 0.0,
        "n_gaussians": len(s),
        "n_fruit": n_fruit,
        "n_bruised": n_bruised,
        "thresholds": asdict(thresholds),
    }


def compare_metrics(pre: dict, post: dict) -> dict:
    """Before vs after handling: both metric dicts and post - pre for both bruise %.

    Raises ValueError when the two were computed with different thresholds, since their
    difference would then measure the thresholds, not the handling.
    """
    if pre.get("thresholds") != post.get("thresholds"):
        raise ValueError(
            f"pre and post metrics use different thresholds ({pre.get('thresholds')} vs "
            f"{post.get('thresholds')}); recompute both with the same ones"
        )
    return {
        "pre": dict(pre),
        "post": dict(post),
        "delta": {key: post[key] - pre[key] for key in METRIC_KEYS},
    }
