"""HDF5 import of the paper's recordings, on files written here in exactly their layout."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from dexfruit.data.config import HDF5ImportConfig
from dexfruit.data.hdf5_import import (
    HDF5ImportError,
    episode_files,
    gripper_to_unit,
    import_hdf5,
)
from dexfruit.data.store import EpisodeStore, validate_store
from dexfruit.images import resize_square
from dexfruit.rotations import quat_to_matrix, rot6d_to_matrix
from dexfruit.tactile import tactile_energy

WRIST_HW, TACTILE_HW, SIZE = (18, 32), (9, 16), 8


def write_recording(
    path: Path, length: int, seed: int, gripper: np.ndarray | None = None, drop: str = ""
) -> dict[str, np.ndarray]:
    """One ``episode_{n}.hdf5`` as the paper's recorder writes it; returns its contents."""
    rng = np.random.default_rng(seed)
    quat = rng.normal(size=(length, 4))  # unnormalised, either sign: the importer copes
    xyz = rng.uniform(-0.5, 0.5, (length, 3))
    content = {
        "pose": np.concatenate([xyz, quat], axis=1),
        "gripper": rng.uniform(0, 850, length) if gripper is None else gripper,
        "rs_wrist_rgb": rng.integers(0, 256, (length, 3, *WRIST_HW), dtype=np.uint8),
        "dt_left": rng.integers(0, 256, (length, 3, *TACTILE_HW), dtype=np.uint8),
        "dt_right": rng.integers(0, 256, (length, 3, *TACTILE_HW), dtype=np.uint8),
    }
    content["dt_left_diff"] = np.zeros_like(content["dt_left"])
    content["dt_right_diff"] = np.zeros_like(content["dt_right"])
    with h5py.File(path, "w") as f:
        for key, value in content.items():
            if key == drop:
                continue
            images = value.ndim == 4
            f.create_dataset(key, data=value, compression="lzf" if images else None)
    return content


def as_stored(frames: np.ndarray) -> np.ndarray:
    return resize_square(frames.transpose(0, 2, 3, 1), SIZE)


@pytest.fixture
def recordings(tmp_path: Path) -> tuple[Path, dict[int, dict[str, np.ndarray]]]:
    directory = tmp_path / "rec"
    directory.mkdir()
    contents = {n: write_recording(directory / f"episode_{n}.hdf5", 4 + n, n) for n in (10, 2, 1)}
    (directory / "notes.txt").write_text("not a recording")
    return directory, contents


def test_import_converts_pose_actions_images(recordings, tmp_path: Path) -> None:
    directory, contents = recordings
    config = HDF5ImportConfig(size=SIZE, fruit="strawberry", size_class="small")
    summary = import_hdf5(directory, tmp_path / "s.zarr", config, progress=False)
    assert summary["imported"] == 3 and summary["gripper_units"] == {"xarm": 3}
    store = EpisodeStore.open(tmp_path / "s.zarr")
    validate_store(store.path, require_episodes=True)
    assert store.attrs["source"] == "hdf5-import" and store.attrs["control_hz"] == 30.0
    assert [store.episode_info(i)["source_file"] for i in range(3)] == [
        "episode_1.hdf5",
        "episode_2.hdf5",
        "episode_10.hdf5",
    ]
    for i, n in enumerate((1, 2, 10)):
        raw, episode = contents[n], store.get_episode(i)
        pose = episode["pose"]
        np.testing.assert_allclose(pose[:, :3], raw["pose"][:, :3], atol=1e-6)
        np.testing.assert_allclose(
            rot6d_to_matrix(pose[:, 3:9]), quat_to_matrix(raw["pose"][:, 3:]), atol=1e-5
        )
        np.testing.assert_allclose(pose[:, 9], 1 - raw["gripper"] / 850, atol=1e-6)
        np.testing.assert_array_equal(episode["action"][:-1], pose[1:])  # next commanded pose
        np.testing.assert_array_equal(episode["action"][-1], pose[-1])
        np.testing.assert_array_equal(episode["wrist_rgb"], as_stored(raw["rs_wrist_rgb"]))
        left = as_stored(raw["dt_left"])
        np.testing.assert_array_equal(episode["tactile_left"], left)
        np.testing.assert_array_equal(store.references(i)["tactile_left"], left[0])
        expected = [tactile_energy(frame, left[0]) for frame in left]
        np.testing.assert_allclose(episode["contact_energy"][:, 0], expected, rtol=1e-6)
        assert episode["contact_energy"][0, 0] == 0  # the reference is the first frame
        info = store.episode_info(i)
        assert info["fruit"] == "strawberry" and info["episode_number"] == n
        assert store.episode_success[i]


def test_subsampling_keeps_every_third_step(tmp_path: Path) -> None:
    directory = tmp_path / "rec"
    directory.mkdir()
    raw = write_recording(directory / "episode_0.hdf5", 10, 0)
    config = HDF5ImportConfig(size=SIZE, every=3)
    import_hdf5(directory, tmp_path / "s.zarr", config, progress=False)
    store = EpisodeStore.open(tmp_path / "s.zarr")
    episode = store.get_episode(0)
    kept = [0, 3, 6, 9]
    assert store.n_frames == 4 and store.attrs["control_hz"] == 10.0
    np.testing.assert_allclose(episode["pose"][:, :3], raw["pose"][kept, :3], atol=1e-6)
    np.testing.assert_array_equal(episode["action"][:-1], episode["pose"][1:])
    np.testing.assert_array_equal(episode["tactile_right"], as_stored(raw["dt_right"][kept]))
    assert store.episode_info(0)["source_steps"] == 10


def test_gripper_units() -> None:
    xarm = np.array([850.0, 425.0, 0.0])
    np.testing.assert_allclose(gripper_to_unit(xarm, "auto")[0], [0.0, 0.5, 1.0])
    assert gripper_to_unit(xarm, "auto")[1] == "xarm"
    unit = np.array([0.0, 0.25, 1.0])
    assert gripper_to_unit(unit, "auto") == (pytest.approx(unit), "unit")
    # explicit units win over detection: 1.0 xArm units is a nearly open gripper
    np.testing.assert_allclose(gripper_to_unit(unit, "xarm")[0], 1 - unit / 850)
    with pytest.raises(ValueError, match="gripper_units"):
        gripper_to_unit(unit, "mm")


def test_unit_gripper_file(tmp_path: Path) -> None:
    directory = tmp_path / "rec"
    directory.mkdir()
    gripper = np.linspace(0, 1, 5)
    write_recording(directory / "episode_0.hdf5", 5, 0, gripper=gripper)
    summary = import_hdf5(
        directory, tmp_path / "s.zarr", HDF5ImportConfig(size=SIZE), progress=False
    )
    assert summary["gripper_units"] == {"unit": 1}
    pose = EpisodeStore.open(tmp_path / "s.zarr").get_episode(0)["pose"]
    np.testing.assert_allclose(pose[:, 9], gripper, atol=1e-6)


def test_episode_order_is_numeric(recordings) -> None:
    directory, _ = recordings
    assert [p.name for p in episode_files(directory)] == [
        "episode_1.hdf5",
        "episode_2.hdf5",
        "episode_10.hdf5",
    ]


def test_broken_files_raise_and_leave_no_partial_episode(recordings, tmp_path: Path) -> None:
    directory, _ = recordings
    out, config = tmp_path / "s.zarr", HDF5ImportConfig(size=SIZE)
    write_recording(directory / "episode_11.hdf5", 5, 11, drop="dt_right")
    with pytest.raises(HDF5ImportError, match=r"episode_11\.hdf5: missing key 'dt_right'"):
        import_hdf5(directory, out, config, progress=False)
    store = EpisodeStore.open(out)
    assert store.n_episodes == 3  # the files before it were committed, nothing after
    assert store.n_frames == store.array("wrist_rgb").shape[0]

    path = directory / "episode_11.hdf5"
    write_recording(path, 5, 11)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # truncated copy
    with pytest.raises(HDF5ImportError, match=r"episode_11\.hdf5: unreadable or corrupt"):
        import_hdf5(directory, out, config, progress=False)

    with h5py.File(path, "w") as f:
        f["pose"] = np.zeros((3, 7))
    with pytest.raises(HDF5ImportError, match="zero quaternion|key 'gripper'"):
        import_hdf5(directory, out, config, progress=False)

    write_recording(path, 5, 11)  # repaired: re-running resumes and skips the imported files
    summary = import_hdf5(directory, out, config, progress=False)
    assert summary["imported"] == 1 and summary["skipped"] == 3 and summary["episodes"] == 4
    with pytest.raises(ValueError, match="imported with"):
        import_hdf5(directory, out, HDF5ImportConfig(size=SIZE, every=3), progress=False)


def test_length_mismatch_names_the_key(tmp_path: Path) -> None:
    directory = tmp_path / "rec"
    directory.mkdir()
    path = directory / "episode_0.hdf5"
    write_recording(path, 5, 0)
    with h5py.File(path, "a") as f:
        del f["dt_left"]
        f.create_dataset("dt_left", data=np.zeros((4, 3, *TACTILE_HW), np.uint8))
    with pytest.raises(HDF5ImportError, match=r"key 'dt_left' is uint8 \(4, 3, 9, 16\)"):
        import_hdf5(directory, tmp_path / "s.zarr", HDF5ImportConfig(size=SIZE), progress=False)
