"""2D fruit and bruise masks per frame, from pluggable providers.

The splat learns per-Gaussian fruit and bruise probabilities from these masks, so any
segmenter can be plugged in: a fruit masker maps an RGB image to P(fruit) per pixel, a
bruise masker maps an image and its fruit mask to P(bruise) per pixel. Defaults need no
weights (colour rules calibrated on the simulator's scans); a U-Net (trained with
`bruise_unet.py`), YOLO (trained with `bruise_model.py`) and SAM 2 (optional extra
`dexfruit[sam2]`) take weights files.
Specs for the CLI: "colour" | "unet:FOLDER" | "yolo:PATH" | "sam2:CKPT[:CONFIG]".
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np
from PIL import Image
from tqdm import tqdm

from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.frames import load_image

MIN_FRUIT_SHARE = 0.001
"""A frame whose fruit mask covers less than this share of it has "no fruit"."""


class FruitMasker(Protocol):
    def __call__(self, image: np.ndarray) -> np.ndarray:
        """uint8 HxWx3 RGB -> float32 HxW P(fruit) in [0, 1]."""

    def describe(self) -> dict:
        """What identifies the provider's output (kind, parameters, weights): the cache key."""


class BruiseMasker(Protocol):
    def __call__(self, image: np.ndarray, fruit: np.ndarray) -> np.ndarray:
        """uint8 HxWx3 RGB and float32 HxW P(fruit) -> float32 HxW P(bruise) in [0, 1]."""

    def describe(self) -> dict:
        """What identifies the provider's output (kind, parameters, weights): the cache key."""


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


def _weights_record(path: Path) -> dict:
    stat = path.stat()
    return {"path": str(path.resolve()), "bytes": stat.st_size, "mtime": stat.st_mtime}


class YoloBruiseMasker:
    """Bruises from an ultralytics YOLO segmentation model (e.g. from `train_bruise_model`):
    the union of its instance masks at image resolution, inside the fruit."""

    def __init__(self, weights: Path, conf: float = 0.25, imgsz: int | None = None) -> None:
        weights = Path(weights)
        if not weights.is_file():
            raise FruitSplatError(
                f"no YOLO weights at {weights}; train them with `train_bruise_model` "
                "(bruise_model.py) or use the default colour bruise masker ('colour')"
            )
        from dexfruit.fruitsplat.bruise_model import ultralytics_offline

        ultralytics_offline()
        from ultralytics import YOLO

        self.weights, self.conf, self.imgsz = weights, conf, imgsz
        self.model = YOLO(str(weights), task="segment")

    def describe(self) -> dict:
        return {
            "kind": "yolo-bruise",
            "weights": _weights_record(self.weights),
            "conf": self.conf,
            "imgsz": self.imgsz,
        }

    def __call__(self, image: np.ndarray, fruit: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        kwargs = {"imgsz": self.imgsz} if self.imgsz else {}
        # ultralytics reads numpy arrays as BGR (OpenCV's order), like the files it trained on.
        result = self.model.predict(
            np.ascontiguousarray(image[..., ::-1]),
            conf=self.conf,
            retina_masks=True,
            verbose=False,
            **kwargs,
        )[0]
        out = np.zeros((h, w), np.float32)
        if result.masks is not None and len(result.masks):
            union = result.masks.data.cpu().numpy().max(axis=0).astype(np.float32)
            if union.shape != (h, w):
                union = cv2.resize(union, (w, h), interpolation=cv2.INTER_LINEAR)
            out = np.clip(union, 0.0, 1.0)
        return out * (fruit >= 0.5)


class UnetBruiseMasker:
    """Bruises from a U-Net trained with `train_bruise_unet` (bruise_unet.py): its per-pixel
    probability, with the frame rescaled to the training fruit size, inside the fruit."""

    def __init__(self, model_dir: Path, device: str = "cpu") -> None:
        from dexfruit.fruitsplat.bruise_unet import WEIGHTS, load_bruise_unet

        self.model_dir, self.device = Path(model_dir), device
        self.model, self.config = load_bruise_unet(self.model_dir, device)
        self._weights = self.model_dir / WEIGHTS

    def describe(self) -> dict:
        return {"kind": "unet-bruise", "weights": _weights_record(self._weights)}

    def __call__(self, image: np.ndarray, fruit: np.ndarray) -> np.ndarray:
        from dexfruit.fruitsplat.bruise_unet import predict_bruise

        body = fruit >= 0.5
        if body.sum() < 16:
            return np.zeros(fruit.shape, np.float32)
        prob = predict_bruise(self.model, self.config, image, body, self.device)
        return (prob * body).astype(np.float32)


_SAM2_CONFIGS = {
    "tiny": "configs/sam2.1/sam2.1_hiera_t.yaml",
    "small": "configs/sam2.1/sam2.1_hiera_s.yaml",
    "base_plus": "configs/sam2.1/sam2.1_hiera_b+.yaml",
    "large": "configs/sam2.1/sam2.1_hiera_l.yaml",
}


def sam2_config_for(checkpoint: Path) -> str:
    """The SAM 2.1 model config matching an official checkpoint's name (sam2.1_hiera_*.pt)."""
    for size, config in _SAM2_CONFIGS.items():
        if Path(checkpoint).stem.endswith(size):
            return config
    raise FruitSplatError(
        f"cannot tell the SAM 2 model config from the checkpoint name {Path(checkpoint).name}; "
        "pass it: sam2:CHECKPOINT:CONFIG (e.g. configs/sam2.1/sam2.1_hiera_l.yaml)"
    )


class Sam2FruitMasker:
    """The fruit from SAM 2, prompted with the box of the colour mask (or, when that finds
    nothing, the image centre, where the fruit is filmed). Needs the optional extra
    `dexfruit[sam2]` and a checkpoint; sturdier than the colour rule on busy backgrounds."""

    def __init__(self, checkpoint: Path, config: str) -> None:
        checkpoint = Path(checkpoint)
        if not checkpoint.is_file():
            raise FruitSplatError(
                f"no SAM 2 checkpoint at {checkpoint}; download one (e.g. sam2.1_hiera_large.pt "
                "from the facebookresearch/sam2 releases) or use the colour fruit masker"
            )
        try:
            import torch
            from sam2.build_sam import build_sam2
            from sam2.sam2_image_predictor import SAM2ImagePredictor
        except ImportError as err:
            raise FruitSplatError(
                f"SAM 2 is not installed ({err}); install it with: pip install 'dexfruit[sam2]', "
                "or use the colour fruit masker"
            ) from err
        device = "cuda" if torch.cuda.is_available() else "cpu"
        self.checkpoint, self.config = checkpoint, config
        self.predictor = SAM2ImagePredictor(build_sam2(config, str(checkpoint), device=device))
        self.prompt = ColourFruitMasker()

    def describe(self) -> dict:
        return {
            "kind": "sam2-fruit",
            "checkpoint": _weights_record(self.checkpoint),
            "config": self.config,
        }

    def __call__(self, image: np.ndarray) -> np.ndarray:
        h, w = image.shape[:2]
        self.predictor.set_image(image)
        ys, xs = np.nonzero(self.prompt(image))
        if len(xs):
            prompt = {"box": np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1])}
        else:
            prompt = {"point_coords": np.array([[w / 2, h / 2]]), "point_labels": np.array([1])}
        masks, scores, _ = self.predictor.predict(multimask_output=False, **prompt)
        return np.clip(np.asarray(masks[np.argmax(scores)], np.float32), 0.0, 1.0)


FRUIT_CHOICES = ("colour", "sam2:CKPT[:CONFIG]")
BRUISE_CHOICES = ("colour", "unet:FOLDER", "yolo:PATH")


def make_fruit_masker(spec: str) -> FruitMasker:
    """A fruit masker from a CLI spec: "colour" | "sam2:CKPT[:CONFIG]"."""
    kind, _, arg = spec.partition(":")
    if kind == "colour" and not arg:
        return ColourFruitMasker()
    if kind == "sam2" and arg:
        checkpoint, config = arg, None
        head, _, tail = arg.rpartition(":")
        if head and tail.endswith((".yaml", ".yml")):
            checkpoint, config = head, tail
        return Sam2FruitMasker(Path(checkpoint), config or sam2_config_for(Path(checkpoint)))
    raise ValueError(f"unknown fruit masker {spec!r}; choose one of: {', '.join(FRUIT_CHOICES)}")


def make_bruise_masker(spec: str) -> BruiseMasker:
    """A bruise masker from a CLI spec: "colour" | "unet:FOLDER" | "yolo:PATH"."""
    kind, _, arg = spec.partition(":")
    if kind == "colour" and not arg:
        return DiscolourationBruiseMasker()
    if kind == "unet" and arg:
        return UnetBruiseMasker(Path(arg))
    if kind == "yolo" and arg:
        return YoloBruiseMasker(Path(arg))
    raise ValueError(f"unknown bruise masker {spec!r}; choose one of: {', '.join(BRUISE_CHOICES)}")


def compute_masks(
    images: list[Path],
    out_dir: Path,
    fruit: FruitMasker,
    bruise: BruiseMasker,
    progress: bool = True,
) -> list[tuple[Path, Path]]:
    """Fruit and bruise masks per image: `out_dir/fruit/<stem>.png`, `out_dir/bruise/<stem>.png`
    (8-bit, 255 = 1.0), plus `out_dir/overlay/<stem>.jpg` to inspect them by eye.

    Cached: when `out_dir/providers.json` names the same providers and all files exist,
    they are reused. Raises FruitSplatError when most frames show no fruit.
    """
    out_dir = Path(out_dir)
    images = [Path(p) for p in images]
    pairs = [
        (out_dir / "fruit" / f"{p.stem}.png", out_dir / "bruise" / f"{p.stem}.png") for p in images
    ]
    record = out_dir / "providers.json"
    providers = {"fruit": fruit.describe(), "bruise": bruise.describe()}
    if record.is_file() and all(f.is_file() and b.is_file() for f, b in pairs):
        try:
            if json.loads(record.read_text()) == json.loads(json.dumps(providers)):
                return pairs
        except json.JSONDecodeError:
            pass
    record.unlink(missing_ok=True)
    for sub in ("fruit", "bruise", "overlay"):
        (out_dir / sub).mkdir(parents=True, exist_ok=True)
    empty = 0
    for path, (fruit_path, bruise_path) in zip(
        tqdm(images, desc="masks", unit="frame", disable=not progress), pairs, strict=True
    ):
        image = load_image(path)
        p_fruit = np.clip(fruit(image), 0.0, 1.0).astype(np.float32)
        p_bruise = np.clip(bruise(image, p_fruit), 0.0, 1.0).astype(np.float32)
        empty += int((p_fruit >= 0.5).mean() < MIN_FRUIT_SHARE)
        Image.fromarray(_to_u8(p_fruit)).save(fruit_path)
        Image.fromarray(_to_u8(p_bruise)).save(bruise_path)
        Image.fromarray(overlay(image, p_fruit, p_bruise)).save(
            out_dir / "overlay" / f"{path.stem}.jpg", quality=85
        )
    if empty > len(images) / 2:
        raise FruitSplatError(
            f"no fruit found in {empty} of {len(images)} frames (masks in {out_dir / 'fruit'}); "
            "try: a plain backdrop that differs in colour from the fruit, the fruit centred "
            "and filling more of the frame, or another fruit masker (sam2:CHECKPOINT)"
        )
    record.write_text(json.dumps(providers, indent=1))
    return pairs


def _to_u8(p: np.ndarray) -> np.ndarray:
    return np.round(p * 255.0).astype(np.uint8)


def overlay(image: np.ndarray, fruit: np.ndarray, bruise: np.ndarray) -> np.ndarray:
    """The image with the fruit outlined (green) and bruises tinted (blue): a quick check."""
    out = image.astype(np.float32)
    tint = np.array([40.0, 90.0, 255.0])
    out += 0.6 * bruise[..., None] * (tint - out)
    out = out.astype(np.uint8)
    contours, _ = cv2.findContours(
        (fruit >= 0.5).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    cv2.drawContours(out, contours, -1, (60, 230, 60), 1)
    return out
