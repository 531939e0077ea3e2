"""The cameras through real OpenCV on a video file and an image sequence written here: order,
RGB, staleness, errors, the DenseTact reference; the RealSense's clear failures."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from dexfruit.robot.cameras import (
    CameraError,
    DenseTactCamera,
    OpenCVCamera,
    RealSenseCamera,
    make_camera,
)
from dexfruit.robot.interface import Camera, StaleFrameError

SIDE = 32
FRAMES = 6
STEP = 40  # green level per frame number: frame i has green 40 i


class Clock:
    """A clock the test moves by hand: staleness without sleeping."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _frame(i: int) -> np.ndarray:
    """Frame i in BGR as OpenCV writes it: red 200 (so RGB order shows), green = 40 i."""
    bgr = np.zeros((SIDE, SIDE, 3), np.uint8)
    bgr[..., 1], bgr[..., 2] = STEP * i, 200
    return bgr


def _number(image: np.ndarray) -> int:
    return round(float(image[..., 1].mean()) / STEP)


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("video") / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 50.0, (SIDE, SIDE))
    assert writer.isOpened()
    for i in range(FRAMES):
        writer.write(_frame(i))
    writer.release()
    return path


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> str:
    folder = tmp_path_factory.mktemp("sequence")
    for i in range(FRAMES):
        cv2.imwrite(str(folder / f"frame_{i:03d}.png"), _frame(i))
    return str(folder / "frame_%03d.png")


def _read_all(camera: OpenCVCamera) -> list[np.ndarray]:
    images = []
    with camera:
        while True:
            try:
                images.append(camera.read().image)
            except CameraError as error:
                assert "ended" in str(error)
                return images


@pytest.mark.parametrize("source", ["video", "sequence"])
def test_a_file_replays_in_order_as_rgb_and_ends_clearly(source: str, request) -> None:
    camera = OpenCVCamera(str(request.getfixturevalue(source)), fps=200.0)
    assert isinstance(camera, Camera)
    images = _read_all(camera)
    numbers = [_number(image) for image in images]
    assert numbers == sorted(set(numbers)) and numbers[-1] == FRAMES - 1  # newer each time
    for image in images:
        assert image.shape == (SIDE, SIDE, 3) and image.dtype == np.uint8
        assert abs(int(image[..., 0].mean()) - 200) < 8 and image[..., 2].mean() < 8  # RGB
    assert not camera.is_connected


def test_a_looping_replay_starts_again(sequence: str) -> None:
    with OpenCVCamera(sequence, fps=200.0, loop=True) as camera:
        numbers = [_number(camera.read().image) for _ in range(3 * FRAMES)]
    assert any(b < a for a, b in zip(numbers, numbers[1:], strict=False))


def test_read_latest_refuses_a_frame_older_than_max_age(sequence: str) -> None:
    clock = Clock()
    camera = OpenCVCamera(sequence, fps=200.0, clock=clock)
    with camera:
        while True:  # to the end, so no newer frame arrives while the clock moves
            try:
                camera.read()
            except CameraError:
                break
        newest = camera.read_latest(max_age=0.1)
        assert newest.stamp == 100.0 and _number(newest.image) == FRAMES - 1
        clock.now += 0.3
        with pytest.raises(StaleFrameError, match="300 ms old"):
            camera.read_latest(max_age=0.25)
        assert camera.read_latest(max_age=0.5) is newest


def test_a_missing_file_or_device_fails_clearly(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="no such video file"):
        OpenCVCamera(str(tmp_path / "missing.mp4")).connect()
    with pytest.raises(CameraError, match="no such device /dev/video97"):
        OpenCVCamera("/dev/video97").connect()
    with pytest.raises(CameraError, match="cannot open"):
        OpenCVCamera(str(tmp_path / "none_%03d.png")).connect()
    with pytest.raises(CameraError, match="not connected"):
        OpenCVCamera(str(tmp_path / "missing.mp4")).read()
    (tmp_path / "junk.mp4").write_bytes(b"not a video")
    with pytest.raises(CameraError, match="cannot open"):
        OpenCVCamera(str(tmp_path / "junk.mp4")).connect()


def test_a_file_of_another_size_is_refused(sequence: str) -> None:
    with pytest.raises(CameraError, match="gives 32x32 frames, not 64x48"):
        OpenCVCamera(sequence, width=64, height=48).connect()


def test_the_densetact_reference_is_the_median_and_drops_a_transient(tmp_path: Path) -> None:
    """Eight frames of the undeformed gel (grey 100, one pixel noisy per frame) with a
    bright blob in one: the reference is the gel without blob or noise."""
    for i in range(8):
        bgr = np.full((SIDE, SIDE, 3), 100, np.uint8)
        bgr[i, i] = 0
        if i == 3:
            bgr[10:20, 10:20] = 255
        cv2.imwrite(str(tmp_path / f"gel_{i}.png"), bgr)
    camera = DenseTactCamera(str(tmp_path / "gel_%d.png"), fps=200.0, loop=True, crop=24)
    with camera:
        reference = camera.capture_reference(5)
    assert camera.reference is reference
    assert reference.shape == (24, 24, 3) and reference.dtype == np.uint8
    assert np.all(reference == 100)


def test_a_crop_larger_than_the_frame_fails_at_connect(sequence: str) -> None:
    with pytest.raises(CameraError, match="larger than the 32x32 frame"):
        DenseTactCamera(sequence, crop=40).connect()


def test_realsense_without_pyrealsense2_says_how_to_install(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as if absent
    with pytest.raises(ImportError, match=r"pip install 'dexfruit\[hardware\]'"):
        RealSenseCamera().connect()


def test_realsense_without_a_device_fails_clearly() -> None:
    pytest.importorskip("pyrealsense2")
    with pytest.raises(
        CameraError, match=r"RealSense SN123 is not connected \(RealSense cameras found: none"
    ):
        RealSenseCamera(serial="SN123").connect()


def test_make_camera_reads_every_spec_form() -> None:
    index = make_camera("0")
    assert type(index) is OpenCVCamera and index.source == 0 and not index.is_file
    assert make_camera("/dev/video2").source == "/dev/video2"
    replay = make_camera("session.mp4")
    assert type(replay) is OpenCVCamera and replay.is_file
    assert make_camera("realsense").serial is None
    assert make_camera("realsense:815412070").serial == "815412070"
    tactile = make_camera("densetact:/dev/video4")
    assert type(tactile) is DenseTactCamera and tactile.source == "/dev/video4"
    assert type(make_camera("4", tactile=True)) is DenseTactCamera
    with pytest.raises(ValueError, match="needs a source"):
        make_camera("densetact:")
