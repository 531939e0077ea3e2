"""Tactile preprocessing shared by recording, training and inference.

Every consumer of DenseTact frames goes through these functions so that the
difference image and the contact energy mean exactly the same thing when a
demonstration is recorded, when the policy is trained and when it is run.

The paper's recipe: ``diff = |gray(frame) - gray(reference)| * 8`` clipped to
255, ``g = diff / 255`` and contact energy ``E = sum(g**2)`` at 224x224, with
contact when ``E >= 500`` on either sensor. We write ``E`` as
``REFERENCE_PIXELS * mean(g**2)`` so the threshold holds at any resolution.
Functions are array-in/array-out (no state) so a torch twin can mirror them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

GAIN = 8.0
"""Multiplier on the grey-level difference (the paper's gain)."""

REFERENCE_PIXELS = 224 * 224
"""Pixel count at which the paper states ``E``; our ``E`` is normalised to it."""

TAU = 500.0
"""Contact threshold: E at 224x224 in the paper; our E is normalised to that pixel
count so tau holds at any resolution."""

# (v / 255)**2 for every uint8 value: squaring via a table is exact and cheap.
_SQUARED = (np.arange(256, dtype=np.float64) / 255.0) ** 2
_ONES3 = np.ones(3, dtype=np.float32)


def _check_rgb(name: str, image: np.ndarray) -> None:
    if image.dtype != np.uint8:
        raise ValueError(f"{name} must be uint8, got {image.dtype}")
    if image.ndim < 3 or image.shape[-1] != 3:
        raise ValueError(f"{name} must have shape (..., H, W, 3), got {image.shape}")


def to_gray(image: np.ndarray) -> np.ndarray:
    """Mean of the three channels, the paper's "average channel image difference".

    uint8 (..., H, W, 3) -> float32 (..., H, W). Only uint8 is accepted so that a
    float image in [0, 1] can never be mistaken for grey levels.
    """
    _check_rgb("image", image)
    # A matmul with ones, not ``sum(axis=-1)``: numpy reduces a length-3 axis 12-15x slower
    # (96 px image; BENCHMARKS.md), and sums of three uint8 values are exact integers in
    # float32 either way, so the result is bit-identical.
    return (image.astype(np.float32) @ _ONES3) / np.float32(3.0)


def difference_image(frame: np.ndarray, reference: np.ndarray, gain: float = GAIN) -> np.ndarray:
    """``|gray(frame) - gray(reference)| * gain``, rounded and clipped to uint8.

    frame, reference: uint8 (..., H, W, 3) of the same shape -> uint8 (..., H, W).
    """
    _check_rgb("frame", frame)
    _check_rgb("reference", reference)
    if frame.shape != reference.shape:
        raise ValueError(f"frame and reference shapes differ: {frame.shape} vs {reference.shape}")
    diff = np.abs(to_gray(frame) - to_gray(reference))
    diff *= np.float32(gain)
    np.rint(diff, out=diff)
    np.clip(diff, 0.0, 255.0, out=diff)
    return diff.astype(np.uint8)


def contact_energy(diff: np.ndarray) -> np.ndarray | float:
    """``REFERENCE_PIXELS * mean((diff / 255)**2)`` over the last two axes.

    diff: uint8 (..., H, W) from `difference_image`. Returns a float for a single
    image and a float64 array of shape (...) for a batch.
    """
    if diff.dtype != np.uint8:
        raise ValueError(f"diff must be uint8, got {diff.dtype}")
    if diff.ndim < 2:
        raise ValueError(f"diff must have shape (..., H, W), got {diff.shape}")
    energy = REFERENCE_PIXELS * _SQUARED[diff].mean(axis=(-2, -1))
    return float(energy) if diff.ndim == 2 else energy


def in_contact(energy: np.ndarray | float, tau: float = TAU) -> np.ndarray | bool:
    """Contact decision ``energy >= tau`` (bool for a scalar, bool array otherwise)."""
    decision = np.asarray(energy) >= tau
    return bool(decision) if decision.ndim == 0 else decision


def tactile_energy(
    frame: np.ndarray, reference: np.ndarray, gain: float = GAIN
) -> np.ndarray | float:
    """Contact energy of ``frame`` against ``reference`` (float for one image pair)."""
    return contact_energy(difference_image(frame, reference, gain))


MIN_SENSOR_SIDE = 16
"""Smallest sensor image side (px) taken as a frame: below it, an image is a mistake."""


def read_sensor_image(path: str | Path) -> np.ndarray:
    """A DenseTact frame from an image file as uint8 (H, W, 3), the form every function
    here takes.

    16-bit grey images (common from machine-vision cameras) are scaled to 8 bits (value
    / 257, so full range maps to full range); converting them directly would saturate a
    pressed sensor at 255 and read "no contact". Raises ValueError naming the file when
    it cannot be read or is smaller than `MIN_SENSOR_SIDE`.
    """
    from PIL import Image

    try:
        with Image.open(path) as image:
            if image.mode.startswith("I;16") or image.mode == "I":
                grey = np.asarray(image, dtype=np.float64)
                if grey.max(initial=0) > 65535 or grey.min(initial=0) < 0:
                    raise ValueError(f"{path}: {image.mode} values outside 16 bits")
                rgb = np.repeat(np.round(grey / 257.0).astype(np.uint8)[..., None], 3, -1)
            else:
                rgb = np.asarray(image.convert("RGB"))
    except OSError as err:  # PIL's UnidentifiedImageError included
        raise ValueError(f"cannot read image {path}: {err}") from err
    if min(rgb.shape[:2]) < MIN_SENSOR_SIDE:
        raise ValueError(
            f"{path} is {rgb.shape[1]}x{rgb.shape[0]} px: too small for a sensor frame "
            f"(at least {MIN_SENSOR_SIDE} px a side)"
        )
    return rgb
