"""Crash-safe, append-only episode store (zarr v3, Diffusion Policy replay-buffer layout).

Layout (docs/episode-store.md has the full table)::

    data/<key>            (T_total, ...)   per-step arrays, episodes concatenated in time
    meta/episode_ends     (E,) int64       exclusive end index of each episode: the commit log
    meta/<key>_ref        (E, H, W, 3)     tactile reference frame of each episode
    meta/episode_seed     (E,) int64, meta/episode_success (E,) bool
    meta/episode_info     (E,) str         one JSON record per episode

Crash safety: an append writes its frames past the committed end and commits by writing
``meta/episode_ends`` last; anything past ``episode_ends[-1]`` is a half-written episode
that readers ignore and `EpisodeStore.open(mode="a")` truncates.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import math
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np
import zarr
from tqdm import tqdm
from zarr.codecs import BloscCodec
from zarr.core.buffer import Buffer
from zarr.storage import LocalStore

from dexfruit import __version__
from dexfruit.files import replace_folder
from dexfruit.privileged import FRUIT_STATE_KEY
from dexfruit.rotations import POSE_DIM
from dexfruit.tactile import TACTILE_KEYS, reference_key, tactile_energy

logger = logging.getLogger(__name__)

FORMAT = "dexfruit-episodes"
FORMAT_VERSION = 1
IMAGE_KEYS = ("wrist_rgb", *TACTILE_KEYS)
OBSERVATION_KEYS = (*IMAGE_KEYS, "pose", FRUIT_STATE_KEY)
"""Per-step observation keys an episode records (the fruit state only for the reference
policy); the tactile reference frames are per episode."""
STANDARD_KEYS = (*IMAGE_KEYS, "pose", "action", "contact_energy")
COMPUTED_KEYS = ("contact_energy",)
"""Per-step keys the store derives itself, so they mean the same in every store."""
LOWDIM_CHUNK = 1024
"""Steps per chunk of a low-dim array: an append rewrites at most one partial chunk."""
MIN_IMAGE_SIDE = 8
"""Smallest image side (px) a store holds: a smaller frame shows a policy nothing."""
_LOCK_NAME = ".dexfruit.lock"
_IMAGE_COMPRESSOR = BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")
"""Bit-shuffled zstd: 8x smaller than byte-shuffled blosc on smooth 96 px renders, and
on noisy frames still 20% smaller; about 0.2 ms per 96 px frame to encode."""
_RESERVED_ATTRS = frozenset(
    {"format", "format_version", "code_version", "control_hz", "image_sizes", "fruit"}
    | {"sizes", "source", "created", "keys"}
)


class StoreError(ValueError):
    """A path is not a readable, consistent episode store."""


@dataclass(frozen=True)
class KeySpec:
    """dtype and per-step shape of one ``data/`` array."""

    dtype: str
    """numpy dtype name, e.g. "uint8", "float32", "bool"."""
    shape: tuple[int, ...]
    """Shape of one step, e.g. (96, 96, 3) or (10,) or () for a scalar."""

    def to_json(self) -> dict[str, Any]:
        return {"dtype": self.dtype, "shape": list(self.shape)}

    @classmethod
    def from_json(cls, record: Mapping[str, Any]) -> KeySpec:
        return cls(dtype=str(record["dtype"]), shape=tuple(int(n) for n in record["shape"]))


@dataclass(frozen=True)
class StoreConfig:
    """What a new store holds and where it came from; saved in the root attributes."""

    image_size: int = 96
    """Side of the square wrist RGB images (px); the paper trains at 224."""
    tactile_size: int = 96
    """Side of the square DenseTact images (px)."""
    control_hz: float = 10.0
    """Rate of the recorded steps (the paper collects and runs at ~10 Hz)."""
    source: Literal["sim", "hdf5-import", "lerobot-import", "teleop"] = "sim"
    """Where the episodes came from."""
    fruit: str | None = None
    """Fruit kind of every episode, or None when mixed/unknown (see per-episode info)."""
    sizes: tuple[str, ...] = ()
    """Fruit size classes the episodes cover."""
    extra_keys: Mapping[str, KeySpec] = field(default_factory=dict)
    """Optional per-step metadata arrays, e.g. {"contact_force": KeySpec("float32", (2,))}."""
    attrs: Mapping[str, Any] = field(default_factory=dict)
    """Further JSON-able root attributes (e.g. the generating config)."""

    def __post_init__(self) -> None:
        if min(self.image_size, self.tactile_size) < MIN_IMAGE_SIDE:
            raise ValueError(
                f"image sizes must be at least {MIN_IMAGE_SIDE} px, got {self.image_size} "
                f"(wrist) and {self.tactile_size} (tactile)"
            )
        if not self.control_hz > 0:
            raise ValueError(f"control_hz must be positive, got {self.control_hz}")

    def schema(self) -> dict[str, KeySpec]:
        """Every ``data/`` key with its dtype and per-step shape."""
        wrist = KeySpec("uint8", (self.image_size, self.image_size, 3))
        tactile = KeySpec("uint8", (self.tactile_size, self.tactile_size, 3))
        schema = {
            "wrist_rgb": wrist,
            **dict.fromkeys(TACTILE_KEYS, tactile),
            "pose": KeySpec("float32", (POSE_DIM,)),
            "action": KeySpec("float32", (POSE_DIM,)),
            "contact_energy": KeySpec("float32", (len(TACTILE_KEYS),)),
        }
        for key, spec in self.extra_keys.items():
            if key in schema or not key.isidentifier():
                raise ValueError(f"extra key {key!r} clashes with a standard key or is not a name")
            schema[key] = spec
        return schema

    @classmethod
    def from_attrs(cls, attrs: Mapping[str, Any]) -> StoreConfig:
        """The config a store was created with, read back from its root attributes."""
        schema = {k: KeySpec.from_json(v) for k, v in attrs["keys"].items()}
        return cls(
            image_size=schema["wrist_rgb"].shape[0],
            tactile_size=schema[TACTILE_KEYS[0]].shape[0],
            control_hz=float(attrs["control_hz"]),
            source=attrs["source"],
            fruit=attrs["fruit"],
            sizes=tuple(attrs["sizes"]),
            extra_keys={k: v for k, v in schema.items() if k not in STANDARD_KEYS},
            attrs={k: v for k, v in attrs.items() if k not in _RESERVED_ATTRS},
        )


class _SyncedLocalStore(LocalStore):
    """A LocalStore that can fsync every file it wrote since the last `sync`.

    zarr 3.1.6's LocalStore already writes each chunk and zarr.json to a temporary
    ``<name>.<uuid>.partial`` file and renames it over the target, so a killed process
    leaves either the old or the new file, never a torn one. It does not fsync, so after
    a power loss or kernel crash the rename can reach the disk before the data. `sync`
    closes that gap for a whole episode at once (one fsync per file and directory at
    commit time instead of one per chunk write).
    """

    def __init__(self, root: Path | str, *, read_only: bool = False) -> None:
        super().__init__(root, read_only=read_only)
        self._written: set[Path] = set()

    async def set(self, key: str, value: Buffer) -> None:
        await super().set(key, value)
        self._written.add(self.root / key)

    async def set_if_not_exists(self, key: str, value: Buffer) -> None:
        await super().set_if_not_exists(key, value)
        self._written.add(self.root / key)

    def set_sync(self, key: str, value: Buffer) -> None:
        super().set_sync(key, value)
        self._written.add(self.root / key)

    def sync(self) -> None:
        """fsync every file written since the last call, then their directories."""
        directories = {path.parent for path in self._written}
        for path in [*self._written, *directories]:
            with contextlib.suppress(FileNotFoundError):
                fd = os.open(path, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        self._written.clear()


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-able")


def _committed_ends(ends: np.ndarray) -> tuple[np.ndarray, bool]:
    """The committed prefix of ``meta/episode_ends`` and whether a commit was torn.

    A commit grows the array's shape and then writes the new end into its chunk; a kill
    between the two leaves a trailing 0 (the fill value), which no real end can be since
    episodes are never empty. Any other disorder is corruption.
    """
    torn = ends.size > 0 and ends[-1] == 0
    committed = ends[:-1] if torn else ends
    if committed.size and (committed[0] <= 0 or np.any(np.diff(committed) <= 0)):
        raise StoreError(f"meta/episode_ends is not strictly increasing and positive: {ends}")
    return committed, torn


def _read_group(path: Path, mode: Literal["r", "a"]) -> zarr.Group:
    if not path.is_dir():
        raise StoreError(f"{path} is not a directory, so it is not an episode store")
    store = _SyncedLocalStore(path) if mode == "a" else LocalStore(path, read_only=True)
    try:
        return zarr.open_group(store=store, mode="r" if mode == "r" else "r+")
    except (FileNotFoundError, ValueError, KeyError, json.JSONDecodeError) as error:
        raise StoreError(f"{path} is not a zarr v3 group: {error}") from error


def _check_layout(root: zarr.Group, path: Path) -> tuple[dict[str, KeySpec], np.ndarray, bool]:
    """Check a store's tag, schema and array lengths; return (schema, committed ends, torn)."""
    attrs = dict(root.attrs)
    if attrs.get("format") != FORMAT:
        raise StoreError(f"{path}: format tag is {attrs.get('format')!r}, expected {FORMAT!r}")
    if attrs.get("format_version") != FORMAT_VERSION:
        raise StoreError(
            f"{path}: format_version {attrs.get('format_version')!r} is not supported "
            f"(this code reads version {FORMAT_VERSION})"
        )
    try:
        schema = {k: KeySpec.from_json(v) for k, v in attrs["keys"].items()}
    except (KeyError, TypeError, ValueError, AttributeError) as error:
        raise StoreError(f"{path}: missing or malformed 'keys' schema attribute") from error
    try:
        ends_array = root["meta/episode_ends"]
    except KeyError as error:
        raise StoreError(f"{path}: missing meta/episode_ends") from error
    if ends_array.ndim != 1 or ends_array.dtype != np.int64:
        raise StoreError(f"{path}: meta/episode_ends must be 1-D int64")
    ends, torn = _committed_ends(ends_array[:])
    n_frames = int(ends[-1]) if ends.size else 0
    for key, spec in schema.items():
        try:
            array = root[f"data/{key}"]
        except KeyError as error:
            raise StoreError(f"{path}: schema names data/{key} but the array is missing") from error
        if array.dtype != np.dtype(spec.dtype) or tuple(array.shape[1:]) != spec.shape:
            raise StoreError(
                f"{path}: data/{key} is {array.dtype} {array.shape}, "
                f"schema says {spec.dtype} (T, {', '.join(map(str, spec.shape))})"
            )
        if array.shape[0] < n_frames:
            raise StoreError(
                f"{path}: data/{key} has {array.shape[0]} steps, shorter than the last "
                f"episode end {n_frames}"
            )
    for name in _episode_array_names():
        try:
            length = root[f"meta/{name}"].shape[0]
        except KeyError as error:
            raise StoreError(f"{path}: missing meta/{name}") from error
        if length < ends.size:
            raise StoreError(f"{path}: meta/{name} has {length} rows for {ends.size} episodes")
    for key in TACTILE_KEYS:
        ref_shape = tuple(root[f"meta/{reference_key(key)}"].shape[1:])
        if key in schema and ref_shape != schema[key].shape:
            raise StoreError(
                f"{path}: meta/{reference_key(key)} frames are {ref_shape}, data/{key} differ"
            )
    return schema, ends, torn


def _episode_array_names() -> tuple[str, ...]:
    return (
        *(reference_key(k) for k in TACTILE_KEYS),
        "episode_seed",
        "episode_success",
        "episode_info",
    )


class EpisodeStore:
    """An episode store on disk. Build one with `create` or `open`, not the constructor."""

    def __init__(
        self,
        root: zarr.Group,
        path: Path,
        mode: Literal["r", "a"],
        ends: np.ndarray,
        lock: int | None,
    ) -> None:
        self._root = root
        self.path = path
        self.mode = mode
        self._ends = ends
        self._lock = lock
        self._schema = {k: KeySpec.from_json(v) for k, v in root.attrs["keys"].items()}

    # -- opening -----------------------------------------------------------------

    @classmethod
    def create(
        cls, path: str | Path, config: StoreConfig, *, overwrite: bool = False
    ) -> EpisodeStore:
        """Create an empty store and open it for appending.

        Refuses an existing path unless ``overwrite`` (then the old store is deleted).
        """
        path = Path(path)
        schema = config.schema()
        clash = _RESERVED_ATTRS.intersection(config.attrs)
        if clash:
            raise ValueError(f"config.attrs may not set reserved attributes {sorted(clash)}")
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} exists; pass overwrite=True to replace it")
        attrs = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "code_version": __version__,
            "control_hz": float(config.control_hz),
            "image_sizes": {k: list(schema[k].shape[:2]) for k in IMAGE_KEYS},
            "fruit": config.fruit,
            "sizes": list(config.sizes),
            "source": config.source,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "keys": {k: spec.to_json() for k, spec in schema.items()},
            **config.attrs,
        }
        try:
            json.dumps(attrs)
        except TypeError as error:
            raise ValueError(f"config.attrs must be JSON-able: {error}") from error
        # Build under a temporary name and rename: a crash mid-create leaves no half store.
        tmp = path.with_name(f".{path.name}.creating-{os.getpid()}")
        if tmp.exists():
            shutil.rmtree(tmp)
        root = zarr.open_group(store=LocalStore(tmp), mode="w", attributes=attrs)
        for key, spec in schema.items():
            image = key in IMAGE_KEYS
            root.create_array(
                f"data/{key}",
                shape=(0, *spec.shape),
                chunks=(1, *spec.shape) if image else (LOWDIM_CHUNK, *spec.shape),
                dtype=spec.dtype,
                compressors=_IMAGE_COMPRESSOR if image else "auto",
            )
        for key in TACTILE_KEYS:
            shape = schema[key].shape
            root.create_array(
                f"meta/{reference_key(key)}",
                shape=(0, *shape),
                chunks=(1, *shape),
                dtype="uint8",
                compressors=_IMAGE_COMPRESSOR,
            )
        for name, dtype in (
            ("episode_ends", "int64"),
            ("episode_seed", "int64"),
            ("episode_success", "bool"),
            ("episode_info", str),
        ):
            root.create_array(f"meta/{name}", shape=(0,), chunks=(LOWDIM_CHUNK,), dtype=dtype)
        if path.is_dir():
            os.close(_acquire_lock(path))  # never delete a store from under a live writer
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()
        path.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, path)
        return cls.open(path, mode="a")

    @classmethod
    def open(cls, path: str | Path, mode: Literal["r", "a"] = "r") -> EpisodeStore:
        """Open a store for reading (``"r"``) or appending (``"a"``).

        Both modes see only committed episodes. ``"a"`` also takes an exclusive lock
        (one writer at a time) and truncates a half-written episode left by a crash.
        """
        if mode not in ("r", "a"):
            raise ValueError(f"mode must be 'r' or 'a', got {mode!r}")
        path = Path(path)
        root = _read_group(path, mode)
        lock = _acquire_lock(path) if mode == "a" else None
        try:
            schema, ends, torn = _check_layout(root, path)
            if mode == "a":
                _recover(root, path, schema, ends, torn)
        except BaseException:
            if lock is not None:
                os.close(lock)
            raise
        return cls(root, path, mode, ends, lock)

    def close(self) -> None:
        """Release the writer lock (reading needs no closing)."""
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None

    def __enter__(self) -> EpisodeStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reading -----------------------------------------------------------------

    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes (a copy)."""
        return dict(self._root.attrs)

    @property
    def schema(self) -> dict[str, KeySpec]:
        """dtype and per-step shape of every ``data/`` key."""
        return dict(self._schema)

    @property
    def keys(self) -> tuple[str, ...]:
        """Names of the per-step ``data/`` arrays."""
        return tuple(self._schema)

    @property
    def n_episodes(self) -> int:
        return int(self._ends.size)

    @property
    def n_frames(self) -> int:
        return int(self._ends[-1]) if self._ends.size else 0

    @property
    def episode_ends(self) -> np.ndarray:
        """(E,) int64 exclusive end of each committed episode (a copy)."""
        return self._ends.copy()

    def episode_slice(self, i: int) -> slice:
        """Steps of episode ``i`` in the concatenated ``data/`` arrays."""
        if not -self.n_episodes <= i < self.n_episodes:
            raise IndexError(f"episode {i} out of range for {self.n_episodes} episodes")
        i %= self.n_episodes
        return slice(int(self._ends[i - 1]) if i else 0, int(self._ends[i]))

    def array(self, key: str) -> zarr.Array:
        """The lazy zarr array ``data/<key>`` (may be longer than `n_frames`)."""
        if key not in self._schema:
            raise KeyError(f"no data key {key!r}; store has {list(self._schema)}")
        return self._root[f"data/{key}"]

    def get_episode(self, i: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Per-step arrays of episode ``i`` (all keys, or those named)."""
        window = self.episode_slice(i)
        return {key: self.array(key)[window] for key in (self.keys if keys is None else keys)}

    def _index(self, i: int) -> int:
        self.episode_slice(i)  # range check
        return i % self.n_episodes

    def references(self, i: int) -> dict[str, np.ndarray]:
        """Tactile reference frames (H, W, 3) of episode ``i``, by tactile key."""
        i = self._index(i)
        return {key: self._root[f"meta/{reference_key(key)}"][i] for key in TACTILE_KEYS}

    def all_references(self) -> dict[str, np.ndarray]:
        """(E, H, W, 3) reference frames of every committed episode, by tactile key."""
        return {
            key: self._root[f"meta/{reference_key(key)}"][: self.n_episodes] for key in TACTILE_KEYS
        }

    def episode_info(self, i: int) -> dict[str, Any]:
        """The JSON record stored with episode ``i`` (seed, success, fruit, source...)."""
        i = self._index(i)
        return json.loads(str(self._root["meta/episode_info"][i]))

    @property
    def episode_success(self) -> np.ndarray:
        return self._root["meta/episode_success"][: self.n_episodes]

    @property
    def episode_seed(self) -> np.ndarray:
        return self._root["meta/episode_seed"][: self.n_episodes]

    # -- writing -----------------------------------------------------------------

    def append_episode(
        self,
        episode: Mapping[str, np.ndarray],
        references: Mapping[str, np.ndarray],
        info: Mapping[str, Any],
    ) -> int:
        """Validate, write and commit one episode; return its index.

        episode: every schema key except ``contact_energy`` -> (T, *per-step shape),
        which the store computes from the tactile frames and ``references`` (key ->
        (H, W, 3) uint8, the first sensor frame after reset). info: JSON-able record
        with a bool ``success`` and optionally an int ``seed``.
        """
        store = self._root.store
        if self._lock is None or not isinstance(store, _SyncedLocalStore):
            raise PermissionError(f"{self.path} is not open for appending (mode={self.mode!r})")
        steps = self._validate_episode(episode)
        refs = self._validate_references(references)
        record, seed, success = _validate_info(info)
        energy = np.stack(
            [
                tactile_energy(steps[k], np.broadcast_to(refs[k], steps[k].shape))
                for k in TACTILE_KEYS
            ],
            axis=-1,
        ).astype(np.float32)
        steps["contact_energy"] = energy.reshape(-1, len(TACTILE_KEYS))
        start, length, index = self.n_frames, len(steps["pose"]), self.n_episodes

        # 1. New frames go past the committed end; readers do not look there yet.
        for key, values in steps.items():
            array = self.array(key)
            array.resize((start + length, *array.shape[1:]))
            array[start:] = values
        # 2. Per-episode rows go past the committed episode count.
        rows: dict[str, Any] = {reference_key(k): refs[k] for k in TACTILE_KEYS}
        rows |= {"episode_seed": seed, "episode_success": success, "episode_info": record}
        for name, value in rows.items():
            array = self._root[f"meta/{name}"]
            array.resize((index + 1, *array.shape[1:]))
            array[index] = value
        store.sync()
        # 3. Commit: the episode exists once its end is in meta/episode_ends.
        ends = self._root["meta/episode_ends"]
        ends.resize((index + 1,))
        ends[index] = start + length
        store.sync()
        self._ends = np.append(self._ends, np.int64(start + length))
        return index

    def _validate_episode(self, episode: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        expected = [k for k in self._schema if k not in COMPUTED_KEYS]
        computed = sorted(set(COMPUTED_KEYS).intersection(episode))
        if computed:
            raise ValueError(
                f"episode keys {computed} are computed by the store from the tactile frames; "
                "do not pass them"
            )
        missing = [k for k in expected if k not in episode]
        unknown = sorted(set(episode) - set(expected))
        if missing or unknown:
            raise ValueError(
                f"episode keys do not match the store schema: missing {missing}, unknown {unknown}"
            )
        steps: dict[str, np.ndarray] = {}
        length = None
        for key in expected:
            spec, value = self._schema[key], np.asarray(episode[key])
            if value.ndim == 0 or value.shape[1:] != spec.shape:
                got = "()" if value.ndim == 0 else _shape_text(value.shape[1:])
                raise ValueError(
                    f"episode key {key!r} has shape {got}, store expects {_shape_text(spec.shape)}"
                )
            value = _cast(key, value, np.dtype(spec.dtype))
            if length is None:
                length = len(value)
                if length == 0:
                    raise ValueError("refusing to append an empty episode (0 steps)")
            elif len(value) != length:
                raise ValueError(
                    f"episode key {key!r} has {len(value)} steps, "
                    f"{expected[0]!r} has {length}; all keys need the same length"
                )
            steps[key] = value
        return steps

    def _validate_references(self, references: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if set(references) != set(TACTILE_KEYS):
            raise ValueError(
                f"references must have exactly the keys {list(TACTILE_KEYS)}, "
                f"got {sorted(references)}"
            )
        refs = {}
        for key in TACTILE_KEYS:
            ref, shape = np.asarray(references[key]), self._schema[key].shape
            if ref.dtype != np.uint8 or ref.shape != shape:
                raise ValueError(
                    f"reference {key!r} is {ref.dtype} {ref.shape}, store expects uint8 {shape}"
                )
            refs[key] = ref
        return refs


def _shape_text(step_shape: tuple[int, ...]) -> str:
    return "(T" + "".join(f", {n}" for n in step_shape) + ")"


def _cast(key: str, value: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Accept any float for a float key (cast, must be finite); other dtypes exactly."""
    if dtype.kind == "f" and value.dtype.kind == "f":
        value = value.astype(dtype, copy=False)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"episode key {key!r} contains NaN or infinite values")
        return value
    if value.dtype != dtype:
        raise ValueError(f"episode key {key!r} has dtype {value.dtype}, store expects {dtype}")
    return value


def _validate_info(info: Mapping[str, Any]) -> tuple[str, int, bool]:
    if not isinstance(info.get("success"), bool | np.bool_):
        raise ValueError("info must have a bool 'success' (was the episode a success?)")
    seed = info.get("seed", -1)
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool):
        raise ValueError(f"info 'seed' must be an int, got {seed!r}")
    try:
        record = json.dumps(dict(info), default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(f"info must be JSON-able: {error}") from error
    return record, int(seed), bool(info["success"])


def _acquire_lock(path: Path) -> int:
    """An exclusive flock on the store (released by the kernel if the writer dies)."""
    fd = os.open(path / _LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as error:
        os.close(fd)
        raise StoreError(f"{path} is already open for appending by another process") from error
    return fd


def _recover(
    root: zarr.Group, path: Path, schema: Mapping[str, KeySpec], ends: np.ndarray, torn: bool
) -> None:
    """Truncate what a crashed writer left past the last commit (writer lock held)."""
    for leftover in path.rglob("*.partial"):
        # zarr's temporary files from a write that was killed before its rename.
        leftover.unlink(missing_ok=True)
    if torn:
        root["meta/episode_ends"].resize((ends.size,))
    n_frames = int(ends[-1]) if ends.size else 0
    dropped = 0
    for key in schema:
        array = root[f"data/{key}"]
        dropped = max(dropped, array.shape[0] - n_frames)
        if array.shape[0] > n_frames:
            array.resize((n_frames, *array.shape[1:]))
    for name in _episode_array_names():
        array = root[f"meta/{name}"]
        if array.shape[0] > ends.size:
            array.resize((ends.size, *array.shape[1:]))
    if dropped or torn:
        logger.warning(
            "%s: dropped %d frames of a half-written episode (a writer was interrupted); "
            "%d committed episodes are intact",
            path,
            dropped,
            ends.size,
        )


NEVER_ZERO_KEYS = (*IMAGE_KEYS, "pose", "action")
"""Keys no valid chunk of frames fills with zeros (images; poses and actions hold a
rotation's unit vectors), so a missing chunk of theirs is a lost file."""


def validate_store(
    path: str | Path, *, require_episodes: bool = False, read: bool = False, progress: bool = False
) -> None:
    """Raise `StoreError` naming the problem if ``path`` is not a consistent episode store.

    Checks the layout and that every chunk holding committed frames of `NEVER_ZERO_KEYS`
    exists (zarr reads a deleted chunk back as zeros, which would train a policy on zero
    actions; it also never writes a chunk that is all zeros, so other keys, such as a
    bruise fraction that stayed 0, cannot be checked this way); with ``read``, also
    decodes every committed chunk (a truncated chunk fails only there).
    A trailing half-written episode (left by a crash) is not an error: readers ignore it
    and the next writer truncates it.
    """
    path = Path(path)
    root = _read_group(path, "r")
    schema, ends, _ = _check_layout(root, path)
    if require_episodes and ends.size == 0:
        raise StoreError(f"{path}: the store has no episodes")
    n_frames = int(ends[-1]) if ends.size else 0
    arrays = {key: root[f"data/{key}"] for key in schema}
    for key in NEVER_ZERO_KEYS:
        array = arrays[key]
        needed = -(-n_frames // array.chunks[0])
        if array.nchunks_initialized < needed:
            raise StoreError(
                f"{path}: data/{key} is missing {needed - array.nchunks_initialized} of the "
                f"{needed} chunks that hold its {n_frames} committed frames (deleted files?)"
            )
    if not read:
        return
    total = sum(-(-n_frames // a.chunks[0]) for a in arrays.values())
    with tqdm(total=total, desc="validate", unit="chunk", disable=not progress) as bar:
        for key, array in arrays.items():
            step = array.chunks[0] * max(1, 256 // array.chunks[0])
            for start in range(0, n_frames, step):
                try:
                    array[start : min(start + step, n_frames)]
                except Exception as error:  # any codec's error: the chunk is damaged
                    raise StoreError(
                        f"{path}: data/{key} frames {start}-{min(start + step, n_frames) - 1} "
                        f"cannot be read ({type(error).__name__}: {error})"
                    ) from error
                bar.update(-(-(min(start + step, n_frames) - start) // array.chunks[0]))


def store_info(path: str | Path) -> dict[str, Any]:
    """Summary of a store: episodes, frames, schema, size on disk, attributes, success."""
    store = EpisodeStore.open(path, mode="r")
    lengths = np.diff(store.episode_ends, prepend=0)
    uncommitted = max(store.array(k).shape[0] for k in store.keys) - store.n_frames
    files = [p for p in store.path.rglob("*") if p.is_file()]
    success = store.episode_success
    return {
        "path": str(store.path),
        "episodes": store.n_episodes,
        "frames": store.n_frames,
        "episode_length": {
            "min": int(lengths.min()) if lengths.size else 0,
            "mean": float(lengths.mean()) if lengths.size else 0.0,
            "max": int(lengths.max()) if lengths.size else 0,
        },
        "keys": {k: spec.to_json() for k, spec in store.schema.items()},
        "bytes_on_disk": sum(p.stat().st_size for p in files),
        "success_rate": float(success.mean()) if success.size else math.nan,
        "uncommitted_frames": int(uncommitted),
        "attrs": store.attrs,
    }


def merge_stores(inputs: Sequence[str | Path], out: str | Path, *, overwrite: bool = False) -> int:
    """Copy every episode of ``inputs`` (in order) into a new store ``out``; return E.

    The inputs must agree on format version, schema (keys, dtypes, image sizes) and
    control rate. The merged store is built beside ``out`` and moved into place only when
    complete, so an interrupted merge leaves ``out`` (new or, with ``overwrite``, old)
    untouched. ``overwrite`` replaces only an episode store that no writer has open: a
    mistyped output must not delete a folder of other files, nor a store being recorded.
    """
    if not inputs:
        raise ValueError("merge_stores needs at least one input store")
    out = Path(out)
    if any(Path(p).resolve() == out.resolve() for p in inputs):
        raise ValueError(f"the merge output {out} is also one of its inputs; choose a new path")
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass --overwrite (overwrite=True) to replace it")
    if out.exists():
        try:
            EpisodeStore.open(out, mode="r")
        except StoreError as error:
            raise StoreError(
                f"--overwrite replaces only an episode store, and {error} (nothing was changed)"
            ) from error
        os.close(_acquire_lock(out))
    stores = [EpisodeStore.open(p, mode="r") for p in inputs]
    first = stores[0]
    for other in stores[1:]:
        _check_compatible(first, other)
    config = StoreConfig.from_attrs(first.attrs)
    fruits = {s.attrs["fruit"] for s in stores}
    sizes = sorted({size for s in stores for size in s.attrs["sizes"]})
    sources = {s.attrs["source"] for s in stores}
    config = StoreConfig(
        image_size=config.image_size,
        tactile_size=config.tactile_size,
        control_hz=config.control_hz,
        source=sources.pop() if len(sources) == 1 else config.source,
        fruit=fruits.pop() if len(fruits) == 1 else None,
        sizes=tuple(sizes),
        extra_keys=config.extra_keys,
        attrs={**config.attrs, "merged_from": [str(s.path) for s in stores]},
    )
    building = out.with_name(f".{out.name}.merging-{os.getpid()}")
    try:
        with EpisodeStore.create(building, config, overwrite=True) as merged:
            copied = [k for k in first.keys if k not in COMPUTED_KEYS]
            for store in stores:
                for i in range(store.n_episodes):
                    info = store.episode_info(i)
                    info.setdefault("source_store", str(store.path))
                    merged.append_episode(store.get_episode(i, copied), store.references(i), info)
            n_episodes = merged.n_episodes
        if out.exists():
            os.close(_acquire_lock(out))  # a writer may have opened it while the merge ran
    except BaseException:
        shutil.rmtree(building, ignore_errors=True)
        raise
    replace_folder(building, out)
    return n_episodes


def _check_compatible(a: EpisodeStore, b: EpisodeStore) -> None:
    if a.attrs["format_version"] != b.attrs["format_version"]:
        raise StoreError(
            f"cannot merge: format_version {a.attrs['format_version']} ({a.path}) vs "
            f"{b.attrs['format_version']} ({b.path})"
        )
    if set(a.schema) != set(b.schema):
        raise StoreError(
            f"cannot merge: keys differ: {sorted(set(a.schema) ^ set(b.schema))} "
            f"are in only one of {a.path}, {b.path}"
        )
    for key, spec in a.schema.items():
        other = b.schema[key]
        if spec != other:
            what = "image size" if key in IMAGE_KEYS else "dtype/shape"
            raise StoreError(
                f"cannot merge: key {key!r} {what} differs: {spec.dtype} {spec.shape} "
                f"({a.path}) vs {other.dtype} {other.shape} ({b.path})"
            )
    if a.attrs["control_hz"] != b.attrs["control_hz"]:
        raise StoreError(
            f"cannot merge: control_hz {a.attrs['control_hz']} ({a.path}) vs "
            f"{b.attrs['control_hz']} ({b.path})"
        )
