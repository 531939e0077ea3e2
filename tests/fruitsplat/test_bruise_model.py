"""The learned bruise models (YOLO and the U-Net): data from scans, offline training, use as
maskers."""

import json
import shutil
import sys
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from dexfruit.fruitsplat.bruise_model import export_yolo_dataset, train_bruise_model
from dexfruit.fruitsplat.bruise_unet import (
    CONFIG,
    WEIGHTS,
    UnetConfig,
    build_unet,
    load_bruise_unet,
    predict_bruise,
    train_bruise_unet,
)
from dexfruit.fruitsplat.cli import main as fruitsplat_main
from dexfruit.fruitsplat.colour_masks import ColourFruitMasker
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.frames import load_image
from dexfruit.fruitsplat.masks import (
    UnetBruiseMasker,
    YoloBruiseMasker,
    make_bruise_masker,
)
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit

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
    config = ScanConfig(frames=10, image_size=64)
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


def test_training_runs_offline_and_the_model_masks_bruises(scans, tmp_path, monkeypatch):
    monkeypatch.setenv("YOLO_CONFIG_DIR", str(tmp_path / "config"))
    yaml = export_yolo_dataset([scans / "damaged"], tmp_path / "ds")
    _watch_network(True)
    try:
        best = train_bruise_model(yaml, tmp_path / "run", epochs=1, imgsz=64, batch=8, device="cpu")
        masker = YoloBruiseMasker(best, conf=0.01)
        image = load_image(scans / "damaged" / "images" / "frame_00003.png")
        fruit = ColourFruitMasker()(image)
        mask = masker(image, fruit)
    finally:
        _watch_network(False)
    assert _NETWORK == [], f"network use during training/inference: {_NETWORK[:3]}"
    assert best.is_file()
    assert mask.shape == image.shape[:2] and mask.dtype == np.float32
    assert mask.min() >= 0.0 and mask.max() <= 1.0
    assert not mask[fruit < 0.5].any()
    assert masker.describe()["weights"]["path"] == str(best.resolve())


def test_ultralytics_leaves_pil_image_open_alone(tmp_path):
    # ultralytics' own patch would try to pip-install pi-heif on any unreadable image.
    from PIL import UnidentifiedImageError

    from dexfruit.fruitsplat.bruise_model import ultralytics_offline

    ultralytics_offline()
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not a png")
    with pytest.raises(UnidentifiedImageError):
        Image.open(broken)


def test_unet_trains_offline_on_scans_and_masks_frames_of_any_size(scans, tmp_path):
    config = UnetConfig(crop=48, steps=40, batch=4, val_share=0.5)
    _watch_network(True)
    try:
        record = train_bruise_unet(
            [scans / "damaged", scans / "fresh"], tmp_path / "unet", config, "cpu", False
        )
        masker = make_bruise_masker(f"unet:{tmp_path / 'unet'}")
    finally:
        _watch_network(False)
    assert _NETWORK == [], f"network use during training: {_NETWORK[:3]}"
    assert isinstance(masker, UnetBruiseMasker)
    assert record["train_scans"] == ["damaged"] and record["val_scans"] == ["fresh"]
    assert record["loss_last"] < 0.7 * record["loss_first"]
    assert 0.0 <= record["val_iou"] <= 1.0
    saved = json.loads((tmp_path / "unet" / CONFIG).read_text())
    assert saved["config"]["steps"] == 40 and saved["config"]["fruit_diameter"] > 10
    image = load_image(scans / "damaged" / "images" / "frame_00003.png")
    fruit = ColourFruitMasker()(image)
    for frame, body in ((image, fruit), (_resize(image, 100, 90), _resize(fruit, 100, 90))):
        mask = masker(frame, body)
        assert mask.shape == frame.shape[:2] and mask.dtype == np.float32
        assert mask.min() >= 0.0 and mask.max() <= 1.0
        assert not mask[body < 0.5].any()
    assert masker.describe()["kind"] == "unet-bruise"


def _resize(array: np.ndarray, width: int, height: int) -> np.ndarray:
    return cv2.resize(array, (width, height), interpolation=cv2.INTER_NEAREST)


def test_unet_command_wires_its_options(scans, tmp_path, capsys):
    out = tmp_path / "unet"
    argv = ["train-bruise-unet", str(scans / "damaged"), "--out", str(out), "--steps", "2"]
    assert fruitsplat_main([*argv, "--no-progress", "--device", "cpu"]) == 0
    assert f"--bruise-masks unet:{out}" in capsys.readouterr().out
    assert (out / WEIGHTS).is_file()
    assert json.loads((out / CONFIG).read_text())["val_iou"] is None  # one scan: none held out


def test_a_trained_unet_is_replaced_only_with_overwrite_and_a_mismatched_pair_is_named(
    scans, tmp_path
):
    small = UnetConfig(decoder_channels=(16, 8, 4), crop=32, steps=1, batch=2, seed=1)
    out = tmp_path / "unet"
    train_bruise_unet([scans / "damaged"], out, small, "cpu", False)
    before = (out / WEIGHTS).read_bytes()
    with pytest.raises(FruitSplatError, match="--overwrite"):
        train_bruise_unet([scans / "damaged"], out, replace(small, seed=2), "cpu", False)
    assert (out / WEIGHTS).read_bytes() == before
    train_bruise_unet(
        [scans / "damaged"], out, replace(small, seed=2), "cpu", False, overwrite=True
    )
    assert (out / WEIGHTS).read_bytes() != before
    (out / WEIGHTS).write_bytes(before)  # as if killed between the weights and the config
    with pytest.raises(FruitSplatError, match="not the file"):
        load_bruise_unet(out)


def test_unet_fine_tune_starts_from_the_given_model_and_keeps_its_shape(scans, tmp_path):
    small = UnetConfig(decoder_channels=(16, 8, 4), crop=32, steps=1, batch=2, seed=1)
    train_bruise_unet([scans / "damaged"], tmp_path / "start", small, "cpu", False)
    # Another seed and the default (wider) decoder: only init_from can explain a match.
    tuned = UnetConfig(crop=32, steps=1, batch=2, lr=1e-9, seed=0)
    record = train_bruise_unet(
        [scans / "damaged"], tmp_path / "tuned", tuned, "cpu", False, tmp_path / "start"
    )
    assert record["init_from"] == str((tmp_path / "start").resolve())
    assert tuple(record["config"]["decoder_channels"]) == (16, 8, 4)
    start, _ = load_bruise_unet(tmp_path / "start")
    fine, _ = load_bruise_unet(tmp_path / "tuned")
    for (name, a), (_, b) in zip(start.named_parameters(), fine.named_parameters(), strict=True):
        assert torch.allclose(a, b, atol=1e-6), name
    fresh = build_unet(replace(small, seed=0))
    assert not torch.allclose(next(fresh.parameters()), next(fine.parameters()), atol=1e-3)
    with pytest.raises(FruitSplatError, match="no bruise U-Net"):
        train_bruise_unet([scans / "damaged"], tmp_path / "x", tuned, "cpu", False, tmp_path)


def test_unet_prediction_is_mirror_symmetric(scans):
    # The mask of a mirrored frame is the mirrored mask, whatever the weights: the answer is
    # the mean over the frame and its mirror image.
    torch.manual_seed(0)
    config = UnetConfig(decoder_channels=(16, 8, 4))
    model = build_unet(config).eval()
    image = load_image(scans / "damaged" / "images" / "frame_00003.png")  # 64 px: no padding
    assert image.shape[1] % 2**config.encoder_depth == 0
    fruit = ColourFruitMasker()(image) >= 0.5
    config = replace(config, fruit_diameter=2.0 * np.sqrt(fruit.sum() / np.pi))  # no rescale
    prob = predict_bruise(model, config, image, fruit)
    mirrored = predict_bruise(model, config, image[:, ::-1].copy(), fruit[:, ::-1].copy())
    np.testing.assert_allclose(mirrored, prob[:, ::-1], atol=1e-6)


def test_unet_refuses_unlabelled_scans_and_broken_models(scans, tmp_path, capsys):
    (tmp_path / "scan" / "images").mkdir(parents=True)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "scan/images/frame_00000.png")
    with pytest.raises(FruitSplatError, match="has no bruise mask"):
        train_bruise_unet([tmp_path / "scan"], tmp_path / "unet")
    assert fruitsplat_main(["train-bruise-unet", str(tmp_path / "scan"), "--out", "x"]) == 2
    assert "no bruise mask" in capsys.readouterr().err
    with pytest.raises(FruitSplatError, match="train-bruise-unet"):
        UnetBruiseMasker(tmp_path / "nothing")
    model = tmp_path / "model"
    train_bruise_unet(
        [scans / "damaged"], model, UnetConfig(crop=32, steps=1, batch=2), "cpu", False
    )
    broken = tmp_path / "broken"
    shutil.copytree(model, broken)
    (broken / WEIGHTS).write_bytes(b"truncated")
    with pytest.raises(FruitSplatError, match="is damaged"):
        UnetBruiseMasker(broken)
    record = json.loads((model / CONFIG).read_text())
    record["config"]["decoder_channels"] = [8, 8, 8]
    (broken / CONFIG).write_text(json.dumps(record))
    shutil.copyfile(model / WEIGHTS, broken / WEIGHTS)
    with pytest.raises(FruitSplatError, match="does not fit the network"):
        UnetBruiseMasker(broken)
    (broken / CONFIG).write_text(json.dumps({"kind": "something-else"}))
    with pytest.raises(FruitSplatError, match="not a bruise-unet"):
        UnetBruiseMasker(broken)
