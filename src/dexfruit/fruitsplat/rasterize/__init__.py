"""Gaussian rasterization for FruitSplat: one entry point, three interchangeable backends.

    rasterize(...) -> Render(image, alpha, means2d, radii, depths)

- "cpu": our numba tile rasterizer with a hand-written backward (cpu.py), the default on CPU;
- "cuda": gsplat's CUDA kernels (cuda.py), the default for CUDA tensors;
- "dense": every pixel x every Gaussian in torch (dense.py), the readable reference.

All follow 3DGS / gsplat conventions (projection.py), so a splat trained with one renders
the same with the others. ``geometry_channels`` lets the mask channels (fruit, bruise)
learn their per-Gaussian values without pulling the geometry that the RGB channels fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from dexfruit.fruitsplat.rasterize.cpu import FusedProjection, rasterize_tiles
from dexfruit.fruitsplat.rasterize.dense import rasterize_dense
from dexfruit.fruitsplat.rasterize.projection import depth_order, project
from dexfruit.fruitsplat.rasterize.sh import spherical_harmonics

BACKENDS = ("auto", "cpu", "cuda", "dense")


@dataclass
class Render:
    """One rendered view."""

    image: Tensor
    """(H, W, C) colour composited over the background."""
    alpha: Tensor
    """(H, W) accumulated opacity."""
    means2d: Tensor
    """(N, 2) projected centres in pixels; ``retain_grad()`` it before backward to get the
    2D positional gradient that densification uses (same semantics on every backend)."""
    radii: Tensor
    """(N,) int screen radius in pixels, 0 where the Gaussian is culled: ceil(3 sqrt(largest
    eigenvalue)) on cpu/dense; on cuda gsplat 1.5's larger per-axis 3.33-sigma extent."""
    depths: Tensor
    """(N,) camera-space z."""


def _over_background(
    premult: Tensor, alpha: Tensor, background: Tensor, geometry_channels: int
) -> Tensor:
    """Composite over the background; mask channels see alpha without its geometry gradient."""
    k = geometry_channels
    geo = premult[..., :k] + (1.0 - alpha)[..., None] * background[:k]
    rest = premult[..., k:] + (1.0 - alpha.detach())[..., None] * background[k:]
    return torch.cat((geo, rest), dim=-1)


def rasterize(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    background: Tensor | None = None,
    geometry_channels: int | None = None,
    backend: str = "auto",
) -> Render:
    """Render N Gaussians (activated scales and opacities, any-norm wxyz quats) with C colour
    channels through a world->camera OpenCV ``viewmat`` and pinhole ``K``.

    ``geometry_channels=k``: only channels < k send gradient to means, quats, scales and
    opacities; channels >= k train only their own colour values. None: all channels do.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown rasterizer backend {backend!r}; choose one of {BACKENDS}")
    if backend == "auto":
        backend = "cuda" if means.is_cuda else "cpu"
    if backend == "cuda" and not means.is_cuda:
        raise ValueError("backend 'cuda' needs CUDA tensors; use backend 'cpu' for CPU tensors")
    if backend != "cuda" and means.is_cuda:
        raise ValueError(f"backend {backend!r} runs on CPU tensors; use 'cuda' for CUDA tensors")
    n_ch = colors.shape[1]
    k = n_ch if geometry_channels is None else geometry_channels
    if not 0 <= k <= n_ch:
        raise ValueError(f"geometry_channels must be in 0..{n_ch}, got {geometry_channels}")
    if background is None:
        background = torch.zeros(n_ch, dtype=colors.dtype, device=colors.device)

    if backend == "cuda":
        from dexfruit.fruitsplat.rasterize.cuda import rasterize_gsplat

        image, alpha, means2d, radii, depths = rasterize_gsplat(
            means, quats, scales, opacities, colors, viewmat, K, width, height, background, k
        )
        return Render(image, alpha, means2d, radii, depths)

    if backend == "cpu" and not (viewmat.requires_grad or K.requires_grad):
        means2d, conics, radii, valid = FusedProjection.apply(
            means, quats, scales, viewmat, K, width, height
        )
        depths = means @ viewmat[2, :3] + viewmat[2, 3]
    else:  # the dense reference, or a camera being optimised: torch autograd
        proj = project(means, quats, scales, viewmat, K, width, height)
        means2d, conics, radii, valid, depths = (
            proj.means2d,
            proj.conics,
            proj.radii,
            proj.valid,
            proj.depths,
        )
    order = depth_order(depths, valid)
    if backend == "cpu":
        premult, alpha = rasterize_tiles(
            means2d, conics, colors, opacities, order, width, height, k
        )
    else:
        args = (order, width, height)
        premult, alpha = rasterize_dense(means2d, conics, colors[:, :k], opacities, *args)
        if k < n_ch:
            geometry = (means2d.detach(), conics.detach())
            masks, _ = rasterize_dense(*geometry, colors[:, k:], opacities.detach(), *args)
            premult = torch.cat((premult, masks), dim=-1)
    image = _over_background(premult, alpha, background, k)
    return Render(image, alpha, means2d, radii, depths)


__all__ = ["BACKENDS", "Render", "rasterize", "spherical_harmonics"]
