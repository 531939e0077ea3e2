"""Train an ultralytics YOLO segmentation model to find bruises, from labelled frames.

The colour rule in masks.py knows one kind of bruise (darker skin); a model trained on
your own labelled frames (or on the simulator's scans, which come with true bruise masks)
learns what bruises look like on your fruit and camera. `export_yolo_dataset` turns
frames + bruise masks into ultralytics' segmentation layout; `train_bruise_model` trains
from scratch, offline: no pretrained weights, no fonts or AMP-check models downloaded.
Use the weights with `--bruise-masks yolo:PATH` (masks.YoloBruiseMasker).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
from PIL import Image
from tqdm import tqdm

from dexfruit.files import replace_folder
from dexfruit.fruitsplat.errors import FruitSplatError

CLASS_NAME = "bruise"


def ultralytics_offline() -> ModuleType:
    """Import ultralytics set up to stay off the network.

    YOLO_OFFLINE stops its connectivity probe and downloads; YOLO_CONFIG_DIR (if the user
    set none) keeps its settings under ~/.cache/dexfruit; the Arial fonts its plots and
    dataset check would download are matplotlib's bundled DejaVu Sans. The variables only
    take effect if ultralytics was not imported before in this process. Importing
    ultralytics also replaces `PIL.Image.open` process-wide with a wrapper that, on any
    unreadable image, tries to pip-install pi-heif and then raises ModuleNotFoundError:
    the original is put back, so bad images keep failing with PIL's own error.
    """
    os.environ.setdefault("YOLO_OFFLINE", "true")
    os.environ.setdefault("YOLO_CONFIG_DIR", str(Path.home() / ".cache" / "dexfruit"))
    import matplotlib
    import ultralytics
    from PIL import Image
    from ultralytics.utils import USER_CONFIG_DIR, patches

    Image.open = patches._image_open

    font = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        target = Path(USER_CONFIG_DIR) / name
        if not target.exists():
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(font, target)
    return ultralytics


def bruise_mask_path(scan: Path, image: Path) -> Path:
    """The scans' layout: images/frame_00000.png <-> masks/bruise_00000.png."""
    return scan / "masks" / f"bruise_{image.stem.removeprefix('frame_')}.png"


def mask_polygons(mask: np.ndarray) -> list[np.ndarray]:
    """Outer contours of a binary mask as (K, 2) polygons, normalised to [0, 1] (x, y).

    Blobs too small for a 3-point contour become their pixel's square.
    """
    h, w = mask.shape
    contours, _ = cv2.findContours(
        (mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    polygons = []
    for contour in contours:
        points = contour.reshape(-1, 2).astype(np.float64)
        if len(points) < 3:
            x0, y0 = points.min(axis=0)
            x1, y1 = points.max(axis=0) + 1.0
            points = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        polygons.append(np.clip(points / [w, h], 0.0, 1.0))
    return polygons


def export_yolo_dataset(
    scan_dirs: list[Path], out_dir: Path, val_share: float = 0.2, overwrite: bool = False
) -> Path:
    """Frames + bruise masks of scans (folders with images/ and masks/bruise_*.png) -> an
    ultralytics segmentation dataset (class 0 "bruise"); returns its dataset.yaml.

    Every round(1 / val_share)-th frame of each scan goes to validation. Neighbouring frames
    of an orbit look alike, so validation scores are optimistic: hold out whole scans for an
    honest number. Frames without bruises get empty label files (negatives).

    The dataset is built beside `out_dir` and moved into place when complete. An earlier
    dataset there is replaced only with ``overwrite``; a folder holding anything else, or
    overlapping a scan, is refused (replacing it would delete the user's files or frames).
    """
    if not scan_dirs:
        raise FruitSplatError("no scan folders given to export a bruise dataset from")
    if not 0.0 < val_share < 1.0:
        raise FruitSplatError(f"val_share={val_share} must lie between 0 and 1")
    out_dir, scans = Path(out_dir), [Path(s) for s in scan_dirs]
    _check_dataset_folder(out_dir, scans, overwrite)
    staging = out_dir.with_name(f".{out_dir.name}.exporting-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    try:
        _write_yolo_dataset(scans, staging, out_dir, val_share)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    replace_folder(staging, out_dir)
    return out_dir / "dataset.yaml"


def _check_dataset_folder(out_dir: Path, scans: list[Path], overwrite: bool) -> None:
    """Refuse an `out_dir` whose replacement would lose anything but an earlier dataset."""
    for scan in scans:
        a, b = out_dir.resolve(), scan.resolve()
        if a.is_relative_to(b) or b.is_relative_to(a):
            raise FruitSplatError(
                f"--out {out_dir} overlaps the scan {scan}; write the dataset to a folder of "
                "its own (nothing was changed)"
            )
    if out_dir.exists() and not out_dir.is_dir():
        raise FruitSplatError(f"--out {out_dir} is a file; a dataset is a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not (out_dir / "dataset.yaml").is_file():
            raise FruitSplatError(
                f"{out_dir} holds files but no dataset.yaml, so it is not an earlier dataset; "
                "export into a new folder (nothing was changed)"
            )
        if not overwrite:
            raise FruitSplatError(
                f"{out_dir} holds an earlier dataset; pass --overwrite to replace it, or "
                "choose another --out (nothing was changed)"
            )


def _write_yolo_dataset(scans: list[Path], folder: Path, final: Path, val_share: float) -> None:
    """The dataset into `folder`, its dataset.yaml naming `final`, where it will live."""
    for sub in ("images", "labels"):
        for split in ("train", "val"):
            (folder / sub / split).mkdir(parents=True)
    every = max(2, round(1.0 / val_share))
    counts = {"train": 0, "val": 0}
    for scan in scans:
        images = sorted((scan / "images").glob("*.png")) + sorted((scan / "images").glob("*.jpg"))
        if not images:
            raise FruitSplatError(f"no images in {scan / 'images'}; a scan folder holds images/")
        missing = [p.name for p in images if not bruise_mask_path(scan, p).is_file()]
        if missing:
            raise FruitSplatError(
                f"{len(missing)} of {len(images)} frames in {scan} have no bruise mask "
                f"(first: {missing[0]} -> {bruise_mask_path(scan, scan / 'images' / missing[0])}); "
                "label them as masks/bruise_<frame number>.png, 255 = bruise"
            )
        for i, image in enumerate(tqdm(images, desc=f"export {scan.name}", unit="img")):
            split = "val" if i % every == every // 2 else "train"
            name = f"{scan.name}_{image.stem}"
            shutil.copyfile(image, folder / "images" / split / f"{name}{image.suffix}")
            mask = np.asarray(Image.open(bruise_mask_path(scan, image)).convert("L")) > 127
            lines = [
                "0 " + " ".join(f"{v:.6f}" for v in polygon.ravel())
                for polygon in mask_polygons(mask)
            ]
            (folder / "labels" / split / f"{name}.txt").write_text("".join(f"{x}\n" for x in lines))
            counts[split] += 1
    (folder / "dataset.yaml").write_text(
        f"# {counts['train']} train / {counts['val']} val frames from "
        f"{', '.join(scan.name for scan in scans)}\n"
        f"path: {final.resolve()}\n"
        "train: images/train\n"
        "val: images/val\n"
        "names:\n"
        f"  0: {CLASS_NAME}\n"
    )


def train_bruise_model(
    dataset_yaml: Path,
    out_dir: Path,
    epochs: int = 50,
    imgsz: int = 640,
    model: str = "yolo11n-seg.yaml",
    batch: int = 16,
    device: str | None = None,
) -> Path:
    """Train a YOLO segmentation model from scratch (`model` names an architecture .yaml);
    returns the best weights (out_dir/train/weights/best.pt).

    Offline by construction: no pretrained weights, AMP off (its check downloads a model),
    fonts from matplotlib. On a CPU a nano model at imgsz 64 trains an epoch in seconds;
    useful models want a GPU (`device="0"`), hundreds of labelled frames and imgsz >= 320.
    """
    dataset_yaml, out_dir = Path(dataset_yaml), Path(out_dir)
    if not dataset_yaml.is_file():
        raise FruitSplatError(
            f"no dataset file at {dataset_yaml}; make one with export_yolo_dataset "
            "(fruitsplat export-bruise-dataset)"
        )
    if not model.endswith((".yaml", ".yml")):
        raise FruitSplatError(
            f"model {model!r} is not an architecture .yaml (e.g. yolo11n-seg.yaml): training "
            "starts from scratch, so no weights are downloaded"
        )
    ultralytics_offline()
    from ultralytics import YOLO

    kwargs = {"device": device} if device is not None else {}
    YOLO(model, task="segment").train(
        data=str(dataset_yaml.resolve()),
        epochs=epochs,
        imgsz=imgsz,
        batch=batch,
        project=str(out_dir.resolve()),
        name="train",
        exist_ok=True,
        pretrained=False,
        amp=False,
        seed=0,
        verbose=False,
        **kwargs,
    )
    best = out_dir / "train" / "weights" / "best.pt"
    if not best.is_file():
        raise FruitSplatError(f"training finished without {best}; see the log above")
    return best
