"""Render a splat from one camera: colour plus its fruit and bruise probability channels.

The one rendering path that training, evaluation, previews and reports share.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F

from dexfruit.fruitsplat.rasterize import rasterize, spherical_harmonics
from dexfruit.fruitsplat.splat import GaussianSplat


def render(
    splat: GaussianSplat,
    viewmat: torch.Tensor,
    k: torch.Tensor,
    width: int,
    height: int,
    background: torch.Tensor,
    sh_degree: int,
    backend: str = "auto",
) -> tuple[torch.Tensor, Any]:
    """(H, W, 5) render: RGB over `background`, then the fruit and bruise probabilities.

    The two label channels see the geometry detached (`geometry_channels=3`), so their
    losses move only the logits: the paper's stop-gradient.
    """
    c2w_t = -viewmat[:3, :3].T @ viewmat[:3, 3]
    dirs = F.normalize(splat.means.detach() - c2w_t, dim=-1)
    rgb = spherical_harmonics(sh_degree, dirs, splat.sh)
    colours = torch.cat([rgb, splat.fruit_prob[:, None], splat.bruise_prob[:, None]], dim=-1)
    bg = torch.cat([background, background.new_zeros(2)])
    out = rasterize(
        splat.means,
        splat.quats,
        splat.scales,
        splat.opacities,
        colours,
        viewmat,
        k,
        width,
        height,
        background=bg,
        geometry_channels=3,
        backend=backend,
    )
    return out.image, out
