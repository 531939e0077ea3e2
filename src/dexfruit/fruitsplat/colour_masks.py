"""The masks that need no model: fruit by colour against a plain backdrop, bruises by
discolouration of the skin.

Kept apart from `masks` (the provider registry) and free of any other DexFruit import, so
that model-based maskers and their trainers (`bruise_unet` uses the colour fruit mask to
crop its training frames) can import these without an import circle.
"""

from __future__ import annotations

import cv2
import numpy as np


def _disk(size: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Background = what is reachable from the border; everything else is filled."""
    padded = np.pad(mask.astype(np.uint8), 1)
    flood = padded.copy()
    cv2.floodFill(flood, None, (0, 0), 1)
    return (padded | (1 - flood))[1:-1, 1:-1].astype(bool)


def _largest_component(mask: np.ndarray) -> np.ndarray:
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.zeros(mask.shape, bool)
    return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


class ColourFruitMasker:
    """The fruit = the largest blob that differs in colour from the backdrop.

    The backdrop colour is the median of the image border (the fruit is centred and does not
    touch it); a pixel is fruit where its CIELAB distance from that colour exceeds
    `threshold` (lightness counted at `lightness_weight`, so soft shadows on the backdrop
    are not fruit, while dark fruit on a light backdrop still is). Cleaned by an opening
    and closing, holes filled, largest connected component kept.

    Limits: needs a plain backdrop of one colour that differs from the fruit's (red or dark
    fruit on a light grey/white sheet works); a cluttered or fruit-coloured background, a
    fruit touching the image border, or hard dark shadows break it. Use SAM 2 there.
    """

    def __init__(
        self, threshold: float = 20.0, lightness_weight: float = 0.5, border: float = 0.03
    ) -> None:
        self.threshold = threshold
        self.lightness_weight = lightness_weight
        self.border = border

    def describe(self) -> dict:
        return {
            "kind": "colour-fruit",
            "threshold": self.threshold,
            "lightness_weight": self.lightness_weight,
            "border": self.border,
        }

    def __call__(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        lab = cv2.cvtColor(image.astype(np.float32) / 255.0, cv2.COLOR_RGB2LAB)
        b = max(1, round(self.border * min(h, w)))
        ring = np.concatenate(
            [lab[:b].reshape(-1, 3), lab[-b:].reshape(-1, 3)]
            + [lab[:, :b].reshape(-1, 3), lab[:, -b:].reshape(-1, 3)]
        )
        diff = lab - np.median(ring, axis=0)
        diff[..., 0] *= self.lightness_weight
        mask = (np.linalg.norm(diff, axis=2) > self.threshold).astype(np.uint8)
        k = max(3, round(0.01 * max(h, w)) | 1)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _disk(k))
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, _disk(k))
        return _largest_component(_fill_holes(mask)).astype(np.float32)


class DiscolourationBruiseMasker:
    """A bruise = fruit skin markedly darker than the skin around it.

    Brightness is the log of the largest RGB channel (strawberry seeds and skin are alike
    in it, bruises are not). Its reference is a median filter over the fruit, `window` of
    the fruit's diameter wide: robust to the bruise itself and free of the slow shading
    across the fruit that a single global reference would call bruise. A pixel is bruised
    where it is darker than the reference by more than `darker` (log units: 0.2 = 18%
    darker) and by at least `min_drop` grey levels (log units alone would call the texture
    of dark skin, such as blackberry drupelets, bruise); green (calyx) pixels are excluded
    and an opening drops specks (seams between seeds, noise). Chromaticity (e.g. blue/red)
    was tried and dropped: on the rendered skin, lighting and specular highlights shift it
    more than the bruise pigment does.

    Calibrated on the simulator's bruise paint on strawberries (`paint_damage`: skin blended
    towards a dull brown-red): per-pixel IoU ~0.65 against the ground truth at 160 px and
    ~0.4 at 96 px (the faint rims of bruises, where damage only just passes the bruise
    threshold, are missed), false positives <0.5% of fresh fruit pixels (strawberry, tomato,
    blackberry). Limits: deep shadows, dark seeds or calyx edges can look like bruises;
    bruises lighter than the skin (blackberry red reversion) are not seen; tomatoes show no
    visible bruise at all; a bruise covering most of the fruit raises its own reference.
    """

    def __init__(
        self, darker: float = 0.2, window: float = 0.2, min_size: int = 3, min_drop: float = 10.0
    ) -> None:
        self.darker = darker
        self.min_drop = min_drop
        self.window = window
        self.min_size = min_size

    def describe(self) -> dict:
        return {
            "kind": "discolouration-bruise",
            "darker": self.darker,
            "window": self.window,
            "min_size": self.min_size,
            "min_drop": self.min_drop,
        }

    def __call__(self, image: np.ndarray, fruit: np.ndarray) -> np.ndarray:
        body = fruit >= 0.5
        inside = cv2.erode(body.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        if inside.sum() < 16:
            return np.zeros(fruit.shape, np.float32)
        rgb = image.astype(np.float32) + 1.0
        value = np.log(rgb.max(axis=2))
        typical = np.median(value[inside])
        # uint8 for OpenCV's large-kernel median: 1/64 log steps around the typical skin.
        u8 = np.clip(np.where(body, value - typical, 0.0) * 64.0 + 128.0, 0, 255).astype(np.uint8)
        diameter = 2.0 * np.sqrt(body.sum() / np.pi)
        k = min(255, max(3, int(self.window * diameter) | 1))
        reference = (cv2.medianBlur(u8, k).astype(np.float32) - 128.0) / 64.0 + typical
        green = rgb[..., 1] > rgb[..., 0]
        # Log units amplify noise on dark skin (blackberries): also ask for a visible drop.
        drop = np.exp(reference) - np.exp(value)
        mask = inside & (reference - value > self.darker) & (drop > self.min_drop) & ~green
        mask = mask.astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _disk(self.min_size))
        return mask.astype(np.float32)
