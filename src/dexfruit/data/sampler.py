"""Training-side reader: fixed-length windows over episodes, as Diffusion Policy samples.

A window of ``horizon`` steps starts anywhere from ``pad_before`` steps before an
episode's first step to ``pad_after`` steps past the last full window; steps outside the
episode repeat its first or last frame, and no window crosses an episode boundary
(Chi et al. 2023, ``SequenceSampler``). With the defaults (horizon 16, 2 observation
steps, 8 executed actions) a window needs at least 9 real steps: the first step of an
episode is a current observation, and the last window ends 7 steps past its end.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numcodecs
import numpy as np
import torch
import zarr
from torch.utils.data import Dataset

from dexfruit.data.store import IMAGE_KEYS, EpisodeStore
from dexfruit.tactile import TACTILE_KEYS, reference_key

DEFAULT_KEYS = ("wrist_rgb", *TACTILE_KEYS, "pose", "action")


def train_val_split(
    n_episodes: int, val_ratio: float, seed: int = 42
) -> tuple[np.ndarray, np.ndarray]:
    """Split episodes (not windows) into disjoint train and validation masks.

    Deterministic in ``seed``; at least one validation episode when ``val_ratio > 0`` and
    there are two or more episodes, and never all of them.
    """
    if not 0.0 <= val_ratio < 1.0:
        raise ValueError(f"val_ratio must be in [0, 1), got {val_ratio}")
    val = np.zeros(n_episodes, dtype=bool)
    if val_ratio > 0 and n_episodes >= 2:
        n_val = min(max(1, round(n_episodes * val_ratio)), n_episodes - 1)
        val[np.random.default_rng(seed).choice(n_episodes, size=n_val, replace=False)] = True
    return ~val, val


def sequence_indices(
    episode_ends: np.ndarray,
    horizon: int,
    pad_before: int = 0,
    pad_after: int = 0,
    episode_mask: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 5) int64 rows ``[buffer_start, buffer_end, sample_start, sample_end, episode]``.

    Window steps ``sample_start:sample_end`` come from buffer steps
    ``buffer_start:buffer_end``; steps before/after repeat the first/last of those.
    Pads are clipped to ``horizon - 1`` so every window holds at least one real step;
    an episode shorter than ``horizon - pad_before - pad_after`` yields no window.
    """
    pad_before = min(max(pad_before, 0), horizon - 1)
    pad_after = min(max(pad_after, 0), horizon - 1)
    ends = np.asarray(episode_ends, dtype=np.int64)
    mask = np.ones(len(ends), dtype=bool) if episode_mask is None else np.asarray(episode_mask)
    if mask.shape != ends.shape:
        raise ValueError(f"episode_mask has shape {mask.shape}, expected {ends.shape}")
    rows = []
    for episode in np.flatnonzero(mask):
        start = int(ends[episode - 1]) if episode else 0
        length = int(ends[episode]) - start
        offsets = np.arange(-pad_before, length - horizon + pad_after + 1)
        buffer_start = np.maximum(offsets, 0)
        buffer_end = np.minimum(offsets + horizon, length)
        sample_start = buffer_start - offsets
        sample_end = horizon - (offsets + horizon - buffer_end)
        rows.append(
            np.stack(
                [
                    buffer_start + start,
                    buffer_end + start,
                    sample_start,
                    sample_end,
                    np.full_like(offsets, episode),
                ],
                axis=1,
            )
        )
    return np.concatenate(rows) if rows else np.zeros((0, 5), dtype=np.int64)


def window_steps(row: np.ndarray, length: int) -> np.ndarray:
    """Buffer step of each of the first ``length`` window positions (edge-padded)."""
    buffer_start, buffer_end, sample_start, sample_end, _ = (int(v) for v in row)
    positions = np.clip(np.arange(length), sample_start, sample_end - 1)
    return positions - sample_start + buffer_start


class _FrameReader:
    """Reads one-frame blosc chunks straight from their files.

    zarr 3 spends about 1.5 ms of async bookkeeping per read call while decoding a 96 px
    frame takes 0.07 ms; data loading was 5x slower through zarr. Used only when the
    array has exactly the layout `EpisodeStore` writes (checked here; tests compare it
    with zarr's own reads), otherwise the sampler reads through zarr.
    """

    def __init__(self, array: zarr.Array, directory: Path) -> None:
        self.directory = directory
        self.step_shape = tuple(array.shape[1:])
        self.dtype = array.dtype
        self.codec = numcodecs.Blosc()

    @staticmethod
    def supports(array: zarr.Array) -> bool:
        meta = array.metadata.to_dict()
        codecs = [c["name"] for c in meta["codecs"]]
        return (
            array.dtype == np.uint8
            and tuple(array.chunks) == (1, *array.shape[1:])
            and codecs == ["bytes", "blosc"]
            and meta["chunk_key_encoding"]
            == {"name": "default", "configuration": {"separator": "/"}}
            and meta["fill_value"] == 0
        )

    def __call__(self, steps: np.ndarray) -> np.ndarray:
        out = np.zeros((len(steps), *self.step_shape), dtype=self.dtype)
        zeros = "/".join("0" * len(self.step_shape))
        for row, step in enumerate(steps):
            try:
                encoded = (self.directory / "c" / str(int(step)) / zeros).read_bytes()
            except FileNotFoundError:
                continue  # zarr stores no chunk for an all-fill (black) frame
            out[row] = np.frombuffer(self.codec.decode(encoded), self.dtype).reshape(
                self.step_shape
            )
        return out


class SequenceSampler:
    """Windows of ``horizon`` steps from an `EpisodeStore`, edge-padded per episode.

    Image keys are read for the first ``key_first_k[key]`` steps only (default: the
    ``n_obs_steps`` observation frames, the only ones the policy looks at); low-dim keys
    for the whole horizon. Samples carry the episode's tactile reference frames as
    ``<key>_ref``. zarr arrays are opened lazily in each process, so a sampler can be
    handed to DataLoader workers.
    """

    def __init__(
        self,
        store: EpisodeStore,
        keys: Sequence[str] = DEFAULT_KEYS,
        horizon: int = 16,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        pad_before: int | None = None,
        pad_after: int | None = None,
        episode_mask: np.ndarray | None = None,
        key_first_k: Mapping[str, int] | None = None,
        cache_lowdim: bool = True,
        direct_reads: bool = True,
    ) -> None:
        missing = [k for k in keys if k not in store.keys]
        if missing:
            raise KeyError(f"keys {missing} are not in the store (it has {list(store.keys)})")
        if not 1 <= n_obs_steps <= horizon or not 1 <= n_action_steps <= horizon:
            raise ValueError(
                f"need 1 <= n_obs_steps ({n_obs_steps}), n_action_steps ({n_action_steps}) "
                f"<= horizon ({horizon})"
            )
        self.keys = tuple(keys)
        self.horizon = horizon
        self.n_obs_steps = n_obs_steps
        self.pad_before = n_obs_steps - 1 if pad_before is None else pad_before
        self.pad_after = n_action_steps - 1 if pad_after is None else pad_after
        self.key_first_k = dict(
            {k: n_obs_steps for k in self.keys if k in IMAGE_KEYS}
            if key_first_k is None
            else key_first_k
        )
        self.indices = sequence_indices(
            store.episode_ends, horizon, self.pad_before, self.pad_after, episode_mask
        )
        self._path: Path = store.path
        self._n_frames = store.n_frames
        self._cache: dict[str, np.ndarray] = {
            k: store.array(k)[: store.n_frames]
            for k in self.keys
            if cache_lowdim and k not in IMAGE_KEYS
        }
        self._references = {
            k: v for k, v in store.all_references().items() if k in self.keys and k in TACTILE_KEYS
        }
        self._direct_reads = direct_reads
        self._arrays: dict[str, zarr.Array | _FrameReader] | None = None
        self._pid = -1

    def __len__(self) -> int:
        return len(self.indices)

    def __getstate__(self) -> dict[str, Any]:
        # zarr handles are per process; a worker reopens them.
        return self.__dict__ | {"_arrays": None, "_pid": -1}

    def _lazy_arrays(self) -> dict[str, zarr.Array | _FrameReader]:
        if self._arrays is None or self._pid != os.getpid():
            root = zarr.open_group(self._path, mode="r")
            self._arrays = {}
            for key in self.keys:
                if key not in self._cache:
                    array = root[f"data/{key}"]
                    direct = self._direct_reads and _FrameReader.supports(array)
                    self._arrays[key] = (
                        _FrameReader(array, self._path / "data" / key) if direct else array
                    )
            self._pid = os.getpid()
        return self._arrays

    def read(self, key: str, steps: np.ndarray) -> np.ndarray:
        """``key`` at the given buffer steps (any order, repeats allowed)."""
        if key in self._cache:
            return self._cache[key][steps]
        array = self._lazy_arrays()[key]
        if isinstance(array, _FrameReader):
            return array(steps)
        lo, hi = int(steps.min()), int(steps.max()) + 1
        return array[lo:hi][steps - lo]

    def references(self, episode: int) -> dict[str, np.ndarray]:
        """The episode's tactile reference frames, as ``<key>_ref``."""
        return {reference_key(key): refs[episode] for key, refs in self._references.items()}

    def sample_sequence(self, idx: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Window ``idx``: key -> (horizon or first-k, ...) plus ``<key>_ref`` frames.

        ``keys`` limits the read to some of the sampler's keys (default: all).
        """
        row = self.indices[idx]
        sample = {
            key: self.read(key, window_steps(row, self.key_first_k.get(key, self.horizon)))
            for key in (self.keys if keys is None else keys)
        }
        sample |= self.references(int(row[4]))
        sample["episode"] = np.asarray(row[4], dtype=np.int64)
        return sample


class EpisodeDataset(Dataset):
    """torch Dataset of `SequenceSampler` windows for one split of a store.

    Items are dicts of tensors: image keys uint8 (n_obs_steps, H, W, 3) as stored (the
    policy normalises and applies the vision switch), low-dim keys float32 (horizon, D),
    ``<tactile key>_ref`` uint8 (H, W, 3) and ``episode`` (int64). Works with
    ``DataLoader(num_workers > 0)``: each worker opens the store itself.
    """

    def __init__(
        self,
        store_path: str | Path,
        keys: Sequence[str] = DEFAULT_KEYS,
        horizon: int = 16,
        n_obs_steps: int = 2,
        n_action_steps: int = 8,
        split: Literal["train", "val"] = "train",
        val_ratio: float = 0.1,
        seed: int = 42,
        cache_lowdim: bool = True,
    ) -> None:
        if split not in ("train", "val"):
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        store = EpisodeStore.open(store_path, mode="r")
        train, val = train_val_split(store.n_episodes, val_ratio, seed)
        self.split = split
        self.episode_mask = train if split == "train" else val
        self.sampler = SequenceSampler(
            store,
            keys,
            horizon=horizon,
            n_obs_steps=n_obs_steps,
            n_action_steps=n_action_steps,
            episode_mask=self.episode_mask,
            cache_lowdim=cache_lowdim,
        )

    def __len__(self) -> int:
        return len(self.sampler)

    def __getitem__(self, idx: int) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(v) for k, v in self.sampler.sample_sequence(idx).items()}
