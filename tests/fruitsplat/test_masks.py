"""2D mask providers, scored against the simulator's ground-truth masks."""

import importlib.util
import json
import logging

import numpy as np
import pytest
from PIL import Image

from dexfruit.fruitsplat.colour_masks import ColourFruitMasker, DiscolourationBruiseMasker
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.frames import load_image
from dexfruit.fruitsplat.masks import (
    compute_masks,
    make_bruise_masker,
    make_fruit_masker,
)
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit

log = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    """Strawberries fresh and after 3 damaging grasps (160 px: bruises are a few pixels),
    and a fresh tomato and blackberry (other colours, 96 px)."""
    root = tmp_path_factory.mktemp("scans")
    specs = {
        "fresh": ("strawberry", "large", 0, ScanConfig(frames=8, image_size=160)),
        "damaged": ("strawberry", "large", 3, ScanConfig(frames=8, image_size=160)),
        "tomato": ("tomato", "medium", 0, ScanConfig(frames=4, image_size=96)),
        "blackberry": ("blackberry", "medium", 0, ScanConfig(frames=4, image_size=96)),
    }
    for name, (fruit, size, grasps, config) in specs.items():
        scan_fruit(fruit, size, 4, root / name, grasps=grasps, config=config, progress=False)
    return root


def _frames(scan):
    truth = json.loads((scan / "ground_truth.json").read_text())
    for frame in truth["frames"]:
        yield (
            load_image(scan / frame["file_path"]),
            np.asarray(Image.open(scan / frame["fruit_mask_path"])) > 0,
            np.asarray(Image.open(scan / frame["bruise_mask_path"])) > 0,
        )


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


@pytest.mark.parametrize("name", ["fresh", "tomato", "blackberry"])
def test_colour_fruit_masks_match_the_truth(scans, name):
    masker = ColourFruitMasker()
    ious = []
    for image, fruit, _ in _frames(scans / name):
        mask = masker(image)
        assert mask.dtype == np.float32 and mask.shape == fruit.shape
        assert set(np.unique(mask)) <= {0.0, 1.0}
        ious.append(_iou(mask >= 0.5, fruit))
    log.info("%s: fruit IoU min %.3f", name, min(ious))
    assert min(ious) >= 0.95  # measured: 0.98-0.99


def _bruise_scores(scan):
    fruit_masker, bruise_masker = ColourFruitMasker(), DiscolourationBruiseMasker()
    inter = union = false = fruit_px = 0
    for image, fruit, bruise in _frames(scan):
        pred = bruise_masker(image, fruit_masker(image))
        assert pred.dtype == np.float32 and pred.min() >= 0 and pred.max() <= 1
        pred = pred >= 0.5
        assert not (pred & ~fruit).any()
        inter += (pred & bruise).sum()
        union += (pred | bruise).sum()
        false += (pred & ~bruise).sum()
        fruit_px += fruit.sum()
    return inter / max(union, 1), false / fruit_px


def test_discolouration_finds_the_bruises(scans):
    iou, false_share = _bruise_scores(scans / "damaged")
    log.info("bruise IoU %.3f, false positives %.4f of fruit pixels", iou, false_share)
    assert iou >= 0.4  # measured 0.53 here; 0.66 on a 60-frame scan at 160 px
    assert false_share < 0.01


@pytest.mark.parametrize("name", ["fresh", "tomato", "blackberry"])
def test_discolouration_rarely_fires_on_fresh_fruit(scans, name):
    _, false_share = _bruise_scores(scans / name)
    log.info("%s: bruise false positives %.4f of fruit pixels", name, false_share)
    assert false_share < 0.01  # measured: 0.2% strawberry, 0% tomato, 0.3% blackberry


def _images(scan):
    return sorted((scan / "images").glob("*.png"))


def test_compute_masks_writes_and_caches(scans, tmp_path):
    images = _images(scans / "damaged")
    fruit, bruise = ColourFruitMasker(), DiscolourationBruiseMasker()
    pairs = compute_masks(images, tmp_path, fruit, bruise, progress=False)
    assert [(f.name, b.name) for f, b in pairs] == [(p.name, p.name) for p in images]
    first = np.asarray(Image.open(pairs[0][0]))
    assert first.dtype == np.uint8 and set(np.unique(first)) <= {0, 255}
    assert np.asarray(Image.open(pairs[0][1])).shape == first.shape
    assert (tmp_path / "overlay" / "frame_00000.jpg").is_file()
    stamp = pairs[0][1].stat().st_mtime_ns
    assert compute_masks(images, tmp_path, fruit, bruise, progress=False) == pairs
    assert pairs[0][1].stat().st_mtime_ns == stamp  # reused
    compute_masks(images, tmp_path, fruit, DiscolourationBruiseMasker(darker=0.3), progress=False)
    assert pairs[0][1].stat().st_mtime_ns != stamp  # another provider: recomputed
    assert json.loads((tmp_path / "providers.json").read_text())["bruise"]["darker"] == 0.3


def test_compute_masks_refuses_frames_without_fruit(tmp_path):
    images = []
    for i in range(4):
        images.append(tmp_path / f"blank_{i}.png")
        Image.fromarray(np.full((48, 48, 3), 230, np.uint8)).save(images[-1])
    with pytest.raises(FruitSplatError, match="no fruit found in 4 of 4 frames"):
        compute_masks(
            images, tmp_path / "m", ColourFruitMasker(), DiscolourationBruiseMasker(), False
        )
    assert not (tmp_path / "m" / "providers.json").exists()  # not cached as if it were fine


def test_mask_specs(tmp_path):
    assert isinstance(make_fruit_masker("colour"), ColourFruitMasker)
    assert isinstance(make_bruise_masker("colour"), DiscolourationBruiseMasker)
    with pytest.raises(ValueError, match="choose one of: colour, sam2"):
        make_fruit_masker("magic")
    with pytest.raises(ValueError, match="choose one of: colour, unet:FOLDER, yolo:PATH"):
        make_bruise_masker("yolo")
    with pytest.raises(FruitSplatError, match="no bruise U-Net"):
        make_bruise_masker(f"unet:{tmp_path / 'none'}")
    with pytest.raises(FruitSplatError, match="no YOLO weights"):
        make_bruise_masker(f"yolo:{tmp_path / 'best.pt'}")
    with pytest.raises(FruitSplatError, match="no SAM 2 checkpoint"):
        make_fruit_masker(f"sam2:{tmp_path / 'sam2.1_hiera_large.pt'}")


@pytest.mark.skipif(importlib.util.find_spec("sam2") is not None, reason="sam2 is installed")
def test_sam2_without_the_package_says_how_to_install(tmp_path):
    checkpoint = tmp_path / "sam2.1_hiera_tiny.pt"
    checkpoint.write_bytes(b"not a real checkpoint")
    with pytest.raises(FruitSplatError, match=r"pip install 'dexfruit\[sam2\]'"):
        make_fruit_masker(f"sam2:{checkpoint}")
    with pytest.raises(FruitSplatError, match=r"dexfruit\[sam2\]"):
        make_fruit_masker(f"sam2:{checkpoint}:configs/sam2.1/sam2.1_hiera_t.yaml")
    (tmp_path / "mine.pt").write_bytes(b"x")
    with pytest.raises(FruitSplatError, match="cannot tell the SAM 2 model config"):
        make_fruit_masker(f"sam2:{tmp_path / 'mine.pt'}")
