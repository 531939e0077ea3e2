"""Appearance statistics of a DenseTact frame, to compare a real sensor with the simulator.

Taken on the inner disc (radius `INNER_DISC` x image side, centred), where every DenseTact
sees its gel and not the rim: colour (mean R, G, B), the large-scale illumination gradient
(grey std), the printed speckle (texture std: grey minus its Gaussian blur of sigma
`TEXTURE_SIGMA_PX`; half-width: the first horizontal lag at which the texture's
autocorrelation falls below 0.5), and, against a reference frame, how much a press changes
the picture (mean absolute grey change, share of pixels changed by more than
`CHANGED_LEVELS`, 99th percentile) with the paper's contact energy. Grey is the mean of the
three channels, as in the contact energy. Pure functions of uint8 RGB arrays, so the same
numbers come from a camera frame on disk and from the synthesis.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.ndimage import gaussian_filter

from dexfruit.tactile.preprocessing import tactile_energy, to_gray

INNER_DISC = 0.4
"""Radius of the region the statistics are taken on, as a fraction of the image side."""
TEXTURE_SIGMA_PX = 3.0
"""Gaussian blur (px) that separates the speckle texture from the illumination."""
CHANGED_LEVELS = 10.0
"""Grey-level change above which a pixel counts as changed by a press."""
QUIET_SHARE = 0.2
"""Share of the inner disc, least changed by the press, on which the pair's noise is taken."""
MAX_LAG = 32
"""Longest autocorrelation lag searched for the speckle half-width (px)."""


@dataclass(frozen=True)
class FrameStatistics:
    """What an undeformed frame looks like (grey levels, pixels)."""

    mean_rgb: tuple[float, float, float]
    grey_std: float
    texture_std: float
    speckle_half_width: int

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ChangeStatistics:
    """How much a press changes the frame against its reference."""

    mean_change: float
    share_over_10: float
    """Share of inner-disc pixels whose grey level changed by more than `CHANGED_LEVELS`."""
    p99_change: float
    contact_energy: float
    """The paper's E (gain 8, normalised to 224 x 224) over the whole image."""
    noise: float
    """Pixel-scale grey difference where the press changed the frame least: the camera
    noise of the pair (robust std of the difference minus its 1 px blur, on the
    `QUIET_SHARE` of the inner disc least changed at the 3 px scale), for fitting the
    synthesis' noise. Below about 1 grey level it mostly shows the press's own dot motion."""

    def as_dict(self) -> dict:
        return asdict(self)


def inner_disc(side: int) -> np.ndarray:
    """(side, side) bool mask of the pixels whose centres lie within the inner disc."""
    centres = np.arange(side) + 0.5 - side / 2.0
    return centres[None, :] ** 2 + centres[:, None] ** 2 < (INNER_DISC * side) ** 2


def _check_frame(name: str, frame: np.ndarray) -> None:
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[-1] != 3:
        raise ValueError(f"{name} must be uint8 (H, W, 3), got {frame.dtype} {frame.shape}")
    if frame.shape[0] != frame.shape[1]:
        raise ValueError(f"{name} must be square (a DenseTact image), got {frame.shape[:2]}")


def speckle_half_width(texture: np.ndarray, mask: np.ndarray) -> int:
    """First x-lag (px) at which the texture's autocorrelation within ``mask`` drops below 0.5."""
    centred = np.where(mask, texture - texture[mask].mean(), 0.0)
    variance = float(np.sum(centred * centred)) / max(int(mask.sum()), 1)
    if variance <= 0.0:
        return 0
    for lag in range(1, min(MAX_LAG, texture.shape[1] - 1) + 1):
        both = mask[:, :-lag] & mask[:, lag:]
        product = centred[:, :-lag] * centred[:, lag:]
        if float(product[both].mean()) / variance < 0.5:
            return lag
    return MAX_LAG


def frame_statistics(frame: np.ndarray) -> FrameStatistics:
    """Colour, illumination gradient and speckle of one frame (uint8 (N, N, 3))."""
    _check_frame("frame", frame)
    mask = inner_disc(frame.shape[0])
    grey = to_gray(frame).astype(np.float64)
    texture = grey - gaussian_filter(grey, TEXTURE_SIGMA_PX, mode="nearest")
    mean_rgb = frame[mask].astype(np.float64).mean(axis=0)
    return FrameStatistics(
        mean_rgb=(float(mean_rgb[0]), float(mean_rgb[1]), float(mean_rgb[2])),
        grey_std=float(grey[mask].std()),
        texture_std=float(texture[mask].std()),
        speckle_half_width=speckle_half_width(texture, mask),
    )


def change_statistics(frame: np.ndarray, reference: np.ndarray) -> ChangeStatistics:
    """How ``frame`` differs from ``reference`` (both uint8 (N, N, 3) of one sensor)."""
    _check_frame("frame", frame)
    _check_frame("reference", reference)
    if frame.shape != reference.shape:
        raise ValueError(f"frame and reference sizes differ: {frame.shape} vs {reference.shape}")
    signed = (to_gray(frame) - to_gray(reference)).astype(np.float64)
    mask = inner_disc(frame.shape[0])
    inner = np.abs(signed[mask])
    broad = np.abs(gaussian_filter(signed, TEXTURE_SIGMA_PX, mode="nearest"))
    quiet = mask & (broad <= np.quantile(broad[mask], QUIET_SHARE))
    fine = (signed - gaussian_filter(signed, 1.0, mode="nearest"))[quiet]
    return ChangeStatistics(
        mean_change=float(inner.mean()),
        share_over_10=float(np.mean(inner > CHANGED_LEVELS)),
        p99_change=float(np.percentile(inner, 99.0)),
        contact_energy=float(tactile_energy(frame, reference)),
        noise=float(1.4826 * np.median(np.abs(fine - np.median(fine)))),
    )


REAL_DENSETACT = (
    FrameStatistics(
        mean_rgb=(42.0, 96.0, 149.0), grey_std=34.0, texture_std=4.3, speckle_half_width=2
    ),
    ChangeStatistics(
        mean_change=5.7,
        share_over_10=0.18,
        p99_change=33.0,
        contact_energy=2800.0,
        noise=float("nan"),
    ),
)
"""A real DenseTact 2.0 (256 x 256): an undeformed frame and a light press against it
(issue #24's measurement; its pixel noise was not measured). The synthesis' defaults are
fitted to these (docs/simulation.md)."""
