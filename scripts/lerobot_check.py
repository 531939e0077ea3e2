"""Load a DexFruit LeRobot export with LeRobot's own `LeRobotDataset` and check it.

Two halves in two environments, because LeRobot pins its own torch and cannot share ours:

- ``expect STORE OUT.npz`` runs in DexFruit's environment and writes what the episode store
  holds, frame by frame, under the LeRobot feature names `export_lerobot` gives it;
- ``load DATASET EXPECT.npz`` runs in LeRobot's environment, opens the export offline with
  `LeRobotDataset`, draws one shuffled batch through a torch DataLoader, prints LeRobot's
  version, the frames and episodes it sees and the batch's keys and shapes, and asserts that
  they match the store (low-dimensional values exactly, frames within the codec's loss).

`scripts/lerobot_check.sh` (`make lerobot-check`) builds both environments and runs both.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

MAX_GREY_ERROR = 3.0
"""Largest mean absolute error (0-255 grey levels) a decoded frame may have against the
store's: the export's H.264 at --crf 10 yuv444p measures about 1 (docs/episode-store.md), so
a frame from the wrong step or episode is far above it."""
INDEX_NAMES = ("episode_index", "frame_index", "index")


def expect(store_path: Path, out: Path) -> None:
    """The store's frames under LeRobot's names, as `export_lerobot` lays them out."""
    from dexfruit.data.lerobot import EXTRA_PREFIX, LOWDIM_KEYS, REFERENCE_OF, VIDEO_KEYS
    from dexfruit.data.store import IMAGE_KEYS, EpisodeStore

    with EpisodeStore.open(store_path) as store:
        extras = [k for k in store.schema if k not in IMAGE_KEYS and k not in LOWDIM_KEYS]
        names = LOWDIM_KEYS | {k: EXTRA_PREFIX + k for k in extras}
        columns: dict[str, list[np.ndarray]] = {
            name: [] for name in [*names.values(), *VIDEO_KEYS.values(), *INDEX_NAMES]
        }
        for i in range(store.n_episodes):
            steps, references = store.get_episode(i), store.references(i)
            length = len(steps["pose"])
            for key, name in names.items():
                columns[name].append(steps[key])
            for key, name in VIDEO_KEYS.items():
                if key in steps:
                    columns[name].append(steps[key])
                else:  # the sensor's reference, repeated at every step of its episode
                    reference = references[REFERENCE_OF[key]]
                    columns[name].append(np.broadcast_to(reference, (length, *reference.shape)))
            columns["episode_index"].append(np.full(length, i))
            columns["frame_index"].append(np.arange(length))
        n_episodes = store.n_episodes
    arrays = {name: np.concatenate(parts) for name, parts in columns.items() if parts}
    arrays["index"] = np.arange(len(arrays["episode_index"]))
    np.savez_compressed(out, n_episodes=np.array(n_episodes), **arrays)
    print(f"expect: {n_episodes} episodes, {len(arrays['index'])} frames from {store_path}")


def load(
    dataset: Path, expected_path: Path, batch_size: int, seed: int, video_backend: str | None
) -> None:
    """Open ``dataset`` with LeRobot, one batch through a DataLoader, compare with the store.
    ``video_backend``: LeRobot's decoder ("torchcodec", "pyav"); None = LeRobot's choice
    (torchcodec where it finds FFmpeg's libraries, else PyAV)."""
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local folder: never ask the hub
    import datasets
    import lerobot
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from torch.utils.data import DataLoader

    want = dict(np.load(expected_path))
    n_frames, n_episodes = len(want.pop("index")), int(want.pop("n_episodes"))
    data = LeRobotDataset(
        repo_id=f"local/{dataset.name}", root=dataset, video_backend=video_backend
    )
    print(
        f"lerobot {lerobot.__version__}, torch {torch.__version__}, datasets {datasets.__version__}"
    )
    print(
        f"LeRobotDataset: {data.num_frames} frames, {data.num_episodes} episodes, "
        f"{data.fps} fps, video backend {data._video_backend}"
    )
    assert data.num_frames == n_frames, f"LeRobot sees {data.num_frames} frames, store {n_frames}"
    assert data.num_episodes == n_episodes, (
        f"LeRobot sees {data.num_episodes} episodes, the store {n_episodes}"
    )
    loader = DataLoader(
        data, batch_size=batch_size, shuffle=True, generator=torch.Generator().manual_seed(seed)
    )
    batch = next(iter(loader))
    print(f"one batch of {batch_size}:")
    for key, value in sorted(batch.items()):
        shape = tuple(value.shape) if hasattr(value, "shape") else f"list of {len(value)}"
        print(f"  {key}: {shape} {getattr(value, 'dtype', type(value[0]).__name__)}")
    rows = batch["index"].numpy()
    missing = sorted(set(want) - set(batch))
    assert not missing, f"the batch lacks {missing}"
    for name, values in sorted(want.items()):
        got, expected = batch[name].numpy(), values[rows]
        if expected.ndim == 4:  # frames: LeRobot gives (B, C, H, W) floats in 0-1
            got = np.moveaxis(got, 1, -1) * 255.0
            assert got.shape == expected.shape, f"{name}: {got.shape}, store {expected.shape}"
            error = float(np.abs(got - expected).mean())
            print(f"  {name}: mean error {error:.2f} grey levels against the store")
            assert error < MAX_GREY_ERROR, f"{name}: frames differ from the store by {error:.1f}"
        else:
            got = got.reshape(expected.shape)
            assert np.array_equal(got, expected.astype(got.dtype)), f"{name} differs from the store"
    print(f"OK: {len(want)} features of {batch_size} frames match the store")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("expect", help="in DexFruit's environment: the store's frames to .npz")
    p.add_argument("store", type=Path)
    p.add_argument("out", type=Path)
    p = sub.add_parser("load", help="in LeRobot's environment: load the export and compare")
    p.add_argument("dataset", type=Path)
    p.add_argument("expected", type=Path)
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--video-backend", choices=["torchcodec", "pyav"])
    args = parser.parse_args()
    if args.command == "expect":
        expect(args.store, args.out)
    else:
        load(args.dataset, args.expected, args.batch_size, args.seed, args.video_backend)


if __name__ == "__main__":
    main()
