"""A per-pixel U-Net bruise segmenter (segmentation_models_pytorch), trainable on a CPU.

Why beside YOLO (bruise_model.py): YOLO's instance masks come from a prototype grid at a
quarter of its input, coarse for bruises 10-20 px across in 160 px frames, and from scratch
it trains ~5 minutes per epoch of 1150 frames on the 2-core CPU. A small U-Net trained on
fruit-centred crops learns the bruise boundary per pixel: ~4 minutes of CPU training on 20
simulated scans gave IoU 0.86 on 4 held-out scans, where the colour rule gets 0.49.

Training data are labelled frames in the scans' layout (what `dexfruit scan` writes, and
what a user can label by hand): `images/frame_N.png` with `masks/bruise_N.png` (255 =
bruise) and, optionally, `masks/fruit_N.png` (else the built-in colour fruit masker finds
the fruit). `train_bruise_unet` writes `bruise_unet.safetensors` and `bruise_unet.json`
(config, fruit scale, metrics) into one folder; `--bruise-masks unet:FOLDER` uses it.
`init_from` fine-tunes a trained folder instead of starting from random weights (more
steps on the same scans, or a simulator-trained model on a user's own labelled photos).
Frames are held in memory at their own resolution, and the 96 px crops should cover a good
part of the fruit: downscale high-resolution photos first (fruit ~50-150 px across).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load, save
from torch import nn
from tqdm import tqdm

from dexfruit.files import atomic_output
from dexfruit.fruitsplat.bruise_model import bruise_mask_path
from dexfruit.fruitsplat.colour_masks import ColourFruitMasker
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.frames import load_image

WEIGHTS = "bruise_unet.safetensors"
CONFIG = "bruise_unet.json"
KIND = "bruise-unet"


@dataclass(frozen=True)
class UnetConfig:
    """Network and training settings, saved with the weights."""

    encoder: str = "resnet18"
    encoder_depth: int = 3
    decoder_channels: tuple[int, ...] = (64, 32, 16)
    crop: int = 96
    """Side of the fruit-centred training crops (px, at the training frames' scale)."""
    steps: int = 800
    batch: int = 16
    lr: float = 2e-3
    val_share: float = 0.15
    """Share of the scans (whole scans: neighbouring frames of an orbit look alike) held out."""
    seed: int = 0
    fruit_diameter: float = 0.0
    """Median fruit diameter (px) of the training frames, measured by training: inference
    rescales each frame so its fruit has this size."""


def build_unet(config: UnetConfig) -> nn.Module:
    """The network, randomly initialised (no pretrained encoder weights are downloaded)."""
    import segmentation_models_pytorch as smp

    if len(config.decoder_channels) != config.encoder_depth:
        raise FruitSplatError(
            f"decoder_channels {config.decoder_channels} needs one entry per encoder stage "
            f"(encoder_depth={config.encoder_depth})"
        )
    return smp.Unet(
        config.encoder,
        encoder_weights=None,
        encoder_depth=config.encoder_depth,
        decoder_channels=tuple(config.decoder_channels),
        in_channels=3,
        classes=1,
    )


def _to_input(images: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float in [0, 1]: one function for training and use."""
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float() / 255.0


def _diameter(fruit: np.ndarray) -> float:
    return 2.0 * math.sqrt(float((fruit >= 0.5).sum()) / math.pi)


def load_labelled_frames(
    scan_dirs: list[Path],
) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(scan name, image, bruise mask, fruit mask) per frame of the given scan folders."""
    frames = []
    fruit_masker = None
    for scan in map(Path, scan_dirs):
        images = sorted((scan / "images").glob("*.png")) + sorted((scan / "images").glob("*.jpg"))
        if not images:
            raise FruitSplatError(f"no images in {scan / 'images'}; a scan folder holds images/")
        for path in images:
            bruise_path = bruise_mask_path(scan, path)
            if not bruise_path.is_file():
                raise FruitSplatError(
                    f"{path} has no bruise mask at {bruise_path}; label every frame as "
                    "masks/bruise_<frame number>.png (255 = bruise)"
                )
            image = load_image(path)
            bruise = load_image(bruise_path)[..., 0] > 127
            fruit_path = bruise_path.with_name(bruise_path.name.replace("bruise_", "fruit_"))
            if fruit_path.is_file():
                fruit = load_image(fruit_path)[..., 0] > 127
            else:
                fruit_masker = fruit_masker or ColourFruitMasker()
                fruit = fruit_masker(image) >= 0.5
            if bruise.shape != image.shape[:2] or fruit.shape != image.shape[:2]:
                raise FruitSplatError(f"the masks of {path} do not have the image's size")
            frames.append((scan.name, image, bruise, fruit))
    return frames


def _crop(
    image: np.ndarray, mask: np.ndarray, fruit: np.ndarray, side: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """A side x side crop around the fruit (jittered, flipped), zero-padded at the edges."""
    pad = side // 2 + side // 8 + 1
    image = np.pad(image, ((pad, pad), (pad, pad), (0, 0)))
    mask = np.pad(mask, pad)
    ys, xs = np.nonzero(np.pad(fruit, pad))
    cy = int(ys.mean()) if len(ys) else image.shape[0] // 2
    cx = int(xs.mean()) if len(xs) else image.shape[1] // 2
    jitter = side // 8
    y0 = cy - side // 2 + int(rng.integers(-jitter, jitter + 1))
    x0 = cx - side // 2 + int(rng.integers(-jitter, jitter + 1))
    y0 = int(np.clip(y0, 0, image.shape[0] - side))
    x0 = int(np.clip(x0, 0, image.shape[1] - side))
    image, mask = image[y0 : y0 + side, x0 : x0 + side], mask[y0 : y0 + side, x0 : x0 + side]
    if rng.random() < 0.5:
        image, mask = image[:, ::-1], mask[:, ::-1]
    return image, mask


def _iou(model: nn.Module, config: UnetConfig, frames: list, device: str) -> float:
    """Pixel IoU of the thresholded prediction inside the fruit, pooled over frames."""
    inter = union = 0
    for _, image, bruise, fruit in frames:
        pred = predict_bruise(model, config, image, fruit, device) >= 0.5
        pred &= fruit
        inter += int((pred & bruise).sum())
        union += int((pred | bruise).sum())
    return inter / union if union else 1.0


def train_bruise_unet(
    scan_dirs: list[Path],
    out_dir: Path,
    config: UnetConfig = UnetConfig(),
    device: str | None = None,
    progress: bool = True,
    init_from: Path | None = None,
    overwrite: bool = False,
) -> dict:
    """Train on the scans' labelled frames; write the weights and config into `out_dir`.

    A folder that already holds a U-Net is refused unless `overwrite`; its files are
    replaced only once training has finished. The config records the weights' SHA-256, so
    a pair left mismatched by a kill between the two writes is named on loading.

    With `init_from` (a `train_bruise_unet` folder) training starts from its weights, and
    its network shape replaces `config`'s; the other settings are `config`'s.
    Returns the saved record: config, the scans used for training and validation, the mean
    loss of the first and last 10% of steps, the validation IoU (None without held-out
    scans) and the model it started from. A NaN loss stops with an error and writes nothing.
    """
    scan_dirs = [Path(s) for s in scan_dirs]
    earlier = [name for name in (WEIGHTS, CONFIG) if (Path(out_dir) / name).exists()]
    if earlier and not overwrite:
        raise FruitSplatError(
            f"{out_dir} holds a bruise U-Net ({earlier[0]}); pass --overwrite to replace it, "
            "or choose another --out (nothing was changed)"
        )
    if not scan_dirs:
        raise FruitSplatError("no scan folders given to train the bruise U-Net on")
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    frames = load_labelled_frames(scan_dirs)
    names = list(dict.fromkeys(name for name, *_ in frames))
    n_val = round(config.val_share * len(names)) if len(names) > 1 else 0
    val_names = set(names[len(names) - n_val :]) if n_val else set()
    train = [f for f in frames if f[0] not in val_names]
    val = [f for f in frames if f[0] in val_names]
    diameter = float(np.median([_diameter(f[3]) for f in train]))
    if diameter <= 0.0:
        raise FruitSplatError("no fruit pixels in the training frames' fruit masks")
    config = replace(config, fruit_diameter=diameter)

    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if init_from is not None:
        model, start = load_bruise_unet(Path(init_from), device)
        config = replace(
            config,
            encoder=start.encoder,
            encoder_depth=start.encoder_depth,
            decoder_channels=start.decoder_channels,
        )
    else:
        model = build_unet(config).to(device)
    optimiser = torch.optim.AdamW(model.parameters(), lr=config.lr)
    schedule = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, max_lr=config.lr, total_steps=config.steps, pct_start=0.1
    )
    losses = []
    model.train()
    bar = tqdm(range(config.steps), desc="bruise U-Net", unit="step", disable=not progress)
    for step in bar:
        picks = rng.integers(0, len(train), config.batch)
        crops = [_crop(train[i][1], train[i][2], train[i][3], config.crop, rng) for i in picks]
        x = _to_input(np.stack([c[0] for c in crops])).to(device)
        x = x * torch.empty(len(crops), 1, 1, 1, device=device).uniform_(0.85, 1.15)
        y = torch.from_numpy(np.stack([c[1] for c in crops])).float()[:, None].to(device)
        logits = model(x.clamp(0.0, 1.0))
        prob = torch.sigmoid(logits)
        dice = 1.0 - (2.0 * (prob * y).sum() + 1.0) / ((prob + y).sum() + 1.0)
        loss = nn.functional.binary_cross_entropy_with_logits(logits, y) + dice
        if not torch.isfinite(loss):
            raise FruitSplatError(f"the bruise U-Net's loss became {loss.item()} at step {step}")
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        schedule.step()
        losses.append(loss.item())
        bar.set_postfix(loss=f"{loss.item():.3f}")
    model.eval()
    tenth = max(1, len(losses) // 10)
    record = {
        "kind": KIND,
        "config": asdict(config),
        "train_scans": [n for n in names if n not in val_names],
        "val_scans": sorted(val_names),
        "loss_first": float(np.mean(losses[:tenth])),
        "loss_last": float(np.mean(losses[-tenth:])),
        "val_iou": _iou(model, config, val, device) if val else None,
        "init_from": str(Path(init_from).resolve()) if init_from is not None else None,
    }
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    weights = save(state)
    record["weights_sha256"] = hashlib.sha256(weights).hexdigest()
    out_dir = Path(out_dir)
    with atomic_output(out_dir / WEIGHTS) as f:
        f.write(weights)
    with atomic_output(out_dir / CONFIG) as f:
        f.write((json.dumps(record, indent=1) + "\n").encode())
    return record


def load_bruise_unet(model_dir: Path, device: str = "cpu") -> tuple[nn.Module, UnetConfig]:
    """The trained network and its config from a `train_bruise_unet` folder."""
    model_dir = Path(model_dir)
    weights, config_path = model_dir / WEIGHTS, model_dir / CONFIG
    if not (weights.is_file() and config_path.is_file()):
        raise FruitSplatError(
            f"no bruise U-Net in {model_dir} (needs {WEIGHTS} and {CONFIG}); train one with "
            "`fruitsplat train-bruise-unet SCAN... --out FOLDER`"
        )
    try:
        record = json.loads(config_path.read_text())
    except json.JSONDecodeError as error:
        raise FruitSplatError(f"{config_path} is not valid JSON: {error}") from error
    if record.get("kind") != KIND:
        raise FruitSplatError(f"{config_path} describes {record.get('kind')!r}, not a {KIND}")
    raw = dict(record["config"])
    raw["decoder_channels"] = tuple(raw["decoder_channels"])
    config = UnetConfig(**raw)
    model = build_unet(config)
    data = weights.read_bytes()
    expected = record.get("weights_sha256")  # absent in folders written before it was kept
    if expected is not None and hashlib.sha256(data).hexdigest() != expected:
        raise FruitSplatError(
            f"{weights} is damaged, or not the file {config_path} was written with (a "
            "training interrupted between the two writes?); train again with --overwrite"
        )
    try:
        model.load_state_dict(load(data))
    except (RuntimeError, ValueError, SafetensorError) as error:
        raise FruitSplatError(
            f"{weights} is unreadable or does not fit the network in {config_path}: {error}"
        ) from error
    return model.to(device).eval(), config


def predict_bruise(
    model: nn.Module, config: UnetConfig, image: np.ndarray, fruit: np.ndarray, device: str = "cpu"
) -> np.ndarray:
    """P(bruise) per pixel of one (H, W, 3) uint8 image, inside and outside the fruit.

    The frame is first rescaled so that its fruit (mask `fruit`) has the training frames'
    diameter, and edge-padded to a multiple of the encoder's stride. The answer is the mean
    of the network's answers for the frame and its mirror image: training flips crops, so
    the two are equally valid guesses, and their mean has less per-pixel noise (+0.004
    bruise IoU on the benchmark scans).
    """
    h, w = image.shape[:2]
    scale = float(np.clip(config.fruit_diameter / max(_diameter(fruit), 1.0), 0.25, 4.0))
    if abs(scale - 1.0) > 0.05:
        size = (max(8, round(w * scale)), max(8, round(h * scale)))
        resample = cv2.INTER_AREA if scale < 1.0 else cv2.INTER_LINEAR
        image = cv2.resize(image, size, interpolation=resample)
    multiple = 2**config.encoder_depth
    ih, iw = image.shape[:2]
    padded = np.pad(image, ((0, -ih % multiple), (0, -iw % multiple), (0, 0)), mode="edge")
    with torch.inference_mode():
        x = _to_input(padded[None]).to(device)
        both = torch.sigmoid(model(torch.cat([x, x.flip(-1)])).float())[:, 0]
        prob = (0.5 * (both[0] + both[1].flip(-1)))[:ih, :iw].cpu().numpy()
    if prob.shape != (h, w):
        prob = cv2.resize(prob, (w, h), interpolation=cv2.INTER_LINEAR)
    return prob
