"""Training windows from an episode store, through the shared `preprocess_frames`."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset

from dexfruit.data import EpisodeStore
from dexfruit.data.sampler import SequenceSampler, train_val_split
from dexfruit.policy.config import PolicyConfig
from dexfruit.policy.preprocess import needed_keys, preprocess_frames

PER_STEP_KEYS = ("wrist_rgb", "tactile_left", "tactile_right", "pose")


class PolicyDataset(Dataset):
    """`SequenceSampler` windows of one split, preprocessed exactly as at inference.

    Items: the `preprocess_frames` tensors of the ``n_obs_steps`` observation frames plus
    ``action`` (horizon, 10) float32 in real units. Each DataLoader worker opens the store.
    """

    def __init__(
        self, store_path: str | Path, config: PolicyConfig, split: Literal["train", "val"]
    ) -> None:
        store = EpisodeStore.open(store_path, mode="r")
        train, val = train_val_split(store.n_episodes, config.val_ratio, config.seed)
        self.config = config
        self.episode_mask = train if split == "train" else val
        keys = [k for k in needed_keys(config) if k in PER_STEP_KEYS]
        self.sampler = SequenceSampler(
            store,
            (*keys, "action"),
            horizon=config.horizon,
            n_obs_steps=config.n_obs_steps,
            n_action_steps=config.n_action_steps,
            episode_mask=self.episode_mask,
        )

    def __len__(self) -> int:
        return len(self.sampler)

    def __getitem__(self, idx: int) -> dict[str, torch.Tensor]:
        window = self.sampler.sample_sequence(idx)
        n_obs = self.config.n_obs_steps
        frames = {k: v[:n_obs] if k in PER_STEP_KEYS else v for k, v in window.items()}
        item = preprocess_frames(frames, self.config)
        item["action"] = torch.from_numpy(window["action"])
        return item


def training_lowdim(store_path: str | Path, config: PolicyConfig) -> dict[str, np.ndarray]:
    """All pose and action steps of the training episodes (for fitting the normalizers)."""
    store = EpisodeStore.open(store_path, mode="r")
    train, _ = train_val_split(store.n_episodes, config.val_ratio, config.seed)
    slices = [store.episode_slice(int(i)) for i in np.flatnonzero(train)]
    steps = np.concatenate([np.arange(s.start, s.stop) for s in slices])
    return {k: store.array(k)[: store.n_frames][steps] for k in ("pose", "action")}


def data_fingerprint(store_path: str | Path, config: PolicyConfig) -> dict[str, Any]:
    """What the policy was trained on: store path, episode count, schema of the keys it reads.

    ``schema_hash`` covers only the keys and per-step shapes/dtypes, so a policy can be
    checked against another store or an env's observations with the same layout.
    """
    store = EpisodeStore.open(store_path, mode="r")
    keys = [k for k in needed_keys(config) if k in PER_STEP_KEYS] + ["action"]
    schema = {k: store.schema[k].to_json() for k in keys}
    digest = hashlib.sha256(json.dumps(schema, sort_keys=True).encode()).hexdigest()[:16]
    return {
        "store_path": str(Path(store_path).resolve()),
        "n_episodes": int(store.n_episodes),
        "keys": schema,
        "schema_hash": digest,
    }
