"""LeRobotDataset v3.0 export and import: DexFruit demonstrations for ACT, pi0 or SmolVLA,
and LeRobot recordings into our episode store.

Layout written (LeRobot's own, `meta/info.json` says where everything is)::

    meta/info.json        codebase_version "v3.0", fps, features, totals, path templates
    meta/stats.json       per feature min / max / mean / std / count (images per channel, 0-1)
    meta/tasks.parquet    one row per task string (its pandas index), with task_index
    meta/episodes/chunk-000/file-000.parquet   per episode: length, tasks, data and video
                          file indices, dataset_from/to_index, video from/to timestamps
    data/chunk-000/file-000.parquet   one row per step: action, observation.state,
                          observation.contact_energy, timestamp, frame_index, episode_index,
                          index, task_index (+ the store's extra keys as dexfruit.<key>)
    videos/<video_key>/chunk-000/file-000.mp4   episodes one after another, H.264

Video keys: ``observation.images.wrist``, ``observation.images.tactile_left`` / ``_right``
and, per sensor, ``observation.images.tactile_left_reference`` / ``_right_reference``: the
episode's undeformed frame repeated at every step (a still stream costs almost nothing to
encode). A LeRobot user recomputes the tactile difference per frame with
`dexfruit.tactile.difference_image(frame, reference)`, exactly as DexFruit's own policies do.

Written with pyarrow and PyAV because LeRobot itself does not install beside our pins
(it pins its own torch); `tests/test_exchange.py` checks the layout against LeRobot's rules.
The export is built in a temporary folder and renamed into place: an interrupted export
leaves nothing half-written.
"""

from __future__ import annotations

import contextlib
import json
import shutil
from collections.abc import Mapping
from dataclasses import asdict
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm import tqdm

from dexfruit.data.config import LeRobotExportConfig
from dexfruit.data.store import IMAGE_KEYS, EpisodeStore, KeySpec, StoreConfig
from dexfruit.rotations import POSE_DIM
from dexfruit.tactile import SENSORS, TACTILE_KEYS, reference_key

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
"""Files per chunk folder (LeRobot's default)."""
DATA_FILE_MB = 100
VIDEO_FILE_MB = 200
"""Size at which a data or video file is closed and the next one begun (LeRobot's)."""
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"

POSE_NAMES = ["x", "y", "z", *(f"rot6d_{i}" for i in range(6)), "gripper"]
"""The 10-D pose and action: tool position (m), the rotation's first two columns, jaw
closure (0 open, 1 closed)."""
assert len(POSE_NAMES) == POSE_DIM
VIDEO_KEYS = {
    "wrist_rgb": "observation.images.wrist",
    **{key: f"observation.images.{key}" for key in TACTILE_KEYS},
    **{reference_key(key): f"observation.images.{key}_reference" for key in TACTILE_KEYS},
}
"""Store key (reference keys: the per-episode frame) -> LeRobot video key."""
REFERENCE_OF = {reference_key(key): key for key in TACTILE_KEYS}
LOWDIM_KEYS = {
    "pose": "observation.state",
    "action": "action",
    "contact_energy": "observation.contact_energy",
}
EXTRA_PREFIX = "dexfruit."
"""LeRobot name of a store's extra per-step key (contact force, bruise fraction, ...)."""
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


class LeRobotFormatError(ValueError):
    """A folder is not a LeRobot v3.0 dataset DexFruit can read, or a key map does not fit."""


def _task(info: Mapping[str, Any], fruit: str | None) -> str:
    """The language instruction of an episode (LeRobot's task): its fruit kind."""
    kind = (info.get("fruit") or {}).get("kind") if isinstance(info.get("fruit"), dict) else None
    return f"pick up the {kind or fruit or 'fruit'} gently and place it on the goal"


class _FileRoller:
    """Chunk and file indices of the file being written; a new file once one is full."""

    def __init__(self, limit_mb: float) -> None:
        self.limit, self.chunk, self.file, self.bytes = limit_mb * 1e6, 0, 0, 0

    def full(self) -> bool:
        return self.bytes >= self.limit

    def advance(self) -> None:
        self.file, self.bytes = self.file + 1, 0
        if self.file >= CHUNKS_SIZE:
            self.chunk, self.file = self.chunk + 1, 0


class _VideoWriter:
    """One LeRobot video key: episodes appended to the current mp4, a new one when full."""

    def __init__(self, root: Path, key: str, size: int, fps: float, config: LeRobotExportConfig):
        self.root, self.key, self.size, self.config = root, key, size, config
        self.rate = Fraction(fps).limit_denominator(1000)
        self.roller = _FileRoller(VIDEO_FILE_MB)
        self.container: Any = None
        self.frames = 0

    def _open(self) -> None:
        path = self.root / VIDEO_PATH.format(
            video_key=self.key, chunk_index=self.roller.chunk, file_index=self.roller.file
        )
        path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(path), mode="w")
        stream = self.container.add_stream("libx264", rate=self.rate)
        stream.width = stream.height = self.size
        stream.pix_fmt = self.config.pix_fmt
        stream.time_base = 1 / self.rate
        # no B-frames, and every episode starts on a key frame (below): a reader can cut an
        # episode's samples out of the file without decoding its neighbours (rerun's does)
        stream.options = {"crf": str(self.config.crf), "g": str(self.config.gop), "bf": "0"}
        self.stream, self.frames = stream, 0

    def append(self, frames: np.ndarray) -> dict[str, Any]:
        """Encode (T, H, W, 3) uint8 frames; where they lie (LeRobot's episode columns)."""
        if self.container is not None and self.roller.full():
            self.close()
            self.roller.advance()
        if self.container is None:
            self._open()
        start = self.frames
        for i, frame in enumerate(frames):
            picture = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
            picture.pts = self.frames
            if i == 0:
                picture.pict_type = av.video.frame.PictureType.I
            self.frames += 1
            for packet in self.stream.encode(picture):
                self.roller.bytes += packet.size
                self.container.mux(packet)
        prefix = f"videos/{self.key}/"
        return {
            prefix + "chunk_index": self.roller.chunk,
            prefix + "file_index": self.roller.file,
            prefix + "from_timestamp": float(start / self.rate),
            prefix + "to_timestamp": float(self.frames / self.rate),
        }

    def close(self) -> None:
        if self.container is not None:
            for packet in self.stream.encode():
                self.container.mux(packet)
            self.container.close()
            self.container = None


class _Stats:
    """Running min / max / sum / sum of squares per feature (images: per channel, 0-1)."""

    def __init__(self) -> None:
        self.values: dict[str, dict[str, np.ndarray]] = {}

    def add(self, name: str, data: np.ndarray, image: bool = False) -> None:
        # images (T, H, W, 3): per channel over every pixel, scaled to 0-1
        data = data.reshape(-1, 3) / 255.0 if image else data.reshape(len(data), -1) * 1.0
        entry = {
            "min": data.min(axis=0),
            "max": data.max(axis=0),
            "sum": data.sum(axis=0),
            "squares": (data**2).sum(axis=0),
            "count": np.array(len(data)),
        }
        old = self.values.get(name)
        if old is not None:
            entry = {
                "min": np.minimum(old["min"], entry["min"]),
                "max": np.maximum(old["max"], entry["max"]),
                "sum": old["sum"] + entry["sum"],
                "squares": old["squares"] + entry["squares"],
                "count": old["count"] + entry["count"],
            }
        self.values[name] = entry

    def to_json(self, frames: Mapping[str, int], images: set[str]) -> dict[str, Any]:
        out = {}
        for name, v in self.values.items():
            mean = v["sum"] / v["count"]
            std = np.sqrt(np.maximum(v["squares"] / v["count"] - mean**2, 0.0))
            stats = {"min": v["min"], "max": v["max"], "mean": mean, "std": std}
            shape = (3, 1, 1) if name in images else (-1,)
            out[name] = {k: np.asarray(s).reshape(shape).tolist() for k, s in stats.items()}
            out[name]["count"] = [int(frames[name])]
        return out


def _feature(spec: KeySpec, names: list[str] | None = None) -> dict[str, Any]:
    shape = list(spec.shape) or [1]
    return {"dtype": spec.dtype, "shape": shape, "names": names}


def _video_feature(size: int, fps: float, pix_fmt: str) -> dict[str, Any]:
    return {
        "dtype": "video",
        "shape": [size, size, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": size,
            "video.width": size,
            "video.codec": "h264",
            "video.pix_fmt": pix_fmt,
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
        },
    }


def _column(values: np.ndarray, dtype: str) -> pa.Array:
    """A per-step array as LeRobot's column type: a scalar, or a fixed-size list."""
    kind = pa.from_numpy_dtype(np.dtype(dtype))
    if values.ndim == 1:
        return pa.array(values, type=kind)
    flat = values.reshape(len(values), -1)
    # the type Hugging Face datasets gives a Sequence of fixed length
    return pa.FixedSizeListArray.from_arrays(
        pa.array(flat.ravel(), type=kind), type=pa.list_(kind, flat.shape[1])
    )


def _write_tasks(path: Path, tasks: list[str]) -> None:
    """tasks.parquet with the task string as its pandas index, as LeRobot reads it."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks})
    pandas = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64"}
            | {"numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode"}
            | {"numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas).encode()})
    pq.write_table(table, path)


def export_lerobot(
    store_path: str | Path,
    out_dir: str | Path,
    config: LeRobotExportConfig | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Write the episode store at ``store_path`` as a LeRobot v3.0 dataset in ``out_dir``;
    returns a summary (episodes, frames, files, bytes)."""
    config = config or LeRobotExportConfig()
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not config.overwrite:
        raise FileExistsError(f"{out} exists and is not empty; pass --overwrite to replace it")
    tmp = out.with_name(f".{out.name}.exporting")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "meta").mkdir(parents=True)
    with EpisodeStore.open(store_path) as store:
        if store.n_episodes == 0:
            raise ValueError(f"{store_path} holds no episodes")
        summary = _write_dataset(store, tmp, config, progress)
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp.rename(out)
    return summary | {"path": str(out)}


def _write_dataset(
    store: EpisodeStore, root: Path, config: LeRobotExportConfig, progress: bool
) -> dict[str, Any]:
    schema = store.schema
    fps = float(config.fps or store.attrs["control_hz"])
    extras = [k for k in schema if k not in IMAGE_KEYS and k not in LOWDIM_KEYS]
    features: dict[str, Any] = {
        "action": _feature(schema["action"], POSE_NAMES),
        "observation.state": _feature(schema["pose"], POSE_NAMES),
        "observation.contact_energy": _feature(schema["contact_energy"], list(SENSORS)),
        **{EXTRA_PREFIX + k: _feature(schema[k]) for k in extras},
    }
    sizes = {key: schema[key].shape[0] for key in IMAGE_KEYS}
    sizes |= {reference_key(k): schema[k].shape[0] for k in TACTILE_KEYS}
    features |= {VIDEO_KEYS[k]: _video_feature(sizes[k], fps, config.pix_fmt) for k in VIDEO_KEYS}
    features |= {
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        **{name: {"dtype": "int64", "shape": [1], "names": None} for name in INDEX_COLUMNS[1:]},
    }
    videos = {k: _VideoWriter(root, VIDEO_KEYS[k], sizes[k], fps, config) for k in VIDEO_KEYS}
    stats, tasks, episodes = _Stats(), {}, []
    data = _FileRoller(DATA_FILE_MB)
    pending: list[pa.Table] = []
    frames_done = 0

    def flush() -> None:
        if pending:
            path = root / DATA_PATH.format(chunk_index=data.chunk, file_index=data.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.concat_tables(pending), path)
            pending.clear()

    try:
        bar = tqdm(range(store.n_episodes), desc="export", unit="episode", disable=not progress)
        for index in bar:
            steps, refs = store.get_episode(index), store.references(index)
            info = store.episode_info(index)
            length = len(steps["pose"])
            task_text = _task(info, store.attrs.get("fruit"))
            task = tasks.setdefault(task_text, len(tasks))
            if pending and data.full():
                flush()
                data.advance()
            columns = {LOWDIM_KEYS[k]: _column(steps[k], schema[k].dtype) for k in LOWDIM_KEYS}
            columns |= {EXTRA_PREFIX + k: _column(steps[k], schema[k].dtype) for k in extras}
            frame_index = np.arange(length, dtype=np.int64)
            columns |= {
                "timestamp": pa.array((frame_index / fps).astype(np.float32)),
                "frame_index": pa.array(frame_index),
                "episode_index": pa.array(np.full(length, index, np.int64)),
                "index": pa.array(frames_done + frame_index),
                "task_index": pa.array(np.full(length, task, np.int64)),
            }
            table = pa.table(columns)
            pending.append(table)
            data.bytes += table.nbytes
            record: dict[str, Any] = {
                "episode_index": index,
                "tasks": [task_text],
                "length": length,
                "data/chunk_index": data.chunk,
                "data/file_index": data.file,
                "dataset_from_index": frames_done,
                "dataset_to_index": frames_done + length,
            }
            for key, writer in videos.items():
                if key in steps:
                    images = steps[key]
                else:  # a reference: the episode's undeformed frame at every step
                    reference = refs[REFERENCE_OF[key]]
                    images = np.broadcast_to(reference, (length, *reference.shape))
                record |= writer.append(images)
                stats.add(VIDEO_KEYS[key], images, image=True)
            for k in LOWDIM_KEYS:
                stats.add(LOWDIM_KEYS[k], steps[k])
            for k in extras:
                stats.add(EXTRA_PREFIX + k, steps[k])
            record |= {
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                "dexfruit/seed": int(store.episode_seed[index]),
                "dexfruit/success": bool(store.episode_success[index]),
                "dexfruit/info": json.dumps(info),
            }
            episodes.append(record)
            frames_done += length
        flush()
    finally:
        for writer in videos.values():
            writer.close()

    episodes_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    episodes_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episodes), episodes_path)
    _write_tasks(root / "meta" / "tasks.parquet", list(tasks))
    frame_counts = dict.fromkeys(features, frames_done)
    image_names = {VIDEO_KEYS[k] for k in VIDEO_KEYS}
    (root / "meta" / "stats.json").write_text(
        json.dumps(stats.to_json(frame_counts, image_names), indent=2) + "\n"
    )
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": config.robot_type,
        "total_episodes": store.n_episodes,
        "total_frames": frames_done,
        "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_MB,
        "video_files_size_in_mb": VIDEO_FILE_MB,
        "fps": fps if not float(fps).is_integer() else int(fps),
        "splits": {"train": f"0:{store.n_episodes}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
        "dexfruit": {
            "store": str(store.path),
            "store_attrs": store.attrs,
            "export": asdict(config),
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
    files = [p for p in root.rglob("*") if p.is_file()]
    return {
        "episodes": store.n_episodes,
        "frames": frames_done,
        "tasks": len(tasks),
        "files": len(files),
        "bytes": sum(p.stat().st_size for p in files),
    }


# -- import ---------------------------------------------------------------------------


def read_info(dataset: str | Path) -> dict[str, Any]:
    """meta/info.json of a LeRobot v3.0 dataset, checked."""
    path = Path(dataset) / "meta" / "info.json"
    if not path.is_file():
        raise LeRobotFormatError(f"{dataset} is not a LeRobot dataset: {path} is missing")
    info = json.loads(path.read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise LeRobotFormatError(
            f"{dataset} is a LeRobot {version or 'unknown'} dataset; only v3.x can be read "
            "(convert it with LeRobot's own v2.1 -> v3.0 converter first)"
        )
    return info


class _VideoReader:
    """The frames of one video key, episode after episode, decoded in one pass per file
    (episodes lie one after another; memory holds one episode)."""

    def __init__(self, root: Path, info: Mapping[str, Any], key: str) -> None:
        self.root, self.info, self.key = root, info, key
        self.where: tuple[int, int] | None = None
        self.container: Any = None
        self.position = 0

    def read(self, episode: Mapping[str, Any]) -> np.ndarray:
        prefix = f"videos/{self.key}/"
        where = (int(episode[prefix + "chunk_index"]), int(episode[prefix + "file_index"]))
        start = round(float(episode[prefix + "from_timestamp"]) * float(self.info["fps"]))
        if where != self.where or start < self.position:
            self.close()
            path = self.root / self.info["video_path"].format(
                video_key=self.key, chunk_index=where[0], file_index=where[1]
            )
            if not path.is_file():
                raise LeRobotFormatError(f"{path} is missing (episode {episode['episode_index']})")
            self.container, self.where, self.position = av.open(str(path)), where, 0
            self.frames = self.container.decode(video=0)
        frames = []
        for frame in self.frames:
            self.position += 1
            if self.position > start:
                frames.append(frame.to_ndarray(format="rgb24"))
                if len(frames) == episode["length"]:
                    return np.stack(frames)
        raise LeRobotFormatError(
            f"{self.key}: the video ends before episode {episode['episode_index']} does"
        )

    def close(self) -> None:
        if self.container is not None:
            self.container.close()
            self.container = None


def parse_key_map(pairs: list[str] | None) -> dict[str, str]:
    """``OURS=THEIRS`` pairs (e.g. ``wrist_rgb=observation.images.front``) over the names
    `export_lerobot` writes."""
    mapping = dict(VIDEO_KEYS) | dict(LOWDIM_KEYS)
    mapping.pop("contact_energy")  # recomputed by the store from the frames
    for pair in pairs or []:
        ours, sep, theirs = pair.partition("=")
        if not sep or not ours or not theirs:
            raise LeRobotFormatError(f"--map takes OURS=THEIRS, got {pair!r}")
        if ours not in mapping:
            raise LeRobotFormatError(
                f"--map: {ours!r} is not a store key; choose from {sorted(mapping)}"
            )
        mapping[ours] = theirs
    return mapping


def import_lerobot(
    dataset: str | Path,
    out_store: str | Path,
    key_map: Mapping[str, str] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Bring a LeRobot v3.0 dataset into a new episode store. ``key_map``: store key ->
    the dataset's feature name (default: the names `export_lerobot` writes). A tactile
    reference the dataset lacks becomes each episode's first frame of that sensor."""
    root = Path(dataset)
    info = read_info(root)
    features = info["features"]
    mapping = dict(key_map or parse_key_map(None))
    missing = [
        f"{ours} <- {theirs}"
        for ours, theirs in mapping.items()
        if theirs not in features and not ours.endswith("_ref")
    ]
    if missing:
        raise LeRobotFormatError(
            f"{root} lacks features {missing}; its features are {sorted(features)}; "
            "map yours with --map STORE_KEY=FEATURE"
        )
    for ours in ("pose", "action"):
        shape = tuple(features[mapping[ours]]["shape"])
        if shape != (POSE_DIM,):
            raise LeRobotFormatError(
                f"{mapping[ours]} has shape {shape}; DexFruit's {ours} is the 10-D pose "
                "(xyz, 6-D rotation, jaw closure)"
            )
    sizes = {}
    for ours in IMAGE_KEYS:
        shape = tuple(features[mapping[ours]]["shape"])
        if len(shape) != 3 or shape[0] != shape[1] or shape[2] != 3:
            raise LeRobotFormatError(
                f"{mapping[ours]} has shape {shape}; the store needs square RGB frames (H, H, 3)"
            )
        sizes[ours] = shape[0]
    if sizes[TACTILE_KEYS[0]] != sizes[TACTILE_KEYS[1]]:
        raise LeRobotFormatError("the two tactile streams differ in size")
    episodes = _episode_files(root).to_pylist()
    extras = {
        name.removeprefix(EXTRA_PREFIX): KeySpec(
            features[name]["dtype"],
            tuple(features[name]["shape"]) if features[name]["shape"] != [1] else (),
        )
        for name in features
        if name.startswith(EXTRA_PREFIX)
    }
    store_attrs = info.get("dexfruit", {}).get("store_attrs", {})
    config = StoreConfig(
        image_size=sizes["wrist_rgb"],
        tactile_size=sizes[TACTILE_KEYS[0]],
        control_hz=float(info["fps"]),
        source="lerobot-import",
        fruit=store_attrs.get("fruit"),
        sizes=tuple(store_attrs.get("sizes", ())),
        extra_keys=extras,
        attrs={"lerobot_dataset": str(root), "lerobot_key_map": mapping},
    )
    readers: dict[str, _VideoReader] = {}

    def video(key: str, episode: dict[str, Any]) -> np.ndarray:
        reader = readers.setdefault(key, _VideoReader(root, info, key))
        return reader.read(episode)

    tables: dict[tuple[int, int], pa.Table] = {}
    with EpisodeStore.create(out_store, config) as store, contextlib.ExitStack() as closing:
        closing.callback(lambda: [reader.close() for reader in readers.values()])
        for episode in tqdm(episodes, desc="import", unit="episode", disable=not progress):
            where = (episode["data/chunk_index"], episode["data/file_index"])
            if where not in tables:
                tables.clear()
                tables[where] = pq.read_table(
                    root / info["data_path"].format(chunk_index=where[0], file_index=where[1])
                )
            table = tables[where]
            rows = table.filter(pc.equal(table["episode_index"], episode["episode_index"]))
            if len(rows) != episode["length"]:
                raise LeRobotFormatError(
                    f"episode {episode['episode_index']}: {len(rows)} data rows, "
                    f"meta says {episode['length']}"
                )
            steps = {ours: _numpy(rows[mapping[ours]]) for ours in ("pose", "action")}
            steps |= {k: _numpy(rows[EXTRA_PREFIX + k]) for k in extras}
            for ours in IMAGE_KEYS:
                steps[ours] = video(mapping[ours], episode)
            references = {}
            for key in TACTILE_KEYS:
                theirs = mapping.get(reference_key(key))
                references[key] = video(theirs, episode)[0] if theirs in features else steps[key][0]
            record = json.loads(episode.get("dexfruit/info") or "{}")
            record.setdefault("success", bool(episode.get("dexfruit/success", True)))
            record.setdefault("seed", int(episode.get("dexfruit/seed", -1)))
            record["lerobot_episode_index"] = int(episode["episode_index"])
            store.append_episode(steps, references, record)
        n = store.n_episodes
    return {"episodes": n, "path": str(out_store)}


def _episode_files(root: Path) -> pa.Table:
    files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    if not files:
        raise LeRobotFormatError(f"{root} has no meta/episodes/*.parquet")
    return pa.concat_tables([pq.read_table(f) for f in files]).sort_by("episode_index")


def _numpy(column: pa.ChunkedArray) -> np.ndarray:
    array = column.combine_chunks()
    if pa.types.is_fixed_size_list(array.type) or pa.types.is_list(array.type):
        width = len(array[0])
        return array.flatten().to_numpy(zero_copy_only=False).reshape(len(array), width)
    return array.to_numpy(zero_copy_only=False)
