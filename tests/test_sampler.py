"""Sequence sampler: windows, edge padding, episode boundaries, splits, DataLoader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.utils.data import DataLoader

from dexfruit.data.sampler import (
    EpisodeDataset,
    SequenceSampler,
    sequence_indices,
    train_val_split,
    window_steps,
)
from dexfruit.data.store import EpisodeStore, StoreConfig

SIZE = 8
LENGTHS = (5, 3, 9, 6)


def encoded_episode(episode: int, start: int, length: int) -> tuple[dict, dict, dict]:
    """Every array encodes (global step, episode) so a window can be checked by hand."""
    steps = np.arange(start, start + length)
    image = np.broadcast_to(steps[:, None, None, None], (length, SIZE, SIZE, 3)).astype(np.uint8)
    pose = np.zeros((length, 10), np.float32)
    pose[:, 0], pose[:, 1] = steps, episode
    ref = np.full((SIZE, SIZE, 3), 200 + episode, np.uint8)
    data = {"wrist_rgb": image, "tactile_left": image, "tactile_right": image}
    data |= {"pose": pose, "action": pose + 0.5}
    return data, {"tactile_left": ref, "tactile_right": ref}, {"success": True, "seed": episode}


@pytest.fixture(scope="module")
def store_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sampler") / "s.zarr"
    with EpisodeStore.create(path, StoreConfig(image_size=SIZE, tactile_size=SIZE)) as store:
        start = 0
        for episode, length in enumerate(LENGTHS):
            store.append_episode(*encoded_episode(episode, start, length))
            start += length
    return path


def test_windows_and_padding_at_both_edges(store_path: Path) -> None:
    store = EpisodeStore.open(store_path)
    sampler = SequenceSampler(store, horizon=4, n_obs_steps=2, n_action_steps=2)
    # pad_before = 1, pad_after = 1: an episode of length L gives L - 4 + 3 windows
    assert len(sampler) == sum(max(0, n - 1) for n in LENGTHS)
    first = sampler.sample_sequence(0)  # episode 0 (steps 0..4), starts one step early
    np.testing.assert_array_equal(first["pose"][:, 0], [0, 0, 1, 2])
    np.testing.assert_array_equal(first["action"][:, 0], [0.5, 0.5, 1.5, 2.5])
    np.testing.assert_array_equal(first["wrist_rgb"][:, 0, 0, 0], [0, 0])  # obs frames only
    assert first["wrist_rgb"].shape == (2, SIZE, SIZE, 3)
    last = sampler.sample_sequence(3)  # last window of episode 0 runs one step past its end
    np.testing.assert_array_equal(last["pose"][:, 0], [2, 3, 4, 4])
    np.testing.assert_array_equal(last["tactile_left"][:, 0, 0, 0], [2, 3])
    short = sampler.sample_sequence(4)  # episode 1 (steps 5..7) is shorter than the horizon
    np.testing.assert_array_equal(short["pose"][:, 0], [5, 5, 6, 7])
    assert short["episode"] == 1 and short["tactile_right_ref"][0, 0, 0] == 201


def test_no_window_mixes_episodes(store_path: Path) -> None:
    store = EpisodeStore.open(store_path)
    sampler = SequenceSampler(store, horizon=16, n_obs_steps=2, n_action_steps=8)
    observed = set()
    for i in range(len(sampler)):
        sample = sampler.sample_sequence(i)
        assert np.all(sample["pose"][:, 1] == sample["episode"])
        assert sample["tactile_left_ref"][0, 0, 0] == 200 + sample["episode"]
        observed.add(int(sample["pose"][1, 0]))  # the current observation step
        steps = sample["pose"][:, 0]
        assert np.all(np.diff(steps) >= 0) and np.all(np.diff(steps) <= 1)
    # DP's padding: a window needs horizon - pad_after = 9 real steps, so the current
    # observation runs over steps 0 .. L - 8 of each episode (none when L < 9)
    expected = {s for e in range(len(LENGTHS)) for s in range(_bounds(e)[0], _bounds(e)[1] - 7)}
    assert observed == expected


def _bounds(episode: int) -> tuple[int, int]:
    ends = np.cumsum(LENGTHS)
    return (int(ends[episode - 1]) if episode else 0), int(ends[episode])


def test_cached_and_direct_reads_agree_with_zarr(store_path: Path) -> None:
    store = EpisodeStore.open(store_path)
    mask = np.array([False, True, True, False])
    kwargs = {"horizon": 4, "n_action_steps": 3, "episode_mask": mask}
    cached = SequenceSampler(store, **kwargs)
    lazy = SequenceSampler(store, **kwargs, cache_lowdim=False, direct_reads=False)
    assert len(cached) == len(lazy) > 0
    for i in range(len(cached)):
        a, b = cached.sample_sequence(i), lazy.sample_sequence(i)
        assert a.keys() == b.keys() and int(a["episode"]) in (1, 2)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])


@settings(max_examples=200, deadline=None)
@given(
    lengths=st.lists(st.integers(1, 25), min_size=1, max_size=6),
    horizon=st.integers(1, 16),
    pad_before=st.integers(0, 20),
    pad_after=st.integers(0, 20),
    data=st.data(),
)
def test_sequence_indices_property(
    lengths: list[int], horizon: int, pad_before: int, pad_after: int, data: st.DataObject
) -> None:
    ends = np.cumsum(lengths)
    mask = np.array(data.draw(st.lists(st.booleans(), min_size=len(ends), max_size=len(ends))))
    rows = sequence_indices(ends, horizon, pad_before, pad_after, mask)
    before, after = min(pad_before, horizon - 1), min(pad_after, horizon - 1)
    expected = [max(0, n - horizon + before + after + 1) for n in lengths]
    assert len(rows) == sum(c for c, m in zip(expected, mask, strict=True) if m)
    seen: dict[int, list[int]] = {}
    for row in rows:
        episode = int(row[4])
        assert mask[episode]
        start, end = (int(ends[episode - 1]) if episode else 0), int(ends[episode])
        steps = window_steps(row, horizon)
        assert start <= steps.min() and steps.max() < end  # never leaves the episode
        # the window is t0 + arange(horizon) clipped to the episode, for one t0
        t0 = int(row[0]) - int(row[2])
        np.testing.assert_array_equal(steps, np.clip(t0 + np.arange(horizon), start, end - 1))
        assert start - before <= t0 <= end - horizon + after
        seen.setdefault(episode, []).append(t0)
    for episode, starts in seen.items():  # each start offset exactly once, in order
        assert starts == sorted(set(starts)) and len(starts) == expected[episode]


@pytest.mark.parametrize("n_episodes", [0, 1, 2, 7, 50])
@pytest.mark.parametrize("ratio", [0.0, 0.1, 0.5])
def test_train_val_split(n_episodes: int, ratio: float) -> None:
    train, val = train_val_split(n_episodes, ratio, seed=3)
    assert train.shape == val.shape == (n_episodes,)
    assert not np.any(train & val) and np.all(train | val)
    assert val.sum() == (0 if ratio == 0 or n_episodes < 2 else max(1, round(n_episodes * ratio)))
    if n_episodes:
        assert train.any()
    again = train_val_split(n_episodes, ratio, seed=3)
    np.testing.assert_array_equal(again[1], val)


def test_split_depends_on_seed() -> None:
    splits = {tuple(np.flatnonzero(train_val_split(50, 0.2, seed)[1])) for seed in range(5)}
    assert len(splits) > 1
    with pytest.raises(ValueError, match="val_ratio"):
        train_val_split(10, 1.0)


@pytest.mark.parametrize("workers", [0, 2])
def test_dataset_with_dataloader(store_path: Path, workers: int) -> None:
    kwargs = {"horizon": 4, "n_action_steps": 2, "val_ratio": 0.25, "seed": 0}
    train = EpisodeDataset(store_path, split="train", **kwargs)
    val = EpisodeDataset(store_path, split="val", **kwargs)
    assert not np.any(train.episode_mask & val.episode_mask) and val.episode_mask.sum() == 1
    everything = SequenceSampler(EpisodeStore.open(store_path), horizon=4, n_action_steps=2)
    assert len(train) + len(val) == len(everything)
    loader = DataLoader(train, batch_size=4, num_workers=workers, shuffle=False)
    batches = list(loader)
    assert sum(len(b["episode"]) for b in batches) == len(train)
    batch = batches[0]
    assert batch["wrist_rgb"].dtype == torch.uint8 and batch["wrist_rgb"].shape[1:] == (
        2,
        SIZE,
        SIZE,
        3,
    )
    assert batch["pose"].shape[1:] == (4, 10) and batch["pose"].dtype == torch.float32
    assert set(batch) >= {"tactile_left_ref", "tactile_right_ref", "action"}
    episodes = set(torch.cat([b["episode"] for b in batches]).tolist())
    assert episodes == set(np.flatnonzero(train.episode_mask).tolist())


def test_sampler_rejects_unknown_keys(store_path: Path) -> None:
    with pytest.raises(KeyError, match="not in the store"):
        SequenceSampler(EpisodeStore.open(store_path), keys=("pose", "depth"))
