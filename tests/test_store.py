"""Episode store: layout, validation, merging, and crash safety under real SIGKILLs."""

from __future__ import annotations

import json
import logging
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from dexfruit import __version__
from dexfruit.data.store import (
    FORMAT,
    EpisodeStore,
    KeySpec,
    StoreConfig,
    StoreError,
    merge_stores,
    store_info,
    validate_store,
)
from dexfruit.tactile import tactile_energy

SIZE = 16
EXTRA = {"bruise_fraction": KeySpec("float32", ()), "is_success": KeySpec("bool", ())}
REPO = Path(__file__).resolve().parents[1]


def make_config(size: int = SIZE) -> StoreConfig:
    return StoreConfig(
        image_size=size,
        tactile_size=size,
        control_hz=10.0,
        fruit="strawberry",
        sizes=("small",),
        extra_keys=EXTRA,
    )


def make_episode(
    seed: int, size: int = SIZE, length: int | None = None
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    """The episode a writer with this seed appends (deterministic, so a reader can check)."""
    rng = np.random.default_rng(seed)
    steps = length if length is not None else 3 + seed % 5
    images = {
        k: rng.integers(0, 256, (steps, size, size, 3), dtype=np.uint8)
        for k in ("wrist_rgb", "tactile_left", "tactile_right")
    }
    episode = images | {
        "pose": rng.normal(size=(steps, 10)).astype(np.float32),
        "action": rng.normal(size=(steps, 10)).astype(np.float32),
        "bruise_fraction": rng.random(steps).astype(np.float32),
        "is_success": np.arange(steps) == steps - 1,
    }
    refs = {k: rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for k in images if "tac" in k}
    return episode, refs, {"seed": seed, "success": bool(seed % 2), "fruit": "strawberry"}


def assert_episode_intact(store: EpisodeStore, i: int, seed: int, **kwargs: int) -> None:
    episode, refs, info = make_episode(seed, **kwargs)
    got = store.get_episode(i)
    for key, value in episode.items():
        np.testing.assert_array_equal(got[key], value, err_msg=f"episode {i} key {key}")
    for key, ref in refs.items():
        np.testing.assert_array_equal(store.references(i)[key], ref)
    assert store.episode_info(i) == info
    assert store.episode_seed[i] == seed and store.episode_success[i] == info["success"]


@pytest.fixture
def store(tmp_path: Path) -> EpisodeStore:
    with EpisodeStore.create(tmp_path / "s.zarr", make_config()) as s:
        for seed in range(3):
            s.append_episode(*make_episode(seed))
        yield s


def test_round_trip_layout_and_attributes(store: EpisodeStore) -> None:
    lengths = [3, 4, 5]
    assert store.n_episodes == 3 and store.n_frames == sum(lengths)
    np.testing.assert_array_equal(store.episode_ends, np.cumsum(lengths))
    assert store.episode_slice(1) == slice(3, 7)
    for i in range(3):
        assert_episode_intact(store, i, i)
    attrs = store.attrs
    assert attrs["format"] == FORMAT and attrs["format_version"] == 1
    assert attrs["code_version"] == __version__ and attrs["source"] == "sim"
    assert attrs["image_sizes"] == {
        k: [SIZE, SIZE] for k in ("wrist_rgb", "tactile_left", "tactile_right")
    }
    assert attrs["keys"]["pose"] == {"dtype": "float32", "shape": [10]}
    assert attrs["keys"]["bruise_fraction"] == {"dtype": "float32", "shape": []}
    assert StoreConfig.from_attrs(attrs) == make_config()
    # contact energy is computed by the store with the shared tactile code
    episode, refs, _ = make_episode(1)
    expected = [tactile_energy(f, refs["tactile_left"]) for f in episode["tactile_left"]]
    np.testing.assert_allclose(store.get_episode(1)["contact_energy"][:, 0], expected, rtol=1e-6)
    wrist = store.array("wrist_rgb")
    assert wrist.chunks == (1, SIZE, SIZE, 3)
    assert "blosc" in json.dumps(wrist.metadata.to_dict()["codecs"])


def test_plain_zarr_reading_recipe(store: EpisodeStore) -> None:
    """The five-line recipe in docs/episode-store.md."""
    root = zarr.open_group(store.path, mode="r")
    ends = root["meta/episode_ends"][:]
    start = ends[0]
    pose = root["data/pose"][start : ends[1]]
    info = json.loads(str(root["meta/episode_info"][1]))
    np.testing.assert_array_equal(pose, make_episode(1)[0]["pose"])
    assert info["seed"] == 1 and root.attrs["format"] == FORMAT


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (
            lambda e: e.update(pose=e["pose"][:, :7]),
            r"'pose' has shape \(T, 7\), store expects \(T, 10\)",
        ),
        (
            lambda e: e.update(wrist_rgb=e["wrist_rgb"].astype(np.float32)),
            "dtype float32, store expects uint8",
        ),
        (lambda e: e.update(action=e["action"][:-1]), "'action' has 2 steps, 'wrist_rgb' has 3"),
        (lambda e: e.pop("bruise_fraction"), r"missing \['bruise_fraction'\]"),
        (lambda e: e.update(extra=e["pose"]), r"unknown \['extra'\]"),
        (lambda e: e.update(contact_energy=np.zeros((3, 2))), "computed by the store"),
        (lambda e: e.update(pose=np.full((3, 10), np.nan)), "NaN"),
        (lambda e: e.update({k: v[:0] for k, v in e.items()}), "empty episode"),
    ],
)
def test_append_validates_episode(store: EpisodeStore, change, message: str) -> None:
    episode, refs, info = make_episode(0)
    change(episode)
    with pytest.raises(ValueError, match=message):
        store.append_episode(episode, refs, info)
    assert store.n_episodes == 3
    store.append_episode(*make_episode(3))  # a refused episode leaves nothing behind
    assert_episode_intact(store, 3, 3)


def test_append_validates_references_and_info(store: EpisodeStore) -> None:
    episode, refs, info = make_episode(0)
    with pytest.raises(ValueError, match="reference 'tactile_left' is uint8"):
        store.append_episode(episode, refs | {"tactile_left": refs["tactile_left"][:8]}, info)
    with pytest.raises(ValueError, match="references must have exactly"):
        store.append_episode(episode, {"tactile_left": refs["tactile_left"]}, info)
    with pytest.raises(ValueError, match="bool 'success'"):
        store.append_episode(episode, refs, {"seed": 0})
    with pytest.raises(ValueError, match="JSON-able"):
        store.append_episode(episode, refs, info | {"bad": object()})
    float_pose = episode | {"pose": episode["pose"].astype(np.float64)}  # floats are cast
    store.append_episode(float_pose, refs, info | {"scale": np.float64(2.0)})
    assert store.get_episode(3)["pose"].dtype == np.float32


def test_modes_and_single_writer(store: EpisodeStore) -> None:
    reader = EpisodeStore.open(store.path, mode="r")
    with pytest.raises(PermissionError):
        reader.append_episode(*make_episode(5))
    with pytest.raises(StoreError, match="already open for appending"):
        EpisodeStore.open(store.path, mode="a")
    with pytest.raises(FileExistsError):
        EpisodeStore.create(store.path, make_config())
    store.close()
    with EpisodeStore.open(store.path, mode="a") as again:
        assert again.n_episodes == 3
    with EpisodeStore.create(store.path, make_config(), overwrite=True) as fresh:
        assert fresh.n_episodes == 0


def test_recovery_truncates_half_written_episode(
    store: EpisodeStore, caplog: pytest.LogCaptureFixture
) -> None:
    root = zarr.open_group(store.path, mode="r+")
    for key in store.keys:  # a writer that died after writing 2 frames of episode 3
        array = root[f"data/{key}"]
        array.resize((store.n_frames + 2, *array.shape[1:]))
    ends = root["meta/episode_ends"]
    ends.resize((4,))  # ... and grew episode_ends but died before writing the end
    store.close()
    reader = EpisodeStore.open(store.path, mode="r")
    assert reader.n_episodes == 3 and store_info(store.path)["uncommitted_frames"] == 2
    validate_store(store.path)
    with caplog.at_level(logging.WARNING), EpisodeStore.open(store.path, mode="a") as writer:
        assert "dropped 2 frames" in caplog.text
        assert root["data/pose"].shape[0] == writer.n_frames
        writer.append_episode(*make_episode(7))
        assert_episode_intact(writer, 3, 7)
    assert zarr.open_group(store.path, mode="r")["meta/episode_ends"].shape == (4,)


def _corrupt(path: Path, how: str) -> None:
    root = zarr.open_group(path, mode="r+")
    if how == "format":
        root.attrs["format"] = "something-else"
    elif how == "version":
        root.attrs["format_version"] = 99
    elif how == "ends_missing":
        del root["meta/episode_ends"]
    elif how == "ends_order":
        root["meta/episode_ends"][:] = [3, 2, 12]
    elif how == "short":
        root["data/action"].resize((5, 10))


@pytest.mark.parametrize(
    ("how", "message"),
    [
        ("format", "format tag is 'something-else'"),
        ("version", "format_version 99 is not supported"),
        ("ends_missing", "missing meta/episode_ends"),
        ("ends_order", "not strictly increasing"),
        ("short", "data/action has 5 steps, shorter than the last episode end 12"),
    ],
)
def test_validate_store_names_the_problem(store: EpisodeStore, how: str, message: str) -> None:
    store.close()
    _corrupt(store.path, how)
    with pytest.raises(StoreError, match=message):
        validate_store(store.path)
    with pytest.raises(StoreError, match=message):
        EpisodeStore.open(store.path)


def test_only_reading_finds_a_truncated_chunk(store: EpisodeStore) -> None:
    """A deleted chunk reads back as zeros and a truncated one fails only when decoded:
    the layout check finds the first, reading the second (the commands that report them:
    tests/test_bad_input.py)."""
    store.close()
    chunks = sorted(p for p in (store.path / "data" / "wrist_rgb").rglob("*") if p.is_file())
    chunks = [p for p in chunks if p.name != "zarr.json"]
    truncated = chunks[7]
    truncated.write_bytes(truncated.read_bytes()[:10])
    validate_store(store.path)  # the file is there: only reading finds it
    with pytest.raises(StoreError, match=r"data/wrist_rgb frames 0-11 cannot be read"):
        validate_store(store.path, read=True)
    chunks[3].unlink()
    with pytest.raises(StoreError, match="data/wrist_rgb is missing 1 of the 12 chunks"):
        validate_store(store.path)


def test_an_empty_store_is_valid_unless_episodes_are_required(tmp_path: Path) -> None:
    (tmp_path / "e.zarr").mkdir()
    EpisodeStore.create(tmp_path / "e.zarr", make_config(), overwrite=True).close()
    validate_store(tmp_path / "e.zarr")
    with pytest.raises(StoreError, match="no episodes"):
        validate_store(tmp_path / "e.zarr", require_episodes=True)


def test_store_info(store: EpisodeStore) -> None:
    info = store_info(store.path)
    assert info["episodes"] == 3 and info["frames"] == 12
    assert info["keys"]["wrist_rgb"] == {"dtype": "uint8", "shape": [SIZE, SIZE, 3]}
    assert info["bytes_on_disk"] > 0 and info["success_rate"] == pytest.approx(1 / 3)
    assert info["episode_length"] == {"min": 3, "mean": 4.0, "max": 5}
    assert info["attrs"]["fruit"] == "strawberry"


def test_merge_stores(tmp_path: Path, store: EpisodeStore) -> None:
    with EpisodeStore.create(tmp_path / "b.zarr", make_config()) as other:
        other.append_episode(*make_episode(10))
    assert merge_stores([store.path, other.path], tmp_path / "m.zarr") == 4
    merged = EpisodeStore.open(tmp_path / "m.zarr")
    for i, seed in enumerate([0, 1, 2, 10]):
        episode, _, info = make_episode(seed)
        for key, value in episode.items():
            np.testing.assert_array_equal(merged.get_episode(i)[key], value)
        assert merged.episode_info(i)["seed"] == seed
    np.testing.assert_array_equal(
        merged.get_episode(3)["contact_energy"], other.get_episode(0)["contact_energy"]
    )
    assert merged.attrs["merged_from"] == [str(store.path), str(other.path)]

    EpisodeStore.create(tmp_path / "big.zarr", make_config(size=8)).close()
    with pytest.raises(StoreError, match="key 'wrist_rgb' image size differs"):
        merge_stores([store.path, tmp_path / "big.zarr"], tmp_path / "x.zarr")
    EpisodeStore.create(
        tmp_path / "plain.zarr", StoreConfig(image_size=SIZE, tactile_size=SIZE)
    ).close()
    with pytest.raises(StoreError, match="keys differ"):
        merge_stores([store.path, tmp_path / "plain.zarr"], tmp_path / "x.zarr")
    zarr.open_group(other.path, mode="r+").attrs["format_version"] = 2
    with pytest.raises(StoreError, match="format_version 2"):
        merge_stores([store.path, other.path], tmp_path / "x.zarr")


def test_merge_overwrite_replaces_the_output_and_leaves_nothing_beside_it(
    tmp_path: Path, store: EpisodeStore
) -> None:
    """(The merges it refuses: tests/test_bad_input.py.)"""
    with EpisodeStore.create(tmp_path / "b.zarr", make_config()) as other:
        other.append_episode(*make_episode(10))
    merge_stores([tmp_path / "b.zarr"], tmp_path / "m.zarr")
    assert EpisodeStore.open(tmp_path / "m.zarr").n_episodes == 1
    assert merge_stores([store.path], tmp_path / "m.zarr", overwrite=True) == 3
    assert EpisodeStore.open(tmp_path / "m.zarr").n_episodes == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.zarr", "m.zarr", store.path.name]


# -- crash safety: real SIGKILLs --------------------------------------------------------

WRITER = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from test_store import make_config, make_episode
from dexfruit.data.store import EpisodeStore, _SyncedLocalStore

path, kill_after, size, length = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
writes = []
original = _SyncedLocalStore.set


async def counting_set(self, key, value):
    await original(self, key, value)
    writes.append(key)
    if len(writes) == kill_after:
        os.kill(os.getpid(), signal.SIGKILL)


_SyncedLocalStore.set = counting_set
store = (EpisodeStore.open(path, mode="a") if os.path.exists(path)
         else EpisodeStore.create(path, make_config(size)))
while True:
    seed = store.n_episodes
    print("begin", seed, flush=True)
    store.append_episode(*make_episode(seed, size=size, length=length))
    print("committed", seed, len(writes), *writes[-2:], flush=True)
"""


def _start_writer(path: Path, kill_after: int = 0, size: int = SIZE, length: int = 4):
    script = WRITER.format(tests=str(REPO / "tests"))
    env = os.environ | {"PYTHONPATH": str(REPO / "src")}
    args = [sys.executable, "-c", script, str(path), str(kill_after), str(size), str(length)]
    return subprocess.Popen(args, stdout=subprocess.PIPE, text=True, env=env)


def _check_all_intact(path: Path, at_least: int, **kwargs: int) -> int:
    validate_store(path)
    store = EpisodeStore.open(path, mode="r")
    assert store.n_episodes >= at_least
    for i in range(store.n_episodes):
        assert_episode_intact(store, i, i, **kwargs)
    return store.n_episodes


@pytest.fixture(scope="module")
def write_counts(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, int]:
    """Cumulative file writes after the first and second episode of an undisturbed writer."""
    proc = _start_writer(tmp_path_factory.mktemp("count") / "s.zarr")
    lines = [proc.stdout.readline().split() for _ in range(4)]
    proc.kill()
    proc.wait()
    proc.stdout.close()
    assert lines[3][:2] == ["committed", "1"]
    # The commit (episode_ends' metadata, then its chunk) is the last thing written.
    assert lines[3][3:] == ["meta/episode_ends/zarr.json", "meta/episode_ends/c/0"]
    return int(lines[1][2]), int(lines[3][2])


@pytest.mark.parametrize("phase", ["first_chunk", "mid_images", "before_commit", "torn", "done"])
def test_sigkill_at_each_write_phase(
    tmp_path: Path, write_counts: tuple[int, int], phase: str
) -> None:
    """SIGKILL the writer right after its k-th file write within the second episode."""
    first, second = write_counts
    kill_after = {
        "first_chunk": first + 1,
        "mid_images": first + 9,
        "before_commit": second - 2,  # all data and meta rows written, no commit
        "torn": second - 1,  # episode_ends grown, its new end not yet written
        "done": second,  # commit on disk, killed before returning
    }[phase]
    path = tmp_path / "s.zarr"
    proc = _start_writer(path, kill_after=kill_after)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL, out
    assert f"committed 0 {first}" in out and "committed 1" not in out
    n = _check_all_intact(path, at_least=1, length=4)
    assert n == (2 if phase == "done" else 1)
    with EpisodeStore.open(path, mode="a") as store:  # recovery, then appending works
        assert store.n_frames == store.array("wrist_rgb").shape[0]
        store.append_episode(*make_episode(n, length=4))
    assert _check_all_intact(path, at_least=n + 1, length=4) == n + 1
    assert not list(path.rglob("*.partial"))


def test_sigkill_at_random_moments(tmp_path: Path) -> None:
    """Kill a collecting writer at random times, resume, and check every commit survived."""
    path, size, length = tmp_path / "s.zarr", 48, 12
    rng = random.Random(0)
    committed, interrupted = 0, 0
    for delay in (0.0, 0.3, 0.08, 0.15):  # 0.0 kills right after a commit is reported
        proc = _start_writer(path, size=size, length=length)
        target = committed + rng.randint(1, 2)
        while True:
            line = proc.stdout.readline()
            assert line, "writer died on its own"
            if line.startswith("committed"):
                committed = int(line.split()[1]) + 1
                if committed >= target:
                    break
        time.sleep(delay)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        interrupted += store_info(path)["uncommitted_frames"] > 0
        committed = _check_all_intact(path, at_least=committed, size=size, length=length)
    with EpisodeStore.open(path, mode="a") as store:
        store.append_episode(*make_episode(committed, size=size, length=length))
    _check_all_intact(path, at_least=committed + 1, size=size, length=length)
    assert interrupted >= 1  # at least one kill landed while frames were being written
