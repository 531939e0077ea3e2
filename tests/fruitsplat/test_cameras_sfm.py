"""Cameras (transforms.json, OpenGL <-> OpenCV) and structure-from-motion on a sim scan."""

import json
import logging
import time

import numpy as np
import pytest
from PIL import Image

from dexfruit.fruitsplat.cameras import Camera, read_transforms, write_transforms
from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.sfm import WINDOW, _write_circular_pairs, estimate_poses
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit

log = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    """60 frames (6 degrees apart: SfM needs the overlap) at 96 px."""
    out = tmp_path_factory.mktemp("scan")
    truth = scan_fruit(
        "strawberry", "large", 4, out, config=ScanConfig(frames=60, image_size=96), progress=False
    )
    return out, truth


def _project(cam: Camera, points: np.ndarray) -> np.ndarray:
    """(N, 3) world points -> (N, 2) pixels through K @ viewmat (OpenCV axes)."""
    homo = np.c_[points, np.ones(len(points))] @ cam.viewmat().T
    assert np.all(homo[:, 2] > 0), "points behind the camera"
    uv = homo[:, :3] @ cam.K.T
    return uv[:, :2] / uv[:, 2:]


def _mask(scan_dir, cam: Camera) -> np.ndarray:
    number = cam.name.removeprefix("frame_")
    return np.asarray(Image.open(scan_dir / "masks" / f"fruit_{number}.png")) > 0


def _inside(mask: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    u, v = np.floor(uv).astype(int).T
    ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    out = np.zeros(len(uv), bool)
    out[ok] = mask[v[ok], u[ok]]
    return out


def test_transforms_project_the_fruit_onto_its_masks(scan):
    out, truth = scan
    cameras = read_transforms(out / "transforms.json")
    assert len(cameras) == 60 and cameras[0].name == "frame_00000"
    length, width = truth["fruit"]["length"], truth["fruit"]["width"]
    for cam in cameras:
        mask = _mask(out, cam)
        centre = _project(cam, np.zeros((1, 3)))[0]
        assert np.linalg.norm(centre - [cam.width / 2, cam.height / 2]) < 1.0
        ys, xs = np.nonzero(mask)
        assert np.linalg.norm(centre - [xs.mean(), ys.mean()]) < 0.1 * cam.width
        # Points beside the centre, along the camera's right and up axes (OpenGL x, y):
        # close ones land on the fruit, right of / above the centre; far ones miss it.
        right, up = cam.c2w[:3, 0], cam.c2w[:3, 1]
        near = _project(cam, np.array([0.2 * width * right, 0.2 * width * up]))
        assert near[0, 0] > centre[0] + 1 and near[1, 1] < centre[1] - 1
        assert _inside(mask, near).all()
        far = _project(cam, np.array([0.75 * length * right, -0.75 * length * right]))
        assert not _inside(mask, far).any()


def test_viewmat_is_opencv_world_to_camera():
    c2w = np.eye(4)
    c2w[:3, 3] = [0.0, 0.0, 2.0]  # OpenGL: looking down -z, at the origin
    cam = Camera("a", None, np.eye(3), 10, 10, c2w)
    np.testing.assert_allclose(cam.viewmat() @ [0, 0, 0, 1], [0, 0, 2, 1])  # z forward
    np.testing.assert_allclose(cam.viewmat() @ [0, 1, 0, 1], [0, -1, 2, 1])  # y down


def test_transforms_round_trip_and_per_frame_intrinsics(scan, tmp_path):
    out, _ = scan
    cameras = read_transforms(out / "transforms.json")[:5]
    write_transforms(out / "copy.json", cameras, extra={"note": "test"})
    written = json.loads((out / "copy.json").read_text())
    assert written["note"] == "test" and written["frames"][0]["file_path"] == (
        "images/frame_00000.png"
    )
    again = read_transforms(out / "copy.json")
    for a, b in zip(cameras, again, strict=True):
        assert (a.name, a.image_path, a.width, a.height) == (
            b.name,
            b.image_path,
            b.width,
            b.height,
        )
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.c2w, b.c2w)
    cameras[1].K = cameras[1].K * [[0.5], [0.5], [1.0]]  # a second camera: per-frame intrinsics
    write_transforms(out / "copy.json", cameras)
    again = read_transforms(out / "copy.json")
    assert "fl_x" in json.loads((out / "copy.json").read_text())["frames"][0]
    np.testing.assert_allclose(again[1].K, cameras[1].K)


def test_transforms_errors_say_what_is_wrong(scan, tmp_path):
    out, _ = scan
    with pytest.raises(FruitSplatError, match="no transforms file"):
        read_transforms(tmp_path / "missing.json")
    data = json.loads((out / "transforms.json").read_text())
    bad = tmp_path / "t.json"
    bad.write_text(json.dumps({k: v for k, v in data.items() if k != "fl_x"}))
    with pytest.raises(FruitSplatError, match="lacks fl_x"):
        read_transforms(bad)
    bad.write_text(json.dumps(data))  # file paths now relative to tmp_path: no images there
    with pytest.raises(FruitSplatError, match="60 of 60 images"):
        read_transforms(bad)
    data["frames"][2]["transform_matrix"][0][3] = float("nan")  # json writes NaN as NaN
    bad.write_text(json.dumps(data))
    with pytest.raises(FruitSplatError, match="frame 2 .*frame_00002.png.*NaN"):
        read_transforms(bad)


def _umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) minimising |s R src + t - dst|^2 (Umeyama 1991)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rot = u @ d @ vt
    scale = np.trace(np.diag(sig) @ d) / (a**2).sum(1).mean()
    return scale, rot, mu_d - scale * rot @ mu_s


def test_sfm_recovers_the_orbit_up_to_similarity(scan, tmp_path):
    """A 192-degree arc of the orbit (32 frames: matched in the circular window, as longer
    captures are); GT fruit masks as SfM masks, as a plain
    backdrop gives SfM nothing to track. (60 frames at 160 px: ~50 s, all registered.)"""
    out, truth = scan
    known = read_transforms(out / "transforms.json")[:32]
    masks = [out / "masks" / f"fruit_{c.name.removeprefix('frame_')}.png" for c in known]
    started = time.perf_counter()
    result = estimate_poses(
        [c.image_path for c in known], tmp_path / "sfm", masks=masks, progress=False
    )
    log.info("SfM on 32 frames at 96 px: %.1f s", time.perf_counter() - started)
    assert (result.n_images, result.n_registered) == (32, len(result.cameras))
    assert result.n_registered >= 29
    by_name = {c.name: c for c in known}
    assert all(c.image_path == by_name[c.name].image_path for c in result.cameras)
    estimated = np.array([c.c2w[:3, 3] for c in result.cameras])
    true = np.array([by_name[c.name].c2w[:3, 3] for c in result.cameras])
    scale, rot, shift = _umeyama(estimated, true)
    residual = np.linalg.norm(scale * estimated @ rot.T + shift - true, axis=1)
    radius = np.linalg.norm(true, axis=1).mean()
    assert residual.mean() < 0.05 * radius and residual.max() < 0.12 * radius
    # The orientations agree too (viewing directions after the rotation).
    for cam in result.cameras:
        forward = rot @ -cam.c2w[:3, 2]
        assert forward @ -by_name[cam.name].c2w[:3, 2] > 0.99
    # The sparse points lie on the fruit, the intrinsics near the truth.
    points = scale * result.points @ rot.T + shift
    assert len(points) > 100 and result.colors.dtype == np.uint8
    assert np.median(np.linalg.norm(points, axis=1)) < 0.6 * truth["fruit"]["length"]
    focal = result.cameras[0].K[0, 0]
    assert abs(focal / known[0].K[0, 0] - 1) < 0.3
    assert (result.cameras[0].width, result.cameras[0].height) == (96, 96)


def test_sfm_is_reproducible(scan, tmp_path):
    """A second run gives the same poses bit for bit (threaded feature extraction numbered
    the images in finishing order, which moved a camera by 6 % of the orbit radius); 12
    frames of the orbit, as the nondeterminism would show on any number."""
    out, _ = scan
    known = read_transforms(out / "transforms.json")[:12]
    masks = [out / "masks" / f"fruit_{c.name.removeprefix('frame_')}.png" for c in known]
    first, again = (
        estimate_poses([c.image_path for c in known], tmp_path / name, masks=masks, progress=False)
        for name in ("sfm", "sfm-again")
    )
    assert first.n_registered >= 10
    assert [c.name for c in again.cameras] == [c.name for c in first.cameras]
    np.testing.assert_array_equal([c.c2w for c in again.cameras], [c.c2w for c in first.cameras])
    np.testing.assert_array_equal(again.points, first.points)


def test_circular_pairs_close_the_loop(tmp_path):
    names = [f"{i}.png" for i in range(40)]
    lines = _write_circular_pairs(names, tmp_path / "pairs.txt").read_text().splitlines()
    pairs = {tuple(line.split()) for line in lines}
    assert len(pairs) == len(lines) == 40 * WINDOW
    assert ("0.png", "39.png") in pairs and ("0.png", f"{WINDOW}.png") in pairs
    assert ("0.png", f"{WINDOW + 1}.png") not in pairs


def test_sfm_on_textureless_frames_says_what_to_try(tmp_path):
    folder = tmp_path / "grey"
    folder.mkdir()
    paths = []
    for i in range(10):
        paths.append(folder / f"{i}.png")
        Image.fromarray(np.full((64, 64, 3), 200, np.uint8)).save(paths[-1])
    with pytest.raises(FruitSplatError, match="0 of 10 frames registered; try: more frames"):
        estimate_poses(paths, tmp_path / "sfm", progress=False)
