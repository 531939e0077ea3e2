"""Training windows from an episode store, through the shared `preprocess_frames`."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from dexfruit.data import EpisodeStore
from dexfruit.data.sampler import SequenceSampler, train_val_split, window_steps
from dexfruit.data.store import OBSERVATION_KEYS
from dexfruit.policy.config import PolicyConfig
from dexfruit.policy.preprocess import needed_keys, preprocess_frames, tool_relative_state
from dexfruit.privileged import FRUIT_STATE_KEY


class PolicyDataset(Dataset):
    """`SequenceSampler` windows of one split, preprocessed exactly as at inference.

    Items: the `preprocess_frames` tensors of the ``n_obs_steps`` observation frames plus
    ``action`` (horizon, 10) float32 in real units. Each DataLoader worker opens the store.

    `preprocess_frames` works step by step, so when the split's frames fit in
    ``config.frame_cache_mb`` they are preprocessed once, an episode at a time, and a
    window gathers its steps from that cache: the same tensors (a test compares the two
    ways) without reading and preprocessing each frame again in every epoch.
    """

    def __init__(
        self,
        store_path: str | Path,
        config: PolicyConfig,
        split: Literal["train", "val"],
        progress: bool = False,
    ) -> None:
        store = EpisodeStore.open(store_path, mode="r")
        train, val = train_val_split(store.n_episodes, config.val_ratio, config.seed)
        self.config = config
        self.episode_mask = train if split == "train" else val
        self.frame_keys = [k for k in needed_keys(config) if k in OBSERVATION_KEYS]
        self.sampler = SequenceSampler(
            store,
            (*self.frame_keys, "action"),
            horizon=config.horizon,
            n_obs_steps=config.n_obs_steps,
            n_action_steps=config.n_action_steps,
            episode_mask=self.episode_mask,
        )
        slices = {int(e): store.episode_slice(int(e)) for e in np.flatnonzero(self.episode_mask)}
        self._episode_steps = {e: np.arange(s.start, s.stop) for e, s in slices.items()}
        self._n_frames = store.n_frames
        self._frames: dict[str, torch.Tensor] | None = None
        self._cache_row = np.zeros(0, dtype=np.int64)
        budget = config.frame_cache_mb * 2**20
        if len(self.sampler) and budget > 0 and self.cache_bytes() <= budget:
            self._build_cache(progress, f"caching {split} frames")

    def __len__(self) -> int:
        return len(self.sampler)

    @property
    def cached(self) -> bool:
        """Whether windows are gathered from preprocessed frames in RAM."""
        return self._frames is not None

    def _preprocessed(self, episode: int, steps: np.ndarray) -> dict[str, torch.Tensor]:
        frames = {k: self.sampler.read(k, steps) for k in self.frame_keys}
        return preprocess_frames(frames | self.sampler.references(episode), self.config)

    def cache_bytes(self) -> int:
        """RAM the split's preprocessed frames take (all steps of its episodes)."""
        if not self._episode_steps:
            return 0
        first, steps = next(iter(self._episode_steps.items()))
        one = self._preprocessed(first, steps[:1])
        frame_bytes = sum(t.numel() * t.element_size() for t in one.values())
        return frame_bytes * sum(len(steps) for steps in self._episode_steps.values())

    def _build_cache(self, progress: bool, description: str) -> None:
        self._cache_row = np.full(self._n_frames, -1, dtype=np.int64)
        parts: list[dict[str, torch.Tensor]] = []
        row = 0
        episodes = tqdm(
            self._episode_steps.items(), desc=description, disable=not progress, leave=False
        )
        for episode, steps in episodes:
            parts.append(self._preprocessed(episode, steps))
            self._cache_row[steps] = np.arange(row, row + len(steps))
            row += len(steps)
        self._frames = {k: torch.cat([part[k] for part in parts]) for k in parts[0]}

    def __getitem__(self, idx: int) -> dict[str, torch.Tensor]:
        n_obs = self.config.n_obs_steps
        if self._frames is not None:
            rows = self._cache_row[window_steps(self.sampler.indices[idx], n_obs)]
            item = {k: v[rows] for k, v in self._frames.items()}
            window = self.sampler.sample_sequence(idx, keys=("action",))
        else:
            window = self.sampler.sample_sequence(idx)
            frames = {k: v[:n_obs] if k in OBSERVATION_KEYS else v for k, v in window.items()}
            item = preprocess_frames(frames, self.config)
        item["action"] = torch.from_numpy(window["action"])
        return item


def chunk_steps(length: int, config: PolicyConfig) -> np.ndarray:
    """(length, horizon) episode steps of the chunk each step's window predicts: from
    ``n_obs_steps - 1`` before that step on, the episode's edges repeated as the sampler
    pads them."""
    first = config.n_obs_steps - 1
    steps = np.arange(length)[:, None] + np.arange(-first, config.horizon - first)
    return np.clip(steps, 0, length - 1)


def training_lowdim(store_path: str | Path, config: PolicyConfig) -> dict[str, np.ndarray]:
    """All pose and action steps (and the `state` variant's fruit state) of the training
    episodes, for fitting the normalizers; actions as the network predicts them.

    With ``config.relative_dims``, "action" is (N, horizon, 10): for every step, the action
    at each horizon offset from it (edges repeated as the sampler pads) less that step's
    pose, so the per-step ranges fitted on it cover every training target.
    """
    store = EpisodeStore.open(store_path, mode="r")
    train, _ = train_val_split(store.n_episodes, config.val_ratio, config.seed)
    slices = [store.episode_slice(int(i)) for i in np.flatnonzero(train)]
    steps = np.concatenate([np.arange(s.start, s.stop) for s in slices])
    keys = ("pose", "action", FRUIT_STATE_KEY) if config.uses_state else ("pose", "action")
    lowdim = {k: store.array(k)[: store.n_frames] for k in keys}
    out = {k: v[steps] for k, v in lowdim.items()}
    if config.uses_state:  # as `preprocess_frames` gives it: relative to the tool
        out[FRUIT_STATE_KEY] = tool_relative_state(out[FRUIT_STATE_KEY], out["pose"])
    dims = list(config.relative_dims)
    if dims:
        parts = []
        for s in slices:
            pose, action = lowdim["pose"][s], lowdim["action"][s]
            relative = action[chunk_steps(len(pose), config)]  # (steps, horizon, 10)
            relative[..., dims] -= pose[:, None, dims]
            parts.append(relative)
        out["action"] = np.concatenate(parts)
    return out


def data_fingerprint(store_path: str | Path, config: PolicyConfig) -> dict[str, Any]:
    """What the policy was trained on: store path, episode count, schema of the keys it reads.

    ``schema_hash`` covers only the keys and per-step shapes/dtypes, so a policy can be
    checked against another store or an env's observations with the same layout.
    """
    store = EpisodeStore.open(store_path, mode="r")
    keys = [k for k in needed_keys(config) if k in OBSERVATION_KEYS] + ["action"]
    schema = {k: store.schema[k].to_json() for k in keys}
    digest = hashlib.sha256(json.dumps(schema, sort_keys=True).encode()).hexdigest()[:16]
    return {
        "store_path": str(Path(store_path).resolve()),
        "n_episodes": int(store.n_episodes),
        "keys": schema,
        "schema_hash": digest,
    }
