"""Min/max scaling of pose and action to [-1, 1], fitted on the training episodes.

Lives inside the policy (as in Diffusion Policy) so a checkpoint carries its own scaling
and callers pass and receive real units. Dimensions already on a unit scale (the 6-D
rotation) pass through unscaled, as Diffusion Policy's image tasks leave rotations: a
rotation entry that spans 1e-4 over the data (tilt noise of a top-down tool) would
otherwise be scaled by 1e4, turning numerical noise into full-scale inputs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from dexfruit.rotations import POSE_DIM

CONSTANT_RANGE = 1e-4
"""Dimensions whose range is below this are treated as constant: they map to 0 and back
to their fitted value (exactly) instead of being divided by (almost) zero."""


class MinMaxNormalizer(nn.Module):
    """Per-dimension affine map of [min, max] onto [-1, 1]; stats are buffers (saved).

    ``unscaled`` dimensions are passed through as they are (still returned exactly at
    their fitted value when constant). With ``steps``, every step of a chunk has its own
    range (stats (steps, dim)): relative actions one step ahead span millimetres where
    fifteen steps ahead they span the workspace, and one range for all would spend the
    network's precision on the far steps it never executes.
    """

    def __init__(
        self, dim: int = POSE_DIM, unscaled: Sequence[int] = (), steps: int | None = None
    ) -> None:
        super().__init__()
        shape = (dim,) if steps is None else (steps, dim)
        self.register_buffer("minimum", -torch.ones(shape))
        self.register_buffer("maximum", torch.ones(shape))
        mask = torch.zeros(dim, dtype=torch.bool)
        mask[list(unscaled)] = True
        self.register_buffer("unscaled", mask, persistent=False)  # set by the model, not data

    @torch.no_grad()
    def fit(self, values: np.ndarray | torch.Tensor) -> MinMaxNormalizer:
        """Fit on (N, dim) samples (all training steps), or (N, steps, dim) with ``steps``."""
        data = torch.as_tensor(np.asarray(values), dtype=torch.float32)
        data = data.reshape(-1, *self.minimum.shape)
        self.minimum.copy_(data.min(dim=0).values)
        self.maximum.copy_(data.max(dim=0).values)
        return self

    @property
    def dim(self) -> int:
        return self.minimum.shape[-1]

    def _scale_offset(self) -> tuple[torch.Tensor, torch.Tensor]:
        span = self.maximum - self.minimum
        constant = span < CONSTANT_RANGE
        scale = torch.where(constant, torch.ones_like(span), 2.0 / span.clamp_min(CONSTANT_RANGE))
        centre = (self.maximum + self.minimum) / 2
        scale = torch.where(self.unscaled, torch.ones_like(scale), scale)
        centre = torch.where(self.unscaled, torch.zeros_like(centre), centre)
        return scale, centre

    def normalize(self, x: torch.Tensor) -> torch.Tensor:
        scale, centre = self._scale_offset()
        return (x - centre) * scale

    def unnormalize(self, y: torch.Tensor) -> torch.Tensor:
        """Back to real units; constant dimensions return their fitted value exactly (the
        data never moved there, so anything a network predicts there is noise)."""
        scale, centre = self._scale_offset()
        constant = (self.maximum - self.minimum) < CONSTANT_RANGE
        fitted = (self.maximum + self.minimum) / 2
        return torch.where(constant, fitted, y / scale + centre)

    def stats(self) -> dict[str, list[float]]:
        """JSON-able stats (written beside the weights for people to read)."""
        return {
            "min": self.minimum.tolist(),
            "max": self.maximum.tolist(),
            "unscaled": self.unscaled.tolist(),
        }
