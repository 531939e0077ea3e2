"""Bruise % of a splat: the paper's count-based figure and an area-weighted one.

The paper (and the authors' code) keeps the Gaussians that are visible (opacity >= 1/255)
and fruit (P(fruit) > 0.5), optionally inside a box, and reports the share of those with
P(bruise) > 0.3. Counting Gaussians makes that figure depend on how finely the optimiser
happened to split each region: a bruise rendered by many small Gaussians counts more
than the same bruise rendered by a few large ones. We report it for comparison with the
paper and add `bruise_pct_area`, the same share weighted by each Gaussian's covered area.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch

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


def covered_area(splat: GaussianSplat) -> torch.Tensor:
    """(N,) the surface area each Gaussian covers: 2 pi s1 s2 * opacity.

    A Gaussian fitted to a surface is a flat disc whose two largest standard deviations
    s1, s2 span the surface (the third is its thickness). Its alpha over that plane is
    opacity * exp(-r^2 / 2) in the disc's Mahalanobis radius r, and the integral of that
    is 2 pi s1 s2 * opacity: the area it would hide if fully opaque. Splitting a Gaussian
    into smaller ones that cover the same surface keeps the sum, so the weighted share
    does not depend on densification; a faint Gaussian counts only as much as it shows.
    """
    top2 = splat.scales.topk(2, dim=1).values
    return 2.0 * math.pi * top2[:, 0] * top2[:, 1] * splat.opacities


def bruise_metrics(splat: GaussianSplat, thresholds: BruiseThresholds = BruiseThresholds()) -> dict:
    """Bruise % of the kept fruit Gaussians, by count (the paper) and by covered area.

    Percentages are in [0, 100]. With no Gaussian kept as fruit both are 0.0 (and
    n_fruit is 0): "no bruise found" rather than NaN, which JSON cannot hold and which
    would poison a before/after difference; n_fruit says the figure rests on nothing.
    """
    s = splat.detach()
    kept = fruit_mask(s, thresholds)
    bruised = kept & (s.bruise_prob > thresholds.bruise)
    n_fruit, n_bruised = int(kept.sum()), int(bruised.sum())
    area = covered_area(s).double()
    area_fruit = float(area[kept].sum())
    return {
        "bruise_pct": 100.0 * n_bruised / n_fruit if n_fruit else 0.0,
        "bruise_pct_area": 100.0 * float(area[bruised].sum()) / area_fruit if area_fruit else 0.0,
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
