"""Episode store throughput: append frames/s, bytes per frame, DataLoader samples/s.

Run from the repository root: ``PYTHONPATH=src python bench/data_loading.py``.
Builds a store of 20 synthetic episodes x 100 frames at 96 px (wrist and two tactile
images), then prints ``key=value`` lines. The images are smooth gradients with sensor
noise (sigma 4 grey levels), so bytes per frame sit between a clean render and noise.
Appends include computing contact energy and fsyncing every file at commit.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

from dexfruit.data.sampler import EpisodeDataset
from dexfruit.data.store import EpisodeStore, StoreConfig, store_info
from dexfruit.images import resize_square

EPISODES, FRAMES, SIZE, BATCH = 20, 100, 96, 64


def synthetic_episode(seed: int) -> tuple[dict, dict, dict]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:SIZE, :SIZE]
    base = np.stack([xx, yy, (xx + yy) // 2], axis=-1).astype(np.float32) * 2.5
    drift = np.arange(FRAMES, dtype=np.float32)[:, None, None, None] * 0.5

    def images() -> np.ndarray:
        noise = rng.normal(0.0, 4.0, (FRAMES, SIZE, SIZE, 3)).astype(np.float32)
        return np.clip(base + drift + noise, 0, 255).astype(np.uint8)

    episode = {"wrist_rgb": images(), "tactile_left": images(), "tactile_right": images()}
    episode |= {
        "pose": rng.normal(size=(FRAMES, 10)).astype(np.float32),
        "action": rng.normal(size=(FRAMES, 10)).astype(np.float32),
    }
    refs = {k: episode[k][0] for k in ("tactile_left", "tactile_right")}
    return episode, refs, {"seed": seed, "success": True}


def loader_rate(path: Path, workers: int, batches: int = 20) -> float:
    dataset = EpisodeDataset(path, split="train", val_ratio=0.0)
    loader = DataLoader(dataset, batch_size=BATCH, shuffle=True, num_workers=workers)
    iterator = iter(loader)
    next(iterator)  # worker start-up is not throughput
    start, samples = time.perf_counter(), 0
    for _ in range(batches):
        samples += len(next(iterator)["episode"])
    return samples / (time.perf_counter() - start)


def main() -> None:
    # On a busy 2-core machine torch's 2-thread uint8 stack (the default collate) took
    # 500 ms per batch instead of 1 ms; DataLoader workers already run one thread each.
    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="dexfruit-bench-"))
    try:
        path = work / "bench.zarr"
        episodes = [synthetic_episode(seed) for seed in range(EPISODES)]
        with EpisodeStore.create(path, StoreConfig(image_size=SIZE, tactile_size=SIZE)) as store:
            start = time.perf_counter()
            for episode in episodes:
                store.append_episode(*episode)
            elapsed = time.perf_counter() - start
        info = store_info(path)
        print(f"append_frames_per_s={EPISODES * FRAMES / elapsed:.0f}")
        print(f"bytes_per_frame={info['bytes_on_disk'] / info['frames']:.0f}")
        print(f"raw_bytes_per_frame={3 * SIZE * SIZE * 3 + 22 * 4}")
        for workers in (0, 2):
            print(f"loader_samples_per_s_workers{workers}={loader_rate(path, workers):.0f}")
        frames = np.random.default_rng(0).integers(0, 256, (32, 360, 640, 3), dtype=np.uint8)
        for size in (96, 224):
            resize_square(frames[:2], size)
            start = time.perf_counter()
            resize_square(frames, size)
            ms = 1e3 * (time.perf_counter() - start) / len(frames)
            print(f"resize_ms_640x360_to_{size}={ms:.2f}")
    finally:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()
