"""The CUDA path: gsplat's fused projection and tile rasterizer, split for geometry_channels.

It calls gsplat's building blocks (the ones ``gsplat.rasterization`` chains) rather than
``gsplat.rasterization`` itself, for two reasons: ``meta["means2d"]`` there is (1, N, 2), and
an (N, 2) view of it handed to the caller would get no gradient from ``retain_grad`` (the
render reads the base, not the view), whereas here the render reads our (N, 2) tensor; and
the second, stop-grad render for the mask channels reuses the first one's tile lists.
gsplat is imported inside the function so that CPU-only installs never load its CUDA code.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from dexfruit.fruitsplat.rasterize.projection import EPS2D, NEAR_PLANE

TILE = 16


def rasterize_gsplat(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmat: Tensor,
    K: Tensor,
    width: int,
    height: int,
    background: Tensor,
    geometry_channels: int,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """(image over background, alpha, means2d, radii, depths), as ``rasterize`` documents."""
    from gsplat import (
        fully_fused_projection,
        isect_offset_encode,
        isect_tiles,
        rasterize_to_pixels,
    )

    radii, means2d, depths, conics, _ = fully_fused_projection(
        means,
        None,
        quats,
        scales,
        viewmat[None],
        K[None],
        width,
        height,
        eps2d=EPS2D,
        near_plane=NEAR_PLANE,
        packed=False,
        opacities=opacities,
    )
    means2d = means2d[0]  # (N, 2): what the renders below read, so retain_grad works on it
    tiles_x, tiles_y = math.ceil(width / TILE), math.ceil(height / TILE)
    _, isect_ids, flatten_ids = isect_tiles(
        means2d[None], radii, depths, TILE, tiles_x, tiles_y, n_images=1
    )
    offsets = isect_offset_encode(isect_ids, 1, tiles_x, tiles_y).reshape(1, tiles_y, tiles_x)

    def render(m2d: Tensor, con: Tensor, cols: Tensor, opac: Tensor, bg: Tensor) -> tuple:
        image, alpha = rasterize_to_pixels(
            m2d[None],
            con,
            cols[None],
            opac[None],
            width,
            height,
            TILE,
            offsets,
            flatten_ids,
            backgrounds=bg[None],
        )
        return image[0], alpha[0, ..., 0]

    k = geometry_channels
    if k > 0:
        image, alpha = render(means2d, conics, colors[:, :k], opacities, background[:k])
    else:  # one dummy channel only to get alpha (gsplat renders at least one channel)
        image, alpha = render(means2d, conics, colors[:, :1] * 0, opacities, background[:1] * 0)
        image = image[..., :0]
    if k < colors.shape[1]:
        masks, _ = render(
            means2d.detach(), conics.detach(), colors[:, k:], opacities.detach(), background[k:]
        )
        image = torch.cat((image, masks), dim=-1)
    radii = radii[0].amax(dim=-1)  # gsplat 1.5: per-axis 3.33-sigma (opacity-aware) extents
    return image, alpha, means2d, radii, depths[0]
