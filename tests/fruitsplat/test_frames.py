"""Frame extraction: videos and image folders -> sharp, evenly spaced PNG frames."""

import cv2
import numpy as np
import pytest
from PIL import Image

from dexfruit.fruitsplat.errors import FruitSplatError
from dexfruit.fruitsplat.frames import extract_frames, load_image, sharpness
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.scan import scan_fruit


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan")
    scan_fruit(
        "strawberry", "medium", 1, out, config=ScanConfig(frames=24, image_size=64), progress=False
    )
    return out


def _textured(rng: np.random.Generator, size=(48, 64)) -> np.ndarray:
    return rng.integers(0, 256, (*size, 3), dtype=np.uint8)


def test_video_frames_are_evenly_sampled_and_downscaled(scan, tmp_path):
    paths = extract_frames(scan / "video.mp4", tmp_path / "frames", 12, max_size=48, progress=False)
    assert [p.name for p in paths] == [f"frame_{i:05d}.png" for i in range(12)]
    assert sorted(tmp_path.iterdir()) == [tmp_path / "frames"]  # no temp folder left behind
    image = load_image(paths[0])
    assert image.shape == (48, 48, 3) and image.dtype == np.uint8
    # The first frame is the video's first: close to the rendered PNG (H.264 is lossy).
    first = cv2.resize(load_image(scan / "images" / "frame_00000.png"), (48, 48), cv2.INTER_AREA)
    assert np.abs(image.astype(int) - first).mean() < 6


def test_folder_frames_keep_order_and_aspect(scan, tmp_path):
    paths = extract_frames(scan / "images", tmp_path / "out", 8, blur_drop=0.0, progress=False)
    assert len(paths) == 8
    originals = sorted((scan / "images").glob("*.png"))
    expected = [originals[i] for i in np.round(np.linspace(0, 23, 8)).astype(int)]
    for path, original in zip(paths, expected, strict=True):
        np.testing.assert_array_equal(load_image(path), load_image(original))


def test_blurriest_frames_are_dropped(tmp_path):
    rng = np.random.default_rng(0)
    folder = tmp_path / "shots"
    folder.mkdir()
    blurred = {4, 13, 25}
    for i in range(30):
        image = _textured(rng)
        if i in blurred:
            image = cv2.GaussianBlur(image, (0, 0), 3)
        Image.fromarray(image).save(folder / f"img_{i:03d}.jpg", quality=95)
    paths = extract_frames(folder, tmp_path / "frames", 20, blur_drop=0.1, progress=False)
    assert len(paths) == 20
    scores = [sharpness(load_image(p)) for p in paths]
    blur_score = sharpness(cv2.GaussianBlur(_textured(rng), (0, 0), 3))
    assert min(scores) > 10 * blur_score


def test_load_image_drops_alpha(tmp_path):
    rgba = np.zeros((5, 7, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 200, 10
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    image = load_image(tmp_path / "a.png")
    assert image.shape == (5, 7, 3) and image[0, 0, 0] == 200


def _expect_error(source, out, match):
    with pytest.raises(FruitSplatError, match=match):
        extract_frames(source, out, 10, progress=False)


def test_bad_sources_fail_clearly_and_leave_the_old_frames(scan, tmp_path):
    out = tmp_path / "frames"
    out.mkdir()
    (out / "keep.txt").write_text("earlier run")
    _expect_error(tmp_path / "nope.mp4", out, "does not exist")
    noise = tmp_path / "noise.mp4"
    noise.write_bytes(np.random.default_rng(1).bytes(20000))
    _expect_error(noise, out, "cannot read video")
    truncated = tmp_path / "truncated.mp4"
    truncated.write_bytes((scan / "video.mp4").read_bytes()[:3000])
    _expect_error(truncated, out, "corrupt or truncated")
    empty = tmp_path / "empty"
    empty.mkdir()
    _expect_error(empty, out, "no images")
    (empty / "broken.png").write_bytes(b"not a png")
    _expect_error(empty, out, "cannot read image")
    _expect_error(out, out, "is the source folder")
    (tmp_path / "notes.txt").write_text("x")
    _expect_error(tmp_path / "notes.txt", out, "neither a folder nor a video")
    assert (out / "keep.txt").read_text() == "earlier run"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".frames-")]


def test_mixed_sizes_and_too_few_frames_are_refused(tmp_path):
    rng = np.random.default_rng(2)
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    for i in range(10):
        Image.fromarray(_textured(rng, (48, 64) if i % 3 else (32, 40))).save(mixed / f"{i}.png")
    _expect_error(mixed, tmp_path / "a", r"mixed sizes \(40x32, 64x48\)")
    few = tmp_path / "few"
    few.mkdir()
    for i in range(5):
        Image.fromarray(_textured(rng)).save(few / f"{i}.png")
    _expect_error(few, tmp_path / "b", "only 5 usable frames")
