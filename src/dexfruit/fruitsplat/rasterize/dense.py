"""The dense reference rasterizer: every pixel against every depth-sorted Gaussian, in torch.

Slow (memory and time grow as pixels x Gaussians) but short enough to check by eye, and
autograd gives its gradients for free; the CPU kernel and gsplat are tested against it.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from dexfruit.fruitsplat.rasterize.projection import ALPHA_MAX, ALPHA_MIN, T_MIN

CHUNK_ELEMENTS = 4_000_000
"""Pixel x Gaussian pairs per chunk; larger scenes are split over pixels and checkpointed."""


def _composite(
    pix: Tensor, means2d: Tensor, conics: Tensor, colors: Tensor, opacities: Tensor
) -> tuple[Tensor, Tensor]:
    """(P, C) premultiplied colour and (P,) alpha at ``pix`` (P, 2) for nearest-first Gaussians."""
    dx = means2d[None, :, 0] - pix[:, None, 0]
    dy = means2d[None, :, 1] - pix[:, None, 1]
    a, b, c = conics.unbind(-1)
    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    alpha = torch.clamp_max(opacities * torch.exp(-sigma), ALPHA_MAX)
    alpha = torch.where(alpha >= ALPHA_MIN, alpha, torch.zeros_like(alpha))
    # Early stop: a Gaussian that would take transmittance below T_MIN ends the pixel's list.
    keep = torch.cumprod(1.0 - alpha.detach(), dim=1) >= T_MIN
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    trans = torch.cumprod(1.0 - alpha, dim=1)
    weights = alpha * trans / (1.0 - alpha)  # alpha_i * T before Gaussian i
    return weights @ colors, 1.0 - torch.prod(1.0 - alpha, dim=1)


def rasterize_dense(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    order: Tensor,
    width: int,
    height: int,
) -> tuple[Tensor, Tensor]:
    """(H, W, C) premultiplied image and (H, W) alpha of the Gaussians ``order`` lists (nearest
    first); the background is composited by the caller."""
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=means2d.dtype),
        torch.arange(width, dtype=means2d.dtype),
        indexing="ij",
    )
    pix = torch.stack((xs.reshape(-1), ys.reshape(-1)), dim=-1) + 0.5
    args = (means2d[order], conics[order], colors[order], opacities[order])
    chunk = max(1, CHUNK_ELEMENTS // max(1, order.numel()))
    if chunk >= pix.shape[0]:
        image, alpha = _composite(pix, *args)
    else:
        parts = [checkpoint(_composite, p, *args, use_reentrant=False) for p in pix.split(chunk)]
        image = torch.cat([p[0] for p in parts])
        alpha = torch.cat([p[1] for p in parts])
    return image.reshape(height, width, -1), alpha.reshape(height, width)
