"""The bad-input campaign of issue #23, kept: one row per way a user gets a command wrong.

Each row types a real command line into a console entry point (`dexfruit` or `fruitsplat`,
in-process) and asserts what a user must see and keep: (a) a non-zero exit; (b) a last
line on stderr naming the culprit, with no traceback and no "unexpected" (a bug's
message); (c) nothing lost: every file, folder and link that existed before is the same
afterwards, byte for byte, and the outputs a refused command must not make do not exist.

The inputs are tiny and made once per module (stores of 16 px frames, a one-epoch policy
run, synthetic frames in place of rendered scans), so the module takes well under a
minute on one core.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
from PIL import Image
from test_hdf5_import import write_recording
from test_policy import EPISODES, SIZE, _episode, tiny_config
from test_store import make_config, make_episode

import dexfruit.cli
import dexfruit.fruitsplat.cli
from dexfruit.console import DEBUG_ENV
from dexfruit.data import EpisodeStore, KeySpec, StoreConfig
from dexfruit.fruitsplat.cameras import Camera, intrinsics, write_transforms
from dexfruit.policy.config import PolicyConfig
from dexfruit.policy.train import train
from dexfruit.privileged import FRUIT_STATE_KEY

MAINS = {"dexfruit": dexfruit.cli.main, "fruitsplat": dexfruit.fruitsplat.cli.main}
ROLLOUT = "rollout --episodes 1 --image-size 32 --tactile-size 32 --max-steps 2 --no-progress"
"""A rollout small enough to reach its checks quickly (the policy run's 32 px frames)."""
SPLAT = "--quick --steps 5 --no-progress"


# -- what the rows name: made once, copied into each test's folder ------------------------


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The inputs that take a store or a training run to make."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("originals")
    made = {"store": root / "s.zarr", "store2": root / "b.zarr", "empty": root / "e.zarr"}
    for path, seeds in ((made["store"], range(3)), (made["store2"], [10]), (made["empty"], [])):
        with EpisodeStore.create(path, make_config()) as store:
            for seed in seeds:
                store.append_episode(*make_episode(seed))
    policy_store = root / "policy.zarr"
    extra = {FRUIT_STATE_KEY: KeySpec("float32", (4,))}
    config = StoreConfig(image_size=SIZE, tactile_size=SIZE, extra_keys=extra)
    with EpisodeStore.create(policy_store, config) as store:
        for i in range(EPISODES):
            store.append_episode(*_episode(i), {"success": True, "seed": i})
    made["run"] = root / "run"
    train(tiny_config(variant="touch", epochs=1), policy_store, made["run"], progress=False)
    made["recordings"] = root / "recordings"
    made["recordings"].mkdir()
    write_recording(made["recordings"] / "episode_0.hdf5", 4, 0)
    return made


def _copy(source: Path, path: Path) -> None:
    shutil.copytree(source, path, symlinks=True)


def _image(path: Path, array: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(array).save(path)


def _fruit_frame(i: int) -> np.ndarray:
    """A 32 px frame: a red disc on a grey backdrop, shifted a little per frame."""
    yy, xx = np.mgrid[0:32, 0:32]
    image = np.full((32, 32, 3), 200, np.uint8)
    image[(yy - 16) ** 2 + (xx - 14 - i % 4) ** 2 < 64] = (200, 30, 30)
    return image


def _posed(path: Path, nan: bool = False) -> None:
    """images/ and a transforms.json of 8 cameras around them (NaN in one, if asked)."""
    cameras = []
    for i in range(8):
        _image(path / "images" / f"frame_{i:05d}.png", _fruit_frame(i))
        c2w = np.eye(4)
        c2w[:3, 3] = (np.cos(i), np.sin(i), 0.2)
        cameras.append(
            Camera(f"frame_{i:05d}", path / "images" / f"frame_{i:05d}.png",
                   intrinsics(30, 30, 16, 16), 32, 32, c2w)
        )  # fmt: skip
    write_transforms(path / "transforms.json", cameras)
    if nan:
        data = json.loads((path / "transforms.json").read_text())
        data["frames"][3]["transform_matrix"][0][3] = float("nan")
        (path / "transforms.json").write_text(json.dumps(data))


def _earlier_run(path: Path) -> None:
    """A finished run's files, each with its own content, and its stages' outputs."""
    for name in ("report.json", "splat.ply", "index.html", "config.json", "transforms.json"):
        (path / name).parent.mkdir(parents=True, exist_ok=True)
        (path / name).write_text(f"earlier {name}")
    for name in ("frames/frame_00000.png", "masks/fruit/frame_00000.png", "sfm/database.db"):
        (path / name).parent.mkdir(parents=True, exist_ok=True)
        (path / name).write_bytes(f"earlier {name}".encode())


def _labelled_scan(path: Path, masks: bool = True) -> None:
    for i in range(3):
        _image(path / "images" / f"frame_{i:05d}.png", _fruit_frame(i))
        if masks:
            bruise = np.zeros((32, 32), np.uint8)
            bruise[12:18, 12:18] = 255
            _image(path / "masks" / f"bruise_{i:05d}.png", bruise)


def _truncate_weights(run: Path, path: Path) -> None:
    _copy((run / "checkpoints" / "last").resolve(), path)
    weights = path / "ema.safetensors"
    weights.write_bytes(weights.read_bytes()[:100])


def _other_network(run: Path, path: Path) -> None:
    _copy((run / "checkpoints" / "last").resolve(), path)
    config = PolicyConfig.load(path / "config.json").to_dict() | {"kernel_size": 3}
    PolicyConfig.from_dict(config).save(path / "config.json")


def _chunks(store: Path) -> list[Path]:
    files = sorted(p for p in (store / "data" / "wrist_rgb").rglob("*") if p.is_file())
    return [p for p in files if p.name != "zarr.json"]


def _write_video(path: Path, frames: np.ndarray) -> None:
    iio.imwrite(path, frames, fps=10, codec="libx264", macro_block_size=1)


def _wall_video(path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = np.full((30, 96, 96, 3), 200, dtype=np.uint8)
    frames += rng.integers(0, 8, frames.shape, dtype=np.uint8)  # a plain, slightly noisy wall
    _write_video(path, frames)


Maker = Callable[["World", Path], object]
MAKERS: dict[str, Maker] = {
    "store": lambda w, p: _copy(w.originals["store"], p),
    "store2": lambda w, p: _copy(w.originals["store2"], p),
    "empty": lambda w, p: _copy(w.originals["empty"], p),
    "locked": lambda w, p: w.hold(p),
    "truncated": lambda w, p: (
        _copy(w.originals["store"], p),
        _chunks(p)[7].write_bytes(_chunks(p)[7].read_bytes()[:10]),
    ),
    "deleted": lambda w, p: (_copy(w.originals["store"], p), _chunks(p)[3].unlink()),
    "run": lambda w, p: _copy(w.originals["run"], p),
    "dangling": lambda w, p: (
        _copy(w.originals["run"], p),
        (p / "checkpoints" / "last").unlink(),
        (p / "checkpoints" / "last").symlink_to("epoch_0099"),
    ),
    "broken": lambda w, p: _truncate_weights(w.originals["run"], p),
    "othernet": lambda w, p: _other_network(w.originals["run"], p),
    "recordings": lambda w, p: _copy(w.originals["recordings"], p),
    "file": lambda w, p: p.write_text("a user's notes"),
    "folder": lambda w, p: (p.mkdir(), (p / "notes.txt").write_text("a user's notes")),
    "emptydir": lambda w, p: p.mkdir(),
    "missing": lambda w, p: None,
    "out": lambda w, p: None,
    "png": lambda w, p: _image(p.with_suffix(".png"), _fruit_frame(0)),
    "wide": lambda w, p: _image(p.with_suffix(".png"), np.zeros((32, 64, 3), np.uint8)),
    "dot": lambda w, p: _image(p.with_suffix(".png"), np.zeros((1, 1, 3), np.uint8)),
    "notpng": lambda w, p: p.with_suffix(".png").write_bytes(b"not a png"),
    "posed": lambda w, p: _posed(p),
    "nanposed": lambda w, p: _posed(p, nan=True),
    "grey": lambda w, p: [
        _image(p / f"img_{i:02d}.png", np.full((32, 32, 3), 128, np.uint8)) for i in range(10)
    ],
    "earlier": lambda w, p: _earlier_run(p),
    "corrupt": lambda w, p: p.with_suffix(".mp4").write_bytes(np.random.default_rng(0).bytes(5000)),
    "wall": lambda w, p: _wall_video(p.with_suffix(".mp4")),
    "scan": lambda w, p: _labelled_scan(p),
    "unlabelled": lambda w, p: _labelled_scan(p, masks=False),
    "dataset": lambda w, p: (
        _image(p / "images" / "train" / "x.png", _fruit_frame(0)),
        (p / "dataset.yaml").write_text("path: an earlier export\n"),
    ),
    "badreport": lambda w, p: (
        p.mkdir(),
        (p / "splat.ply").write_text("ply"),
        (p / "report.json").write_text("{not json"),
    ),
    "yaml": lambda w, p: p.with_suffix(".yaml").write_text("path: .\n"),
    "badpt": lambda w, p: p.with_suffix(".pt").write_bytes(b"not weights"),
    "clipdir": lambda w, p: p.with_suffix(".gif").mkdir(),
}
SUFFIXED = {"png": ".png", "wide": ".png", "dot": ".png", "notpng": ".png", "corrupt": ".mp4"}
SUFFIXED |= {"wall": ".mp4", "yaml": ".yaml", "badpt": ".pt", "clipdir": ".gif"}


class World(dict):
    """The paths a row's command line names (``{store}``, ``{file}`` ...), each made on
    first use in the test's own folder; `hold` keeps a store open as a live writer would."""

    def __init__(self, root: Path, originals: dict[str, Path]) -> None:
        super().__init__()
        self.root, self.originals = root, originals
        self.writers: list[EpisodeStore] = []

    def __missing__(self, name: str) -> str:
        path = self.root / name
        MAKERS[name](self, path)
        self[name] = str(path.with_suffix(SUFFIXED.get(name, "")))
        return self[name]

    def hold(self, path: Path) -> None:
        _copy(self.originals["store"], path)
        self.writers.append(EpisodeStore.open(path, mode="a"))


def snapshot(root: Path) -> dict[str, bytes | str]:
    """Every file's bytes, every link's target and every folder under ``root``."""
    found: dict[str, bytes | str] = {}
    for folder, dirs, files in os.walk(root):  # does not follow links
        for name in [*dirs, *files]:
            path = Path(folder, name)
            key = str(path.relative_to(root))
            if path.is_symlink():
                found[key] = f"link to {os.readlink(path)}"
            elif path.is_dir():
                found[key] = "folder"
            else:
                found[key] = path.read_bytes()
    return found


# -- the rows ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    """One bad command line: what its message must say, and what must not appear."""

    command: str
    """``dexfruit ...`` or ``fruitsplat ...`` with ``{name}`` for the paths of `MAKERS`."""
    expect: str
    """A regex the last line of stderr must match."""
    culprit: str = ""
    """A template like `command` the last line must contain (default: its first path)."""
    absent: tuple[str, ...] = ()
    """Templates of paths the refused command must not create."""
    patch: dict[str, object] = field(default_factory=dict)
    """Attributes set for the call, e.g. a simulator that must never be reached."""
    prepare: Callable[[World], None] | None = None


def _never(*args: object, **kwargs: object) -> None:
    raise AssertionError("the command got past its checks before refusing")


NEVER_SIMULATE = {"dexfruit.evaluation.rollout.PickPlaceEnv": _never}
LEFTOVER = re.compile(r"\.previous$|\.tmp-|\.(merging|exporting|scanning|creating|replaced)-")
"""Names of the temporary copies commands build beside their outputs."""

ROWS = {
    # Issue item 1: an input is also the merge output; item 10: the output exists.
    "merge-input-is-output": Row(
        "dexfruit data merge --overwrite {store} {store} {store2}", "also one of its inputs"
    ),
    "merge-second-input-is-output": Row(
        "dexfruit data merge --overwrite {store2} {store} {store2}", "also one of its inputs"
    ),
    "merge-output-exists": Row("dexfruit data merge {store2} {store}", "--overwrite"),
    "merge-overwrite-a-folder-of-other-files": Row(
        "dexfruit data merge --overwrite {folder} {store}", "replaces only an episode store"
    ),
    "merge-overwrite-a-file": Row(
        "dexfruit data merge --overwrite {file} {store}", "replaces only an episode store"
    ),
    "merge-overwrite-a-store-being-written": Row(
        "dexfruit data merge --overwrite {locked} {store}", "already open for appending"
    ),
    "merge-a-missing-input": Row(
        "dexfruit data merge {out} {store} {missing}", "not a directory", "{missing}", ("{out}",)
    ),
    "merge-stores-of-other-image-sizes": Row(
        "dexfruit data merge {out} {store} {empty}",
        "keys differ|image size differs",
        "cannot merge",
        ("{out}",),
        prepare=lambda w: EpisodeStore.create(
            w["empty"], StoreConfig(image_size=8, tactile_size=8), overwrite=True
        ).close(),
    ),
    # Item 2: a failed fruitsplat run into a folder holding an earlier run.
    "splat-earlier-run-needs-overwrite": Row(
        f"fruitsplat run {{grey}} --out {{earlier}} {SPLAT}", "--overwrite", "{earlier}"
    ),
    "splat-failed-overwrite-keeps-the-earlier-run": Row(
        f"fruitsplat run {{grey}} --out {{earlier}} --overwrite {SPLAT}",
        "no fruit found",
        "{earlier}/masks/fruit",
        ("{earlier}/masks/fruit/frame_00001.png",),
    ),
    "splat-input-inside-the-run-it-replaces": Row(
        f"fruitsplat run {{earlier}}/frames --out {{earlier}} --overwrite {SPLAT}",
        "part of the earlier run",
    ),
    "splat-corrupt-video": Row(
        f"fruitsplat run {{corrupt}} --out {{out}} {SPLAT}",
        "cannot read video",
        absent=("{out}/report.json", "{out}/splat.ply"),
    ),
    "splat-video-without-fruit": Row(
        f"fruitsplat run {{wall}} --out {{out}} {SPLAT}",
        "no fruit found",
        "{out}/masks/fruit",
        ("{out}/report.json",),
    ),
    # Item 3: train into a folder that holds another run.
    "train-into-another-run": Row(
        "dexfruit train --data {store} --out {run} --epochs 1 --no-progress",
        "already holds a training run",
        "{run}",
    ),
    # Item 4: `last` names no checkpoint (deleted by hand, or a kill left it so).
    "rollout-last-names-no-checkpoint": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{dangling}}", "names no checkpoint"
    ),
    # Item 5: a video path that cannot be written fails before the first episode.
    "rollout-video-of-another-format": Row(
        f"dexfruit {ROLLOUT} --video {{out}}.avi", "must end in", patch=NEVER_SIMULATE
    ),
    "rollout-video-under-a-file": Row(
        f"dexfruit {ROLLOUT} --video {{file}}/ep.gif", "cannot create", patch=NEVER_SIMULATE
    ),
    "rollout-video-is-a-folder": Row(
        f"dexfruit {ROLLOUT} --video {{clipdir}}", "is a directory", patch=NEVER_SIMULATE
    ),
    # Item 6: damaged chunks are found; train refuses such a store before it starts.
    "validate-truncated-chunk": Row(
        "dexfruit data validate {truncated}", r"data/wrist_rgb frames 0-11 cannot be read"
    ),
    "validate-quick-deleted-chunk": Row(
        "dexfruit data validate --quick {deleted}", "missing 1 of the 12 chunks"
    ),
    "train-on-a-store-with-a-deleted-chunk": Row(
        "dexfruit train --data {deleted} --out {out} --no-progress",
        "missing 1 of the 12 chunks",
        absent=("{out}",),
    ),
    # Item 7: --poses lists frames that are not INPUT's, or INPUT is a video.
    "splat-poses-of-other-frames": Row(
        f"fruitsplat run {{grey}} --poses {{posed}}/transforms.json --out {{out}} {SPLAT}",
        "is not in",
        "{grey}",
        ("{out}/report.json",),
    ),
    "splat-poses-with-a-video": Row(
        f"fruitsplat run {{wall}} --poses {{posed}}/transforms.json --out {{out}} {SPLAT}",
        "is not a folder",
        absent=("{out}/report.json",),
    ),
    # Item 8: a 1x1 image is no sensor frame (and other tactile input).
    "tactile-1px-frame": Row(
        "dexfruit tactile energy --reference {dot} {dot}", "too small for a sensor frame"
    ),
    "tactile-sizes-differ": Row(
        "dexfruit tactile energy --reference {png} {wide}",
        "same sensor at the same resolution",
        "64x32",
    ),
    "tactile-not-an-image": Row(
        "dexfruit tactile energy --reference {notpng} {png}", "cannot read image"
    ),
    "tactile-missing-reference": Row(
        "dexfruit tactile energy --reference {missing} {png}", "cannot read image"
    ),
    "tactile-frame-is-a-folder": Row(
        "dexfruit tactile energy --reference {png} {emptydir}",
        "cannot read image",
        "{emptydir}",
    ),
    # Item 9: runs that could not train, scans that could not be reconstructed.
    "train-zero-epochs": Row(
        "dexfruit train --data {store} --out {out} --epochs 0",
        "at least 1",
        "0",
        ("{out}",),
    ),
    "train-zero-batch-size": Row(
        "dexfruit train --data {store} --out {out} --batch-size 0",
        "at least 1",
        "0",
        ("{out}",),
    ),
    "scan-one-frame": Row(
        "dexfruit scan --frames 1 --out {out}", "at least 3 frames", "1", ("{out}",)
    ),
    "scan-8px-images": Row(
        "dexfruit scan --image-size 8 --out {out}", "32-4096 px", "8", ("{out}",)
    ),
    "scan-negative-grasps": Row(
        "dexfruit scan --grasps -1 --out {out}", "grasps must be 0 or more", "-1", ("{out}",)
    ),
    "scan-into-a-folder-with-files": Row(
        "dexfruit scan --frames 3 --image-size 32 --out {folder}", "not empty"
    ),
    # Item 10: damaged checkpoints, imports from nowhere, NaN poses, zero frames.
    "rollout-truncated-weights": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{broken}}",
        "cannot be read.*damaged",
        "{broken}/ema.safetensors",
    ),
    "rollout-config-of-another-network": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{othernet}}",
        "does not fit the network",
        "{othernet}/config.json",
    ),
    "import-from-a-missing-directory": Row(
        "dexfruit data import-hdf5 {missing} {out}", "does not exist", absent=("{out}",)
    ),
    "import-from-a-file": Row(
        "dexfruit data import-hdf5 {file} {out}", "is a file", absent=("{out}",)
    ),
    "splat-poses-with-nan": Row(
        f"fruitsplat run {{nanposed}}/images --poses {{nanposed}}/transforms.json "
        f"--out {{out}} {SPLAT}",
        "NaN or infinity",
        "frame 3 of {nanposed}/transforms.json",
        ("{out}/report.json",),
    ),
    "scan-zero-frames": Row(
        "dexfruit scan --frames 0 --out {out}", "at least 3 frames", "0", ("{out}",)
    ),
    # -- the kinds of case nobody listed ---------------------------------------------------
    "info-missing-store": Row("dexfruit data info {missing}", "not a directory"),
    "info-file-as-store": Row("dexfruit data info {file}", "not a directory"),
    "info-folder-that-is-no-store": Row("dexfruit data info {folder}", "not a zarr v3 group"),
    "validate-empty-store": Row("dexfruit data validate {empty}", "no episodes"),
    "validate-missing-store": Row("dexfruit data validate {missing}", "not a directory"),
    "view-no-such-episode": Row(
        "dexfruit data view {store} --episode 7 --out {out}.mp4",
        "no episode 7",
        "{store}",
        ("{out}.mp4",),
    ),
    "view-empty-store": Row(
        "dexfruit data view {empty} --out {out}.gif", "no episodes", absent=("{out}.gif",)
    ),
    "view-out-is-no-video": Row(
        "dexfruit data view {store} --out {out}.txt",
        "must end in one of .gif, .mp4",
        "{out}.txt",
        ("{out}.txt",),
    ),
    "view-out-is-a-folder": Row(
        "dexfruit data view {store} --out {emptydir}", "must end in one of", "{emptydir}"
    ),
    "view-actions-plot-is-no-image": Row(
        "dexfruit data view {store} --out {out}.gif --actions-plot {out}.txt",
        "must name an image file",
        "{out}.txt",
        ("{out}.txt",),
    ),
    "import-from-a-folder-without-recordings": Row(
        "dexfruit data import-hdf5 {emptydir} {out}", "no episode_", absent=("{out}",)
    ),
    "import-every-zero": Row(
        "dexfruit data import-hdf5 {recordings} {out} --every 0",
        "must be positive",
        "0",
        ("{out}",),
    ),
    "import-into-a-folder-that-is-no-store": Row(
        "dexfruit data import-hdf5 {recordings} {folder} --image-size 8 --no-progress",
        "not a zarr v3 group",
        "{folder}",
    ),
    "import-into-a-store-being-written": Row(
        "dexfruit data import-hdf5 {recordings} {locked} --image-size 8 --no-progress",
        "already open for appending",
        "{locked}",
    ),
    "import-4px-images": Row(
        "dexfruit data import-hdf5 {recordings} {out} --image-size 4 --no-progress",
        "at least 8 px",
        "4",
        ("{out}",),
    ),
    "train-missing-store": Row(
        "dexfruit train --data {missing} --out {out}", "not a directory", absent=("{out}",)
    ),
    "train-empty-store": Row(
        "dexfruit train --data {empty} --out {out}", "no episodes", absent=("{out}",)
    ),
    "train-out-is-a-file": Row(
        "dexfruit train --data {store} --out {file} --no-progress", "is a file", "{file}"
    ),
    "train-init-from-nowhere": Row(
        "dexfruit train --data {store} --out {out} --init-from {missing} --no-progress",
        "not a complete policy checkpoint",
        "{missing}",
        ("{out}",),
    ),
    "train-init-from-and-resume": Row(
        "dexfruit train --data {store} --out {run} --resume --init-from {run}",
        "choose one of resume",
        "resume",
    ),
    "train-resume-nothing": Row(
        "dexfruit train --data {store} --out {out} --resume",
        "nothing to resume",
        "{out}",
        ("{out}",),
    ),
    "train-relative-dim-out-of-range": Row(
        "dexfruit train --data {store} --out {out} --relative-dims 12",
        "relative_dims must lie in",
        "12",
        ("{out}",),
    ),
    "train-unknown-variant": Row(
        "dexfruit train --data {store} --out {out} --variant smell",
        "invalid choice",
        "smell",
        ("{out}",),
    ),
    "export-missing-checkpoint": Row(
        "dexfruit export-policy {missing} {out}",
        "not a complete policy checkpoint",
        absent=("{out}",),
    ),
    "export-a-store-as-checkpoint": Row(
        "dexfruit export-policy {store} {out}",
        "not a complete policy checkpoint",
        absent=("{out}",),
    ),
    "export-into-a-file": Row("dexfruit export-policy {run} {file}", "is a file", "{file}"),
    "export-into-the-run-itself": Row(
        "dexfruit export-policy {run} {run}", "holds a training run", "{run}"
    ),
    "export-into-a-checkpoint-link": Row(
        "dexfruit export-policy {run} {run}/checkpoints/last",
        "is a file or a link",
        "{run}/checkpoints/last",
    ),
    "export-into-a-store": Row(
        "dexfruit export-policy {run} {store}", "holds a zarr store", "{store}"
    ),
    "rollout-zero-episodes": Row(
        "dexfruit rollout --episodes 0", "at least 1", "0", patch=NEVER_SIMULATE
    ),
    "rollout-samples-without-a-policy": Row(
        "dexfruit rollout --episodes 1 --samples 8",
        "pass --checkpoint",
        "--samples",
        patch=NEVER_SIMULATE,
    ),
    "rollout-zero-steps": Row(
        "dexfruit rollout --episodes 1 --max-steps 0", "max_steps", "0", patch=NEVER_SIMULATE
    ),
    "rollout-0px-images": Row(
        "dexfruit rollout --episodes 1 --image-size 0",
        "at least 8 px",
        "0",
        patch=NEVER_SIMULATE,
    ),
    "rollout-negative-tactile-size": Row(
        "dexfruit rollout --episodes 1 --tactile-size -5",
        "at least 8 px",
        "-5",
        patch=NEVER_SIMULATE,
    ),
    "rollout-unknown-size": Row(
        "dexfruit rollout --fruit tomato --size large --episodes 1",
        "tomato has no size 'large'",
        "large",
    ),
    "rollout-unknown-fruit": Row("dexfruit rollout --fruit kiwi", "invalid choice", "kiwi"),
    "rollout-start-spread-off-the-square": Row(
        f"dexfruit {ROLLOUT} --start-spread 0.5", "start_spread must be in", "0.5"
    ),
    "rollout-missing-checkpoint": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{missing}}", "not a complete policy checkpoint"
    ),
    "rollout-store-as-checkpoint": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{store}}", "not a complete policy checkpoint"
    ),
    "rollout-zero-samples": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{run}} --samples 0",
        "samples must be at least 1",
        "0",
    ),
    "rollout-latency-past-the-chunk": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{run}} --latency-steps 9", "latency_steps", "[0, 3]"
    ),
    "rollout-unknown-device": Row(
        f"dexfruit {ROLLOUT} --checkpoint {{run}} --device tpu", "unknown torch device", "tpu"
    ),
    "collect-0px-images": Row(
        "dexfruit collect --fruit tomato --episodes 1 --image-size 0 --out {out} --no-progress",
        "at least 8 px",
        "0",
        ("{out}",),
    ),
    "collect-zero-episodes": Row(
        "dexfruit collect --fruit tomato --episodes 0 --out {out} --no-progress",
        "episodes must be at least 1",
        "0",
        ("{out}",),
    ),
    "reproduce-zero-jobs": Row(
        "dexfruit reproduce --profile smoke --jobs 0 --out {out}", "at least 1", "0", ("{out}",)
    ),
    "reproduce-into-a-folder-that-is-no-run": Row(
        "dexfruit reproduce --profile smoke --out {folder}", "holds no reproduce run"
    ),
    "collect-unknown-size": Row(
        "dexfruit collect --fruit tomato --size large --out {out} --no-progress",
        "tomato has no size 'large'",
        "large",
        ("{out}",),
    ),
    "collect-into-a-file": Row(
        "dexfruit collect --fruit strawberry --episodes 1 --out {file} --no-progress",
        "not a directory",
    ),
    "collect-into-a-folder-that-is-no-store": Row(
        "dexfruit collect --fruit strawberry --episodes 1 --out {folder} --no-progress",
        "not a zarr v3 group",
    ),
    "collect-into-a-store-of-another-fruit": Row(
        "dexfruit collect --fruit tomato --episodes 9 --out {store} --no-progress",
        "holds strawberry episodes",
    ),
    "collect-into-a-store-being-written": Row(
        "dexfruit collect --fruit strawberry --episodes 9 --out {locked} --no-progress",
        "already open for appending",
    ),
    "scan-unknown-size": Row(
        "dexfruit scan --fruit tomato --size large --frames 3 --image-size 32 --out {out}",
        "tomato has no size 'large'",
        "large",
        ("{out}",),
    ),
    "scan-into-a-file": Row("dexfruit scan --frames 3 --image-size 32 --out {file}", "is a file"),
    "scan-huge-images": Row(
        "dexfruit scan --frames 3 --image-size 100000 --out {out}",
        "32-4096 px",
        "100000",
        ("{out}",),
    ),
    "snapshot-unknown-size": Row(
        "dexfruit snapshot --fruit tomato --size large --out {out}",
        "no size 'large'",
        "large",
    ),
    "splat-missing-input": Row(
        f"fruitsplat run {{missing}} --out {{out}} {SPLAT}", "does not exist", absent=("{out}",)
    ),
    "splat-input-is-no-video": Row(
        f"fruitsplat run {{file}} --out {{out}} {SPLAT}",
        "neither a folder nor a video",
        absent=("{out}/report.json",),
    ),
    "splat-folder-without-images": Row(
        f"fruitsplat run {{emptydir}} --out {{out}} {SPLAT}",
        "no images",
        absent=("{out}/report.json",),
    ),
    "splat-zero-frames": Row(
        f"fruitsplat run {{grey}} --out {{out}} --frames 0 {SPLAT}", "too few", "0", ("{out}",)
    ),
    "splat-4px-max-size": Row(
        f"fruitsplat run {{grey}} --out {{out}} --max-size 4 {SPLAT}",
        "too small",
        "4",
        ("{out}",),
    ),
    "splat-zero-steps": Row(
        "fruitsplat run {grey} --out {out} --quick --steps 0",
        "steps >= 1",
        "steps",
        ("{out}",),
    ),
    "splat-out-is-a-file": Row(
        f"fruitsplat run {{grey}} --out {{file}} {SPLAT}", "is a file", "{file}"
    ),
    "splat-poses-missing": Row(
        f"fruitsplat run {{grey}} --poses {{missing}} --out {{out}} {SPLAT}",
        "no transforms file",
        "{missing}",
        ("{out}/report.json",),
    ),
    "splat-poses-not-json": Row(
        f"fruitsplat run {{grey}} --poses {{png}} --out {{out}} {SPLAT}",
        "not valid JSON",
        "{png}",
        ("{out}/report.json",),
    ),
    "splat-unknown-bruise-masker": Row(
        f"fruitsplat run {{grey}} --bruise-masks foo --out {{out}} {SPLAT}",
        "unknown bruise masker",
        "foo",
        ("{out}",),
    ),
    "splat-missing-unet": Row(
        f"fruitsplat run {{grey}} --bruise-masks unet:{{missing}} --out {{out}} {SPLAT}",
        "no bruise U-Net",
        "{missing}",
        ("{out}",),
    ),
    "splat-yolo-weights-of-no-weights-file": Row(
        f"fruitsplat run {{grey}} --bruise-masks yolo:{{file}} --out {{out}} {SPLAT}",
        r"no YOLO weights \(\.pt\)",
        "{file}",
        ("{out}",),
    ),
    "splat-yolo-weights-damaged": Row(
        f"fruitsplat run {{grey}} --bruise-masks yolo:{{badpt}} --out {{out}} {SPLAT}",
        "cannot be loaded as YOLO weights",
        "{badpt}",
        ("{out}",),
    ),
    "splat-unknown-device": Row(
        f"fruitsplat run {{grey}} --device tpu --out {{out}} {SPLAT}",
        "unknown torch device",
        "tpu",
        ("{out}",),
    ),
    "splat-threshold-out-of-range": Row(
        f"fruitsplat run {{grey}} --fruit-threshold 2 --out {{out}} {SPLAT}",
        r"\[0, 1\]",
        "2.0",
        ("{out}",),
    ),
    "compare-missing-run": Row("fruitsplat compare {missing} {earlier}", "does not exist"),
    "compare-a-run-with-itself": Row(
        "fruitsplat compare {earlier} {earlier}", "both the before and the after"
    ),
    "compare-report-not-json": Row(
        "fruitsplat compare {badreport} {earlier}",
        "not valid JSON",
        "{badreport}/report.json",
    ),
    "dataset-into-the-scan": Row(
        "fruitsplat export-bruise-dataset {scan} --out {scan}", "overlaps the scan"
    ),
    "dataset-into-the-folder-of-its-scans": Row(
        "fruitsplat export-bruise-dataset {scan} --out {root}", "overlaps the scan", "{root}"
    ),
    "dataset-earlier-needs-overwrite": Row(
        "fruitsplat export-bruise-dataset {scan} --out {dataset}", "--overwrite", "{dataset}"
    ),
    "dataset-into-a-folder-of-other-files": Row(
        "fruitsplat export-bruise-dataset {scan} --out {folder} --overwrite",
        "not an earlier dataset",
        "{folder}",
    ),
    "dataset-into-a-file": Row(
        "fruitsplat export-bruise-dataset {scan} --out {file}", "is a file", "{file}"
    ),
    "dataset-val-share-out-of-range": Row(
        "fruitsplat export-bruise-dataset {scan} --out {out} --val-share 2",
        "must lie between 0 and 1",
        "2.0",
        ("{out}",),
    ),
    "dataset-scan-without-masks": Row(
        "fruitsplat export-bruise-dataset {unlabelled} --out {dataset} --overwrite",
        "have no bruise mask",
        "{unlabelled}",
    ),
    "unet-scan-without-images": Row(
        "fruitsplat train-bruise-unet {emptydir} --out {out} --no-progress",
        "no images",
        absent=("{out}",),
    ),
    "yolo-missing-dataset": Row(
        "fruitsplat train-bruise-model {missing} --out {out}",
        "no dataset file",
        absent=("{out}",),
    ),
    "yolo-weights-as-architecture": Row(
        "fruitsplat train-bruise-model {yaml} --out {out} --model yolo11n-seg.pt",
        "not an architecture .yaml",
        "yolo11n-seg.pt",
        ("{out}",),
    ),
}


@pytest.fixture
def world(tmp_path: Path, originals: dict[str, Path]) -> Iterator[World]:
    made = World(tmp_path / "world", originals)
    made.root.mkdir()
    made["root"] = str(made.root)
    yield made
    for writer in made.writers:
        writer.close()


def _run(command: str, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    """The exit status and stderr of a command line, as a shell would see them."""
    program, *argv = command.split()
    try:
        code = MAINS[program](argv)
    except SystemExit as stop:  # argparse, or a message given to SystemExit
        if isinstance(stop.code, str):
            print(stop.code, file=sys.stderr)
            code = 1
        else:
            code = stop.code
    return code, capsys.readouterr().err


@pytest.mark.parametrize("row", ROWS.values(), ids=ROWS.keys())
def test_bad_input_is_refused_by_name_and_loses_nothing(
    row: Row, world: World, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    torch.set_num_threads(1)
    command = row.command.format_map(world)
    culprit = (row.culprit or re.search(r"\{\w+\}", row.command).group()).format_map(world)
    absent = [Path(template.format_map(world)) for template in row.absent]
    if row.prepare is not None:
        row.prepare(world)
    for target, value in row.patch.items():
        monkeypatch.setattr(target, value)
    before = snapshot(world.root)

    code, err = _run(command, capsys)

    lines = [line for line in err.replace("\r", "\n").splitlines() if line.strip()]
    assert code != 0, err
    assert lines, "no message on stderr"
    assert "Traceback" not in err and "unexpected" not in lines[-1], err
    assert culprit in lines[-1], f"{culprit!r} not named in {lines[-1]!r}"
    assert re.search(row.expect, lines[-1]), lines[-1]
    after = snapshot(world.root)
    changed = sorted(k for k, v in before.items() if after.get(k) != v)
    assert not changed, f"lost or changed: {changed}"
    assert not [p for p in absent if p.exists()]
    assert not [k for k in after if LEFTOVER.search(k)], "a temporary copy was left behind"
