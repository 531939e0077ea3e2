"""The Gaussian splat: the one container that training, export, analysis and reports share.

Parameters are stored unconstrained, as 3DGS and gsplat do (log scales, opacity and
class logits, unnormalised quaternions), so that the optimiser works on them directly;
the properties give the activated values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch

SH_C0 = 0.28209479177387814
"""Zeroth spherical-harmonic basis constant: colour = SH_C0 * f_dc + 0.5."""


@dataclass
class GaussianSplat:
    means: torch.Tensor
    """(N, 3) centres, world units."""
    quats: torch.Tensor
    """(N, 4) rotations, w-first, any norm."""
    log_scales: torch.Tensor
    """(N, 3) log of the standard deviations along the rotated axes."""
    opacity_logits: torch.Tensor
    """(N,) logit of the opacity."""
    sh: torch.Tensor
    """(N, K, 3) spherical-harmonic colour coefficients, K = (degree + 1)^2; [:, 0] = f_dc."""
    fruit_logits: torch.Tensor
    """(N,) logit of P(this Gaussian is fruit)."""
    bruise_logits: torch.Tensor
    """(N,) logit of P(this Gaussian is bruised fruit surface)."""

    def __post_init__(self) -> None:
        n = self.means.shape[0]
        for f in fields(self):
            value = getattr(self, f.name)
            if value.shape[0] != n:
                raise ValueError(f"{f.name} has {value.shape[0]} rows, means has {n}")
        degree = math.isqrt(self.sh.shape[1]) - 1
        if (degree + 1) ** 2 != self.sh.shape[1]:
            raise ValueError(f"sh has {self.sh.shape[1]} coefficients, not a square number")

    def __len__(self) -> int:
        return self.means.shape[0]

    @property
    def sh_degree(self) -> int:
        return math.isqrt(self.sh.shape[1]) - 1

    @property
    def scales(self) -> torch.Tensor:
        return self.log_scales.exp()

    @property
    def opacities(self) -> torch.Tensor:
        return torch.sigmoid(self.opacity_logits)

    @property
    def fruit_prob(self) -> torch.Tensor:
        return torch.sigmoid(self.fruit_logits)

    @property
    def bruise_prob(self) -> torch.Tensor:
        return torch.sigmoid(self.bruise_logits)

    @property
    def base_colors(self) -> torch.Tensor:
        """(N, 3) view-independent colour in [0, 1] (the SH degree-0 term)."""
        return (SH_C0 * self.sh[:, 0] + 0.5).clamp(0.0, 1.0)

    def tensors(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def select(self, keep: torch.Tensor) -> GaussianSplat:
        """The Gaussians where the boolean mask `keep` (N,) is true."""
        return GaussianSplat(**{k: v[keep] for k, v in self.tensors().items()})

    def detach(self) -> GaussianSplat:
        return GaussianSplat(**{k: v.detach().cpu() for k, v in self.tensors().items()})
