"""The UFactory xArm7 with its gripper behind the `Robot` interface (xarm-python-sdk 1.18.4).

The arm speaks millimetres and radians (the SDK is opened with ``is_radian=True`` and every
angle passed or read here is in radians), roll/pitch/yaw as extrinsic x-y-z angles
(R = Rz(yaw) Ry(pitch) Rx(roll)), and gripper pulses (850 open .. 0 closed); the rest of
DexFruit speaks the 10-D pose (xyz m, 6-D rotation, jaw 0 open .. 1 closed). This module
converts between them, mirrors the software `SafetyConfig` onto the controller's own
limits (a backstop that holds even if this process dies), turns every non-zero SDK return
code into an `XArmError` that names the call, the code and the controller's error, and
composes observations from three `Camera` objects passed in (it knows no camera code).

``dry_run`` connects read-only: it reads the pose, the gripper and the cameras, and sends
nothing that moves or re-enables the arm; each such command is echoed in SDK units instead.
docs/hardware.md has the first-run checklist.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dexfruit.images import resize_square
from dexfruit.robot.config import XArmConfig
from dexfruit.robot.interface import Camera, Observation
from dexfruit.robot.safety import SafetyConfig
from dexfruit.rotations import matrix_to_rot6d, rot6d_to_matrix
from dexfruit.tactile import TACTILE_KEYS

logger = logging.getLogger(__name__)

API_CODES = {
    0: "ok",
    -1: "not connected",
    -2: "not ready: motion not enabled or state not set (recover() does both)",
    -3: "the SDK rejected the call (a bad parameter?)",
    -6: "Cartesian limit: the target is outside what the controller allows",
    -7: "joint limit: the target needs a joint beyond its range",
    -8: "a value is out of range",
    -9: "emergency stop",
    1: "the controller has an uncleared error",
    2: "the controller has an uncleared warning",
    3: "the controller did not answer in time",
    9: "the arm is not ready to move",
    12: "a parameter the controller rejected",
    100: "waiting for the motion to finish timed out",
}
"""The SDK's return codes (`xarm.x3.code.APIState`) a driver meets, with what they mean."""

READS = frozenset({"get_position", "get_gripper_position", "get_err_warn_code", "get_version"})
"""The SDK calls a dry run makes; every other call is echoed, not sent."""


class XArmError(OSError):
    """An SDK call that did not return 0 (an I/O error of the device, like pyserial's),
    with the call, the code, its meaning and the controller's error code."""

    def __init__(self, message: str, call: str = "", code: int = 0, controller_error: int = 0):
        super().__init__(message)
        self.call, self.code, self.controller_error = call, code, controller_error


def import_sdk() -> Any:
    """The `xarm` package; its import prints its version on stdout, which would spoil the
    JSON of `dexfruit ... --json`, so it is swallowed."""
    with contextlib.redirect_stdout(io.StringIO()):
        import xarm.version
        import xarm.wrapper

    return xarm


def pose_to_xarm(pose: np.ndarray) -> list[float]:
    """10-D pose (or its first 9 values) -> [x, y, z (mm), roll, pitch, yaw (rad)]."""
    from scipy.spatial.transform import Rotation  # here: `dexfruit --help` stays light

    pose = np.asarray(pose, dtype=np.float64)
    rpy = Rotation.from_matrix(rot6d_to_matrix(pose[3:9])).as_euler("xyz")
    return [*(1000.0 * pose[:3]).tolist(), *rpy.tolist()]


def xarm_to_pose(xyzrpy: list[float], jaw: float) -> np.ndarray:
    """[x, y, z (mm), roll, pitch, yaw (rad)] and a jaw closure -> the 10-D pose."""
    from scipy.spatial.transform import Rotation

    matrix = Rotation.from_euler("xyz", xyzrpy[3:6]).as_matrix()
    return np.concatenate([np.asarray(xyzrpy[:3]) / 1000.0, matrix_to_rot6d(matrix), [jaw]])


def controller_boundary(safety: SafetyConfig, margin: float) -> list[int]:
    """The workspace box widened by ``margin`` as set_reduced_tcp_boundary takes it:
    [x_max, x_min, y_max, y_min, z_max, z_min] in whole mm."""
    low = 1000.0 * (np.asarray(safety.workspace_low) - margin)
    high = 1000.0 * (np.asarray(safety.workspace_high) + margin)
    return [round(v) for axis in range(3) for v in (high[axis], low[axis])]


def describe_controller_code(code: int, warning: bool = False) -> str:
    """The controller's own title for its error (or warning) code, e.g. 35 "Safety
    Boundary Limit", from the SDK's table."""
    import_sdk()
    from xarm.core.config import x_code

    table = x_code.ControllerWarnCodeMap if warning else x_code.ControllerErrorCodeMap
    entry = table.get(code)
    if entry is None:
        return f"controller {'warning' if warning else 'error'} {code}"
    title, description = entry["en"]["title"], entry["en"]["desc"]
    return f"controller {'warning' if warning else 'error'} {code}: {title}. {description}"


def _format_call(name: str, args: tuple, kwargs: dict) -> str:
    def show(value: Any) -> str:
        if isinstance(value, float):
            return f"{value:.4f}".rstrip("0").rstrip(".")
        if isinstance(value, list | tuple):
            return "[" + ", ".join(show(v) for v in value) + "]"
        return repr(value)

    parts = [show(a) for a in args] + [f"{k}={show(v)}" for k, v in kwargs.items()]
    return f"{name}({', '.join(parts)})"


class XArmRobot:
    """`Robot` on an xArm7 with the xArm gripper and three cameras (the wrist RGB camera and
    the two DenseTact sensors, any `Camera`).

    ``api`` is the SDK's `XArmAPI` class (the default) or a stand-in with its signatures;
    ``echo`` receives each command a dry run does not send (default: the log at INFO).
    The tactile references are taken at `start_episode`, after the arm reached its start
    pose with the jaw open: the camera's ``capture_reference()`` if it offers one (e.g. a
    median of frames), else its next frame.
    """

    def __init__(
        self,
        wrist: Camera,
        tactile_left: Camera,
        tactile_right: Camera,
        config: XArmConfig | None = None,
        safety: SafetyConfig | None = None,
        api: Callable[..., Any] | None = None,
        clock: Callable[[], float] = time.monotonic,
        echo: Callable[[str], None] | None = None,
    ) -> None:
        self.config = config or XArmConfig()
        self.safety = safety or SafetyConfig()
        self.control_hz = self.config.control_hz
        self.cameras: dict[str, Camera] = dict(
            zip(("wrist_rgb", *TACTILE_KEYS), (wrist, tactile_left, tactile_right), strict=True)
        )
        self.clock = clock
        self.echo = echo or (lambda line: logger.info("%s", line))
        self._api = api
        self._arm: Any = None
        self._references: dict[str, np.ndarray] | None = None
        self._gripper_sent: int | None = None

    # -- the SDK boundary ------------------------------------------------------------------

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        """SDK call ``name``; its value when it returns (code, value); raises `XArmError`
        on any non-zero code. A dry run echoes every call that is not a read."""
        if self.config.dry_run and name not in READS:
            self.echo(f"dry run, not sent: {_format_call(name, args, kwargs)}")
            return None
        if self._arm is None:
            raise XArmError(f"xArm {name}: not connected; call connect() first", name, -1)
        result = getattr(self._arm, name)(*args, **kwargs)
        code, value = result if isinstance(result, tuple) else (result, None)
        if code not in (0, None):
            raise self._error(name, args, kwargs, int(code))
        return value

    def _error(self, name: str, args: tuple, kwargs: dict, code: int) -> XArmError:
        meaning = API_CODES.get(code, "see the SDK's API code documentation")
        message = f"xArm {_format_call(name, args, kwargs)} returned {code} ({meaning})"
        error = 0
        if code not in (-1, 0):
            found, codes = self._arm.get_err_warn_code()
            error, warning = codes if found == 0 else (0, 0)
            if error:
                message += f"; {describe_controller_code(error)}"
            if warning:
                message += f"; {describe_controller_code(warning, warning=True)}"
        if code in (-9, 1, 2) or error:
            message += "; clear the cause, then recover() (or restart: connect clears errors)"
        return XArmError(message, name, code, error)

    # -- Robot -----------------------------------------------------------------------------

    @property
    def is_connected(self) -> bool:
        return self._arm is not None and bool(self._arm.connected)

    def connect(self) -> None:
        """Open the SDK, clear errors, enable the motors, set the controller's limits from
        `SafetyConfig` and the gripper, enter the control mode (a dry run: open and read)."""
        if self.is_connected:
            return
        api = self._api or import_sdk().wrapper.XArmAPI
        try:
            arm = api(self.config.ip, is_radian=True)
        except Exception as err:  # the SDK raises a bare Exception when its socket fails
            raise XArmError(
                f"cannot reach the xArm at {self.config.ip}: {err}; check that the controller "
                "is on, the Ethernet cable, and the address (xArm Studio shows it; --xarm-ip)",
                "XArmAPI",
                -1,
            ) from err
        if not arm.connected:
            raise XArmError(f"the xArm at {self.config.ip} did not connect", "XArmAPI", -1)
        self._arm = arm
        try:
            self._enable()
            for camera in self.cameras.values():
                camera.connect()
        except BaseException:
            self.disconnect()
            raise

    def _enable(self) -> None:
        c = self.config
        self._call("clean_error")
        self._call("clean_warn")
        self._call("motion_enable", True)
        if c.tcp_offset is not None:
            offset = [*c.tcp_offset[:3], *np.radians(c.tcp_offset[3:]).tolist()]
            self._call("set_tcp_offset", offset, wait=True)
        self._call("set_reduced_tcp_boundary", controller_boundary(self.safety, c.boundary_margin))
        self._call("set_reduced_max_tcp_speed", round(1000.0 * self.safety.max_speed))
        self._call("set_reduced_mode", True)
        self._call("set_fence_mode", True)  # firmware 1.2.11+ enforces the boundary with it
        self._call("set_gripper_mode", 0)
        self._call("set_gripper_enable", True)
        self._call("set_gripper_speed", c.gripper_speed)
        self._call("set_mode", c.mode)
        self._call("set_state", 0)
        if c.dry_run:
            _, (error, warning) = self._arm.get_err_warn_code()
            for code, warn in ((error, False), (warning, True)):
                if code:
                    self.echo(f"dry run: the arm reports {describe_controller_code(code, warn)}")

    def recover(self) -> None:
        """After a stop or an error whose cause is gone: clear the error and the warning,
        re-enable the motors and re-enter the control mode (the SDK's own sequence)."""
        self._call("clean_error")
        self._call("clean_warn")
        self._call("motion_enable", True)
        self._call("set_mode", self.config.mode)
        self._call("set_state", 0)

    def emergency_stop(self) -> None:
        """Stop the arm now (the controller's state 4: the trajectory is dropped); moving
        again needs `recover`."""
        self._call("emergency_stop")

    def start_episode(self, seed: int | None = None) -> Observation:
        """Move to the start pose (position mode, waiting), open the jaw, re-enter the
        control mode and take the tactile references; ``seed`` means nothing here."""
        c = self.config
        x, y, z = c.start_pose[:3]
        roll, pitch, yaw = np.radians(c.start_pose[3:6]).tolist()
        self._call("set_mode", 0)
        self._call("set_state", 0)
        self._call(
            "set_position",
            x,
            y,
            z,
            roll,
            pitch,
            yaw,
            speed=c.speed,
            mvacc=c.acceleration,
            wait=True,
            timeout=c.move_timeout,
        )
        self._call("set_gripper_position", c.gripper_open, wait=True, timeout=c.move_timeout)
        self._gripper_sent = c.gripper_open
        self._call("set_mode", c.mode)
        self._call("set_state", 0)
        self._references = {
            key: resize_square(_reference(self.cameras[key]), c.tactile_size)
            for key in TACTILE_KEYS
        }
        return self.get_observation()

    def get_observation(self) -> Observation:
        """The newest frame of each camera (however old: the safety layer judges staleness
        from the stamps) and the measured pose, stamped when it was read."""
        if self._references is None:
            raise RuntimeError("no episode has started; call start_episode() first")
        frames = {key: camera.read_latest(math.inf) for key, camera in self.cameras.items()}
        pose = self.measured_pose()
        stamps = {key: frame.stamp for key, frame in frames.items()} | {"pose": self.clock()}
        c = self.config
        return Observation(
            wrist_rgb=resize_square(frames["wrist_rgb"].image, c.image_size),
            tactile={key: resize_square(frames[key].image, c.tactile_size) for key in TACTILE_KEYS},
            references=dict(self._references),
            pose=pose,
            stamps=stamps,
        )

    def measured_pose(self) -> np.ndarray:
        """The arm's 10-D pose now: get_position and get_gripper_position, the jaw mapped
        from pulses and clipped to 0..1."""
        xyzrpy = self._call("get_position")
        pulses = self._call("get_gripper_position")
        c = self.config
        jaw = (c.gripper_open - float(pulses)) / (c.gripper_open - c.gripper_closed)
        return xarm_to_pose(list(xyzrpy), float(np.clip(jaw, 0.0, 1.0)))

    def send_action(self, action: np.ndarray) -> np.ndarray:
        """Send the 10-D target (mode 7: set_position without waiting; mode 1:
        set_servo_cartesian) and the jaw (only when its pulse count changes); returns the
        target sent: the rotation orthonormalised, the jaw clipped to 0..1."""
        target = np.asarray(action, dtype=np.float64)
        if target.shape != (10,) or not np.all(np.isfinite(target)):
            raise ValueError(f"a target is 10 finite numbers, got {target}")
        c = self.config
        xyzrpy = pose_to_xarm(target)
        if c.mode == 7:
            self._call("set_position", *xyzrpy, speed=c.speed, mvacc=c.acceleration, wait=False)
        else:
            self._call("set_servo_cartesian", xyzrpy, speed=c.speed, mvacc=c.acceleration)
        jaw = float(np.clip(target[9], 0.0, 1.0))
        pulses = round(c.gripper_open + (c.gripper_closed - c.gripper_open) * jaw)
        if pulses != self._gripper_sent:
            self._call("set_gripper_position", pulses, wait=False)
            self._gripper_sent = pulses
        return np.concatenate([target[:3], matrix_to_rot6d(rot6d_to_matrix(target[3:9])), [jaw]])

    def disconnect(self) -> None:
        """Stop the arm where it is (state 4: what is left of the trajectory is dropped),
        close the SDK and the cameras; also the path a Ctrl-C takes."""
        if self._arm is not None:
            try:
                self._call("set_state", 4)
            except XArmError as err:  # still close everything; the arm's own e-stop remains
                logger.warning("stopping the xArm on disconnect failed: %s", err)
            self._arm.disconnect()
            self._arm = None
        for camera in self.cameras.values():
            if camera.is_connected:
                camera.disconnect()
        self._references = None


def _reference(camera: Camera) -> np.ndarray:
    """The camera's own reference (a `Frame` or an image) if it offers one, else its next
    frame."""
    capture = getattr(camera, "capture_reference", None)
    reference = capture() if capture is not None else camera.read()
    return getattr(reference, "image", reference)
