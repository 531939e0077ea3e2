"""Cameras of the real robot behind the `Camera` protocol: any OpenCV source (a V4L2 device,
a video file or an image sequence), the DenseTact sensors (fixed exposure and white balance,
a reference frame per episode) and the Intel RealSense wrist camera.

Each camera captures in a background thread that keeps only the newest frame, stamped on
`time.monotonic`'s clock when it arrived (LeRobot's async read): `read_latest` never
blocks, so a 10 Hz control loop never waits on a camera, and the safety layer judges how
old the frame is. `read` waits for a frame newer than the last one it returned.

A file source is replayed at its own frame rate (or ``fps``), once or looping: that is how
the tests, and a replay of a recorded session, drive the same code as a live camera.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from dexfruit.robot.interface import Frame, StaleFrameError

logger = logging.getLogger(__name__)

READ_TIMEOUT = 2.0
"""Seconds `read` (and `connect`, for the first frame) waits before it gives up: ten
frames at the slowest camera rate we use, so only a stalled camera trips it."""
REPLAY_FPS = 30.0
"""Frame rate of a replayed image sequence, which records none, unless ``fps`` is given."""
REFERENCE_FRAMES = 5
"""Frames whose per-pixel median is a DenseTact reference: one odd frame (a flicker, a
speck of dust passing) cannot show in it."""
HARDWARE_HINT = "pip install 'dexfruit[hardware]'"

Clock = Callable[[], float]


class CameraError(RuntimeError):
    """A camera cannot be opened, or stopped delivering frames."""


class ThreadedCamera:
    """The capture thread shared by every camera: a subclass opens its device (`_open`),
    grabs one RGB frame at a time (`_grab`, None at the end of a file) and closes (`_close`);
    this class keeps the newest frame and serves `read` and `read_latest`."""

    def __init__(self, name: str, clock: Clock = time.monotonic, timeout: float = READ_TIMEOUT):
        self.name, self.clock, self.timeout = name, clock, timeout
        self._changed = threading.Condition()
        self._frame: Frame | None = None
        self._count = 0  # frames captured since connect
        self._returned = 0  # the count of the last frame `read` returned
        self._ended = False
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _open(self) -> None:
        raise NotImplementedError

    def _grab(self) -> np.ndarray | None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    @property
    def is_connected(self) -> bool:
        return self._thread is not None

    def connect(self) -> None:
        """Open the camera and wait for its first frame (errors surface here, not later)."""
        if self._thread is not None:
            return
        self._open()
        self._frame, self._count, self._returned = None, 0, 0
        self._ended, self._error = False, None
        self._stop.clear()
        self._thread = threading.Thread(target=self._capture, name=self.name, daemon=True)
        self._thread.start()
        with self._changed:
            if not self._changed.wait_for(lambda: self._count or self._done(), self.timeout):
                self.disconnect()
                raise CameraError(f"{self.name} delivered no frame within {self.timeout} s")
        if self._error is not None:
            error = self._error
            self.disconnect()
            raise CameraError(f"{self.name} failed: {error}") from error

    def _capture(self) -> None:
        try:
            while not self._stop.is_set():
                image = self._grab()
                with self._changed:
                    if image is None:
                        self._ended = True
                    else:
                        self._frame = Frame(image, self.clock())
                        self._count += 1
                    self._changed.notify_all()
                if image is None:
                    return
        except BaseException as error:  # handed to the reader, who reports it
            with self._changed:
                self._error = error
                self._changed.notify_all()

    def _done(self) -> bool:
        return self._ended or self._error is not None

    def read(self) -> Frame:
        """The next frame newer than the last one returned; waits up to ``timeout``."""
        if self._thread is None:
            raise CameraError(f"{self.name} is not connected; call connect() first")
        with self._changed:
            self._changed.wait_for(
                lambda: self._count > self._returned or self._done(), self.timeout
            )
            if self._count > self._returned:
                self._returned = self._count
                return self._frame
            if self._error is not None:
                raise CameraError(f"{self.name} failed: {self._error}") from self._error
            if self._ended:
                raise CameraError(f"{self.name} ended: the video has no more frames")
            raise CameraError(f"{self.name} delivered no new frame within {self.timeout} s")

    def read_latest(self, max_age: float) -> Frame:
        """The newest frame at once; `StaleFrameError` if it is older than ``max_age`` s."""
        with self._changed:
            frame, error = self._frame, self._error
        if error is not None:
            raise CameraError(f"{self.name} failed: {error}") from error
        if frame is None:
            raise StaleFrameError(f"{self.name} has no frame yet")
        age = self.clock() - frame.stamp
        if age > max_age:
            raise StaleFrameError(
                f"{self.name}'s newest frame is {age * 1000:.0f} ms old (limit "
                f"{max_age * 1000:.0f} ms)"
            )
        return frame

    def disconnect(self) -> None:
        """Stop the capture thread and close the device."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(self.timeout)
        self._thread = None
        self._close()

    def __enter__(self) -> ThreadedCamera:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()


def _is_device(source: int | str) -> bool:
    return isinstance(source, int) or str(source).startswith("/dev/")


class OpenCVCamera(ThreadedCamera):
    """A camera OpenCV reads: an int index or a /dev/video path (V4L2), or a video file or
    image-sequence pattern (``frame_%03d.png``) replayed at its frame rate, or ``fps``.

    ``width``, ``height`` and ``fps`` are asked of a device (connect fails if it does not
    give that size); a file's frames must already be that size. ``loop`` replays a file
    from the start when it ends; otherwise `read` raises `CameraError` after its last frame.
    Frames come out RGB.
    """

    def __init__(
        self,
        source: int | str,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        loop: bool = False,
        clock: Clock = time.monotonic,
        timeout: float = READ_TIMEOUT,
    ) -> None:
        super().__init__(f"camera {source}", clock, timeout)
        self.source, self.width, self.height, self.fps, self.loop = source, width, height, fps, loop
        self.is_file = not _is_device(source)
        self._capture_device: Any = None
        self._period, self._next_due = 0.0, 0.0

    def _open_capture(self) -> Any:
        if self.is_file:
            return cv2.VideoCapture(str(self.source))
        return cv2.VideoCapture(self.source, cv2.CAP_V4L2)

    def _open(self) -> None:
        source = self.source
        if self.is_file and "%" not in str(source) and not Path(source).is_file():
            raise CameraError(f"{self.name}: no such video file {source}")
        if isinstance(source, str) and not self.is_file and not Path(source).exists():
            raise CameraError(
                f"{self.name}: no such device {source} (is it plugged in? `v4l2-ctl "
                "--list-devices` lists the cameras)"
            )
        capture = self._open_capture()
        if not capture.isOpened():
            capture.release()
            what = "video file or image sequence" if self.is_file else "V4L2 camera"
            raise CameraError(f"{self.name}: OpenCV cannot open it as a {what}")
        if not self.is_file:
            for prop, value in (
                (cv2.CAP_PROP_FRAME_WIDTH, self.width),
                (cv2.CAP_PROP_FRAME_HEIGHT, self.height),
                (cv2.CAP_PROP_FPS, self.fps),
            ):
                if value is not None:
                    capture.set(prop, value)
        self._capture_device = capture
        self._configure(capture)
        got = (
            int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
            int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        )
        want = (self.width or got[0], self.height or got[1])
        if got != want:
            self._close()
            raise CameraError(
                f"{self.name} gives {got[0]}x{got[1]} frames, not {want[0]}x{want[1]}"
            )
        rate = self.fps or capture.get(cv2.CAP_PROP_FPS) or REPLAY_FPS
        self._period = 1.0 / rate
        self._next_due = time.monotonic()

    def _configure(self, capture: Any) -> None:
        """Device settings a subclass fixes after opening (the DenseTact's exposure)."""

    def _grab(self) -> np.ndarray | None:
        if self.is_file:  # pace a replay like the camera it stands for (real time)
            if self._stop.wait(max(0.0, self._next_due - time.monotonic())):
                return None
            self._next_due += self._period
        ok, image = self._capture_device.read()
        if not ok and self.is_file and self.loop:
            self._capture_device.release()
            self._capture_device = self._open_capture()
            ok, image = self._capture_device.read()
        if not ok:
            if self.is_file:
                return None
            raise CameraError("the device stopped delivering frames (unplugged?)")
        return self._process(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))

    def _process(self, image: np.ndarray) -> np.ndarray:
        """Each RGB frame as delivered (a subclass crops)."""
        return image

    def _close(self) -> None:
        if self._capture_device is not None:
            self._capture_device.release()
            self._capture_device = None


class DenseTactCamera(OpenCVCamera):
    """A DenseTact sensor over V4L2: exposure and white balance fixed (automatic exposure
    would brighten the gel as it is pressed and the difference image would show light, not
    contact), an optional centre crop to the sensor's circle, and `capture_reference`.

    ``exposure`` (V4L2 units, 100 us each) and ``white_balance`` (kelvin) default to the
    values the camera's automatic control had reached when it was opened, then held. They
    are not set on a file source (a recording keeps its own). The difference and contact
    energy are `dexfruit.tactile`'s, computed from these frames and the reference.
    """

    def __init__(
        self,
        source: int | str,
        exposure: float | None = None,
        white_balance: float | None = None,
        crop: int | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(source, **kwargs)
        self.name = f"DenseTact {source}"
        self.exposure, self.white_balance, self.crop = exposure, white_balance, crop
        self.reference: np.ndarray | None = None
        """The last `capture_reference`."""

    def _configure(self, capture: Any) -> None:
        if self.is_file:
            logger.info("%s: a file source, so exposure and white balance are not set", self.name)
            return
        exposure = self.exposure or capture.get(cv2.CAP_PROP_EXPOSURE)
        white_balance = self.white_balance or capture.get(cv2.CAP_PROP_WB_TEMPERATURE)
        for prop, value in (
            (cv2.CAP_PROP_AUTO_EXPOSURE, 1),  # V4L2: 1 = manual, 3 = automatic
            (cv2.CAP_PROP_EXPOSURE, exposure),
            (cv2.CAP_PROP_AUTO_WB, 0),
            (cv2.CAP_PROP_WB_TEMPERATURE, white_balance),
        ):
            if not capture.set(prop, value) or abs(capture.get(prop) - value) > 1e-6:
                logger.warning(
                    "%s: the driver did not take property %d = %s (it reads %s); check with "
                    "`v4l2-ctl -d %s --list-ctrls`",
                    self.name,
                    prop,
                    value,
                    capture.get(prop),
                    self.source,
                )

    def _process(self, image: np.ndarray) -> np.ndarray:
        if self.crop is None:
            return image
        height, width = image.shape[:2]
        if self.crop > min(height, width):
            raise CameraError(f"crop {self.crop} px is larger than the {width}x{height} frame")
        top, left = (height - self.crop) // 2, (width - self.crop) // 2
        return np.ascontiguousarray(image[top : top + self.crop, left : left + self.crop])

    def capture_reference(self, n: int = REFERENCE_FRAMES) -> np.ndarray:
        """The undeformed sensor: the per-pixel median of the next ``n`` frames. Taken at
        every episode's start (the robot adapter calls it), since the gel's look drifts
        with temperature and wear over a session."""
        if n < 1:
            raise ValueError(f"a reference needs at least one frame, got n={n}")
        frames = np.stack([self.read().image for _ in range(n)])
        self.reference = np.round(np.median(frames, axis=0)).astype(np.uint8)
        return self.reference


def _import_realsense() -> Any:
    try:
        import pyrealsense2
    except ImportError as error:
        raise ImportError(
            f"the RealSense camera needs pyrealsense2, which is not installed: {HARDWARE_HINT}"
        ) from error
    return pyrealsense2


class RealSenseCamera(ThreadedCamera):
    """The Intel RealSense wrist camera's colour stream (pyrealsense2, the `hardware`
    extra), RGB at ``width`` x ``height`` and ``fps``; ``serial`` picks one of several
    (``rs-enumerate-devices`` lists them)."""

    def __init__(
        self,
        serial: str | None = None,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        clock: Clock = time.monotonic,
        timeout: float = READ_TIMEOUT,
    ) -> None:
        super().__init__(f"RealSense {serial or '(first found)'}", clock, timeout)
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self._pipeline: Any = None

    def _open(self) -> None:
        rs = _import_realsense()
        found = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not found or (self.serial and self.serial not in found):
            raise CameraError(
                f"{self.name} is not connected (RealSense cameras found: "
                f"{', '.join(found) or 'none'}; `rs-enumerate-devices` lists them)"
            )
        config = rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        pipeline = rs.pipeline()
        try:
            pipeline.start(config)
        except RuntimeError as error:
            raise CameraError(
                f"{self.name} cannot start {self.width}x{self.height} at {self.fps} fps: {error} "
                "(is it on a USB 3 port? `rs-enumerate-devices` lists the cameras and modes)"
            ) from error
        self._pipeline = pipeline

    def _grab(self) -> np.ndarray:
        frames = self._pipeline.wait_for_frames(int(self.timeout * 1000))
        return np.asanyarray(frames.get_color_frame().get_data()).copy()

    def _close(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None


def make_camera(
    spec: str, *, tactile: bool = False, clock: Clock = time.monotonic
) -> ThreadedCamera:
    """The camera a command-line spec names, not yet connected:

    - ``"0"``: V4L2 device index 0; ``"/dev/video2"`` (or a udev name such as
      ``/dev/densetact-left``): that device;
    - ``"session.mp4"``, ``"frames/%04d.png"``: a file, replayed at its frame rate;
    - ``"realsense"``, ``"realsense:SERIAL"``: the (first, or that) RealSense;
    - ``"densetact:SOURCE"``: a `DenseTactCamera` on any of the OpenCV sources above.

    With ``tactile`` a plain OpenCV source is a `DenseTactCamera` too (the ``--tactile-*``
    options).
    """
    kind, _, rest = spec.partition(":")
    if kind == "realsense":
        return RealSenseCamera(serial=rest or None, clock=clock)
    if kind == "densetact":
        if not rest:
            raise ValueError("densetact: needs a source, e.g. densetact:/dev/video4")
        tactile, spec = True, rest
    source: int | str = int(spec) if spec.isdigit() else spec
    camera = DenseTactCamera if tactile else OpenCVCamera
    return camera(source, clock=clock)
