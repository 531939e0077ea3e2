"""Exchange with the field's tools: LeRobotDataset v3.0 export and import (the layout
LeRobot reads, a round trip that keeps every episode, action and pose exactly and the images
within the codec's loss) and rerun recordings of an episode, read back with rerun's API."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from dexfruit.cli import main
from dexfruit.data import EpisodeStore
from dexfruit.data.lerobot import (
    CODEBASE_VERSION,
    DATA_PATH,
    EPISODES_PATH,
    VIDEO_KEYS,
    VIDEO_PATH,
    LeRobotFormatError,
    import_lerobot,
    parse_key_map,
)
from dexfruit.sim.collect import collect
from dexfruit.sim.config import CollectConfig
from dexfruit.tactile import TACTILE_KEYS, TAU, reference_key


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    """Three real expert episodes (32 px), two sizes, with DART noise on the wrist."""
    path = tmp_path_factory.mktemp("store") / "demos.zarr"
    config = CollectConfig(
        fruit="strawberry",
        sizes=("small", "large"),
        episodes=3,
        seed=40,
        image_size=32,
        tactile_size=32,
        action_noise=0.002,
    )
    collect(config, path, progress=False)
    return path


@pytest.fixture(scope="module")
def exported(store, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("lerobot") / "dataset"
    assert main(["data", "export-lerobot", str(store), str(out), "--no-progress"]) == 0
    return out


def _frames(path: Path) -> int:
    with av.open(str(path)) as container:
        return sum(1 for _ in container.decode(video=0))


def test_the_export_has_lerobots_v3_layout(store, exported) -> None:
    info = json.loads((exported / "meta" / "info.json").read_text())
    with EpisodeStore.open(store) as s:
        n_episodes, n_frames, ends = s.n_episodes, s.n_frames, s.episode_ends
    assert info["codebase_version"] == CODEBASE_VERSION == "v3.0"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (
        n_episodes,
        n_frames,
        1,
    )
    assert info["fps"] == 10 and info["splits"] == {"train": f"0:{n_episodes}"}
    features = info["features"]
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert features[name]["shape"] == [1]
    assert features["action"]["shape"] == features["observation.state"]["shape"] == [10]
    assert features["observation.state"]["names"][-1] == "gripper"
    for key in VIDEO_KEYS.values():
        assert features[key]["dtype"] == "video" and features[key]["shape"] == [32, 32, 3]

    data = pq.read_table(exported / DATA_PATH.format(chunk_index=0, file_index=0))
    assert data.num_rows == n_frames
    action = data.schema.field("action").type
    assert pa.types.is_fixed_size_list(action) and action.list_size == 10
    assert action.value_type == pa.float32() and data.schema.field("index").type == pa.int64()
    np.testing.assert_array_equal(data["index"].to_numpy(), np.arange(n_frames))
    starts = np.concatenate([[0], ends[:-1]])
    frame_index = data["frame_index"].to_numpy()
    np.testing.assert_array_equal(frame_index[starts], 0)
    np.testing.assert_allclose(data["timestamp"].to_numpy(), frame_index / 10, atol=1e-6)

    episodes = pq.read_table(exported / EPISODES_PATH.format(chunk_index=0, file_index=0))
    rows = episodes.to_pylist()
    assert [r["episode_index"] for r in rows] == list(range(n_episodes))
    assert [r["dataset_to_index"] for r in rows] == list(ends)
    assert all(
        r["tasks"] == ["pick up the strawberry gently and place it on the goal"] for r in rows
    )
    for key in VIDEO_KEYS.values():
        path = exported / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
        assert _frames(path) == n_frames, key
        assert rows[-1][f"videos/{key}/to_timestamp"] == pytest.approx(n_frames / 10)
        for before, after in zip(rows, rows[1:], strict=False):
            assert after[f"videos/{key}/from_timestamp"] == before[f"videos/{key}/to_timestamp"]

    tasks = pq.read_table(exported / "meta" / "tasks.parquet")
    pandas = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas["index_columns"] == ["task"] and tasks["task_index"].to_pylist() == [0]

    stats = json.loads((exported / "meta" / "stats.json").read_text())
    wrist = stats["observation.images.wrist"]
    assert np.array(wrist["mean"]).shape == (3, 1, 1) and wrist["count"] == [n_frames]
    state = stats["observation.state"]
    assert all(
        lo <= m <= hi for lo, m, hi in zip(state["min"], state["mean"], state["max"], strict=True)
    )


def test_a_round_trip_keeps_episodes_exactly_and_images_within_the_codecs_loss(
    store, exported, tmp_path
) -> None:
    back = tmp_path / "back.zarr"
    assert main(["data", "import-lerobot", str(exported), str(back), "--no-progress"]) == 0
    with EpisodeStore.open(store) as a, EpisodeStore.open(back) as b:
        assert b.n_episodes == a.n_episodes and b.keys == a.keys
        np.testing.assert_array_equal(b.episode_seed, a.episode_seed)
        for i in range(a.n_episodes):
            x, y = a.get_episode(i), b.get_episode(i)
            for key in ("pose", "action", "contact_force", "bruise_fraction", "is_success"):
                np.testing.assert_array_equal(y[key], x[key], err_msg=key)
            for key in ("wrist_rgb", *TACTILE_KEYS):
                error = np.abs(y[key].astype(int) - x[key].astype(int))
                assert error.mean() < 2.0, (key, error.mean())
            for key in TACTILE_KEYS:
                ref_error = np.abs(b.references(i)[key].astype(int) - a.references(i)[key])
                assert ref_error.mean() < 2.0
            # the store recomputes contact energy from the decoded frames: touch still reads
            touching = x["contact_energy"] >= TAU, y["contact_energy"] >= TAU
            assert np.mean(touching[0] == touching[1]) >= 0.95
            info = b.episode_info(i)
            assert info.pop("lerobot_episode_index") == i and info == a.episode_info(i)


def test_an_import_names_what_is_missing(exported, tmp_path) -> None:
    with pytest.raises(LeRobotFormatError, match="info.json is missing"):
        import_lerobot(tmp_path, tmp_path / "a.zarr", progress=False)
    mapping = parse_key_map(["wrist_rgb=observation.images.front"])
    with pytest.raises(LeRobotFormatError, match="observation.images.front"):
        import_lerobot(exported, tmp_path / "b.zarr", mapping, progress=False)
    with pytest.raises(LeRobotFormatError, match="OURS=THEIRS"):
        parse_key_map(["wrist_rgb"])
    with pytest.raises(LeRobotFormatError, match="not a store key"):
        parse_key_map(["camera=observation.images.wrist"])
    old = tmp_path / "old"
    shutil.copytree(exported / "meta", old / "meta")
    info = json.loads((old / "meta" / "info.json").read_text()) | {"codebase_version": "v2.1"}
    (old / "meta" / "info.json").write_text(json.dumps(info))
    with pytest.raises(LeRobotFormatError, match="v2.1"):
        import_lerobot(old, tmp_path / "c.zarr", progress=False)
    assert not (tmp_path / "b.zarr").exists() and not (tmp_path / "c.zarr").exists()


def test_a_missing_reference_becomes_the_first_frame(exported, tmp_path) -> None:
    mapping = parse_key_map(None)
    for key in TACTILE_KEYS:
        mapping[reference_key(key)] = "observation.images.none"
    back = tmp_path / "first.zarr"
    import_lerobot(exported, back, mapping, progress=False)
    with EpisodeStore.open(back) as b:
        frames = b.get_episode(0, [TACTILE_KEYS[0]])[TACTILE_KEYS[0]]
        np.testing.assert_array_equal(b.references(0)[TACTILE_KEYS[0]], frames[0])


def test_an_existing_export_is_kept_unless_overwritten(store, exported) -> None:
    before = sorted(p.name for p in exported.iterdir())
    with pytest.raises(FileExistsError, match="--overwrite"):
        from dexfruit.data.lerobot import export_lerobot

        export_lerobot(store, exported, progress=False)
    assert sorted(p.name for p in exported.iterdir()) == before


def test_an_independent_lerobot_reader_streams_every_episode(exported) -> None:
    """rerun's LeRobot v3 reader (its own implementation, in Rust) takes the export as it is:
    every episode, its low-dimensional features and its five video streams, cut to the
    episode without re-encoding (no B-frames; each episode starts on a key frame)."""
    from rerun.experimental import LeRobotReader

    reader = LeRobotReader(exported)
    info = json.loads((exported / "meta" / "info.json").read_text())
    assert reader.version == "v3" and reader.episodes() == list(range(info["total_episodes"]))
    lengths = pq.read_table(exported / EPISODES_PATH.format(chunk_index=0, file_index=0))
    for episode, length in enumerate(lengths["length"].to_pylist()):
        rows: dict[str, int] = {}
        for chunk in reader.stream(episode):
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        for name in ("action", "observation.state", *VIDEO_KEYS.values()):
            assert rows.get("/" + name, 0) >= length, (episode, name, rows)


def test_a_rerun_recording_holds_every_stream_of_the_episode(store, tmp_path, capsys) -> None:
    from rerun.chunk import RrdReader

    from dexfruit.data.rerun_log import RERUN_ENTITIES

    out = tmp_path / "episode.rrd"
    argv = ["data", "view", str(store), "--episode", "1", "--rerun", str(out)]
    assert main(argv) == 0
    with EpisodeStore.open(store) as s:
        length = len(s.get_episode(1, ["pose"])["pose"])
    rows: dict[str, int] = {}
    timelines: set[str] = set()
    for chunk in RrdReader(out).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
        timelines.update(chunk.timeline_names)
    for entity in RERUN_ENTITIES:
        assert rows.get("/" + entity) == length, (entity, rows)
    assert rows["/tactile/left/reference"] == 1 and {"step", "time"} <= timelines
    assert main(["data", "view", str(store), "--rerun", str(tmp_path / "episode.mp4")]) != 0
    assert "written to a .rrd file" in capsys.readouterr().err


def test_a_rollout_records_its_first_episodes_for_rerun(tmp_path) -> None:
    from rerun.chunk import RrdReader

    from dexfruit.evaluation.config import RolloutConfig
    from dexfruit.evaluation.rollout import run_rollouts

    out = tmp_path / "rollout.rrd"
    config = RolloutConfig(controller="expert", episodes=2, seed=3, image_size=32, tactile_size=32)
    report = run_rollouts(config, progress=False, rerun_path=out, video_episodes=1)
    rows: dict[str, int] = {}
    for chunk in RrdReader(out).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/camera/wrist"] == rows["/gripper/command"] == report["episodes"][0]["steps"]
