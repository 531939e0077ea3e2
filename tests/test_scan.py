"""Turntable scans: files in the nerfstudio layout and ground truth from the damage state."""

import json

import numpy as np
import pytest
from PIL import Image

from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit

SMALL = ScanConfig(frames=12, image_size=96)


@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    root = tmp_path_factory.mktemp("scans")
    fresh = scan_fruit(
        "strawberry", "large", 4, root / "fresh", grasps=0, config=SMALL, progress=False
    )
    bruised = scan_fruit(
        "strawberry", "large", 4, root / "bruised", grasps=3, config=SMALL, progress=False
    )
    return root, fresh, bruised


def test_scan_writes_the_nerfstudio_layout(scans):
    root, _, _ = scans
    out = root / "bruised"
    assert (out / "video.mp4").stat().st_size > 1000
    transforms = json.loads((out / "transforms.json").read_text())
    assert {"fl_x", "fl_y", "cx", "cy", "w", "h", "frames"} <= set(transforms)
    assert len(transforms["frames"]) == SMALL.frames
    for frame in transforms["frames"]:
        c2w = np.array(frame["transform_matrix"])
        rot = c2w[:3, :3]
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-6)
        # OpenGL camera: it looks along its -z axis, at the fruit in the origin.
        to_fruit = -c2w[:3, 3] / np.linalg.norm(c2w[:3, 3])
        assert np.dot(-rot[:, 2], to_fruit) > 0.999
        assert (out / frame["file_path"]).exists()


def test_fresh_fruit_has_no_bruise_in_truth_or_masks(scans):
    root, fresh, _ = scans
    assert fresh["bruised_surface_pct"] == 0.0
    for frame in fresh["frames"]:
        assert np.asarray(Image.open(root / "fresh" / frame["bruise_mask_path"])).max() == 0
        assert np.asarray(Image.open(root / "fresh" / frame["fruit_mask_path"])).mean() > 5


def test_damaging_grasps_raise_the_bruise_and_show_in_the_masks(scans):
    root, fresh, bruised = scans
    assert bruised["bruised_surface_pct"] > fresh["bruised_surface_pct"]
    visible = [f["visible_bruise_fraction"] for f in bruised["frames"]]
    assert max(visible) > 0.0
    for frame in bruised["frames"]:
        fruit = np.asarray(Image.open(root / "bruised" / frame["fruit_mask_path"])) > 0
        bruise = np.asarray(Image.open(root / "bruised" / frame["bruise_mask_path"])) > 0
        assert not np.any(bruise & ~fruit)  # bruises only ever on the fruit


def test_bruises_darken_the_rendered_fruit_where_the_mask_says(scans):
    root, _, bruised = scans
    frame = max(bruised["frames"], key=lambda f: f["visible_bruise_fraction"])
    image = np.asarray(Image.open(root / "bruised" / frame["file_path"])).astype(float)
    fruit = np.asarray(Image.open(root / "bruised" / frame["fruit_mask_path"])) > 0
    bruise = np.asarray(Image.open(root / "bruised" / frame["bruise_mask_path"])) > 0
    assert image[bruise].mean() < image[fruit & ~bruise].mean()


def test_poses_and_intrinsics_project_the_fruit_onto_its_mask(scans):
    """The transforms.json cameras reproduce the renders: projected surface points land
    on the fruit mask (the property FruitSplat's reconstruction depends on)."""
    from dexfruit.sim.catalogue import FruitInstance, load_catalogue
    from dexfruit.sim.fruit_geometry import generate_fruit

    root, _, bruised = scans
    transforms = json.loads((root / "bruised" / "transforms.json").read_text())
    spec = load_catalogue().fruit("strawberry")
    geometry = generate_fruit(spec, FruitInstance(**bruised["fruit"]))
    for frame, truth in zip(transforms["frames"], bruised["frames"], strict=True):
        c2w = np.array(frame["transform_matrix"])
        # Points facing the camera, away from the silhouette (where 96 px rounding rules).
        view = c2w[:3, 3] - geometry.patch_positions
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        points = geometry.patch_positions[np.sum(view * geometry.patch_normals, axis=1) > 0.5]
        cam = (points - c2w[:3, 3]) @ c2w[:3, :3]  # world -> camera (OpenGL)
        u = transforms["cx"] + transforms["fl_x"] * cam[:, 0] / -cam[:, 2]
        v = transforms["cy"] - transforms["fl_y"] * cam[:, 1] / -cam[:, 2]
        mask = np.asarray(Image.open(root / "bruised" / truth["fruit_mask_path"])) > 0
        inside = mask[np.clip(v.astype(int), 0, 95), np.clip(u.astype(int), 0, 95)]
        assert inside.mean() > 0.995
