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

from dexfruit.fruitsplat.colour_masks import ColourFruitMasker, DiscolourationBruiseMasker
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


def _weights_record(path: Path) -> dict:
    stat = path.stat()
    return {"path": str(path.resolve()), "bytes": stat.st_size, "mtime": stat.st_mtime}


class YoloBruiseMasker:
    """Bruises from an ultralytics YOLO segmentation model (e.g. from `train_bruise_model`):
    the union of its instance masks at image resolution, inside the fruit."""

    def __init__(self, weights: Path, conf: float = 0.25, imgsz: int | None = None) -> None:
        weights = Path(weights)
        if not weights.is_file() or weights.suffix != ".pt":
            raise FruitSplatError(
                f"no YOLO weights (.pt) at {weights}; train them with `train_bruise_model` "
                "(bruise_model.py) or use the default colour bruise masker ('colour')"
            )
        from dexfruit.fruitsplat.bruise_model import ultralytics_offline

        ultralytics_offline()
        from ultralytics import YOLO

        self.weights, self.conf, self.imgsz = weights, conf, imgsz
        try:
            self.model = YOLO(str(weights), task="segment")
        except Exception as err:  # a damaged .pt: torch's and ultralytics' errors, any kind
            first_line = str(err).partition("\n")[0]
            raise FruitSplatError(
                f"{weights} cannot be loaded as YOLO weights ({type(err).__name__}: "
                f"{first_line}); pass the best.pt that train_bruise_model wrote"
            ) from err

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
