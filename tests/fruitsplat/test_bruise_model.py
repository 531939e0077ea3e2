"""The YOLO bruise model: dataset export from scans, offline training, use as a masker."""

import sys
import time

import cv2
import numpy as np
import pytest
from PIL import Image

from dexfruit.fruitsplat.bruise_model import export_yolo_dataset, train_bruise_model
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.frames import load_image
from dexfruit.fruitsplat.masks import ColourFruitMasker, YoloBruiseMasker
from dexfruit.sim.scan import ScanConfig, scan_fruit

_NETWORK: list[tuple] = []
_WATCHING: list[bool] = []  # [] = hook not installed yet; then [on?]


def _audit(event: str, args: tuple) -> None:
    if _WATCHING[0] and event in ("socket.connect", "socket.getaddrinfo"):
        _NETWORK.append((event, args))


def _watch_network(on: bool) -> None:
    """Record socket connects and DNS look-ups (an audit hook: it cannot be removed, so it
    is installed only when this test runs and then just switched)."""
    if not _WATCHING:
        _WATCHING.append(False)
        sys.addaudithook(_audit)
    _WATCHING[0] = on


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    root = tmp_path_factory.mktemp("scans")
    config = ScanConfig(frames=10, size=64)
    scan_fruit("strawberry", "large", 4, root / "damaged", grasps=3, config=config, progress=False)
    scan_fruit("strawberry", "large", 5, root / "fresh", config=config, progress=False)
    return root


def _fill(polygons: list[np.ndarray], shape) -> np.ndarray:
    h, w = shape
    out = np.zeros(shape, np.uint8)
    for poly in polygons:
        cv2.fillPoly(out, [np.round(poly * [w, h]).astype(np.int32)], 1)
    return out > 0


def test_export_writes_polygons_that_redraw_the_masks(scans, tmp_path):
    yaml = export_yolo_dataset([scans / "damaged", scans / "fresh"], tmp_path / "ds", 0.2)
    text = yaml.read_text()
    assert "train: images/train" in text and "0: bruise" in text
    train = sorted((tmp_path / "ds" / "images" / "train").iterdir())
    val = sorted((tmp_path / "ds" / "images" / "val").iterdir())
    assert (len(train), len(val)) == (16, 4)
    for image in train + val:
        split = image.parent.name
        label = tmp_path / "ds" / "labels" / split / f"{image.stem}.txt"
        scan, frame = image.stem.split("_", 1)
        number = frame.removeprefix("frame_")
        truth = np.asarray(Image.open(scans / scan / "masks" / f"bruise_{number}.png")) > 0
        rows = [line.split() for line in label.read_text().splitlines()]
        if scan == "fresh":
            assert rows == []  # negatives: empty label files
            continue
        assert all(row[0] == "0" and len(row) % 2 == 1 and len(row) >= 7 for row in rows)
        polygons = [np.array(row[1:], float).reshape(-1, 2) for row in rows]
        assert all(((p >= 0) & (p <= 1)).all() for p in polygons)
        if truth.sum() >= 10:
            drawn = _fill(polygons, truth.shape)
            assert (drawn & truth).sum() / (drawn | truth).sum() > 0.6


def test_export_refuses_scans_without_bruise_masks(tmp_path):
    (tmp_path / "scan" / "images").mkdir(parents=True)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "scan/images/frame_00000.png")
    with pytest.raises(FruitSplatError, match="1 of 1 frames .* have no bruise mask"):
        export_yolo_dataset([tmp_path / "scan"], tmp_path / "ds")


def test_training_runs_offline_and_the_model_masks_bruises(scans, tmp_path, monkeypatch):
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "config"))
    yaml = export_yolo_dataset([scans / "damaged"], tmp_path / "ds")
    _watch_network(True)
    try:
        started = time.perf_counter()
        best = train_bruise_model(yaml, tmp_path / "run", epochs=1, imgsz=64, batch=8, device="cpu")
        trained_s = time.perf_counter() - started
        masker = YoloBruiseMasker(best, conf=0.01)
        image = load_image(scans / "damaged" / "images" / "frame_00003.png")
        fruit = ColourFruitMasker()(image)
        mask = masker(image, fruit)
    finally:
        _watch_network(False)
    assert _NETWORK == [], f"network use during training/inference: {_NETWORK[:3]}"
    assert best.is_file() and trained_s < 120
    assert mask.shape == image.shape[:2] and mask.dtype == np.float32
    assert mask.min() >= 0.0 and mask.max() <= 1.0
    assert not mask[fruit < 0.5].any()
    assert masker.describe()["weights"]["path"] == str(best.resolve())


def test_training_needs_a_dataset_and_an_architecture(tmp_path):
    with pytest.raises(FruitSplatError, match="no dataset file"):
        train_bruise_model(tmp_path / "none.yaml", tmp_path / "run")
    (tmp_path / "d.yaml").write_text("path: .\n")
    with pytest.raises(FruitSplatError, match="architecture .yaml"):
        train_bruise_model(tmp_path / "d.yaml", tmp_path / "run", model="yolo11n-seg.pt")


def test_ultralytics_leaves_pil_image_open_alone(tmp_path):
    # ultralytics' own patch would try to pip-install pi-heif on any unreadable image.
    from PIL import UnidentifiedImageError

    from dexfruit.fruitsplat.bruise_model import ultralytics_offline

    ultralytics_offline()
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not a png")
    with pytest.raises(UnidentifiedImageError):
        Image.open(broken)
