"""The xArm7 adapter on a stand-in for the SDK's `XArmAPI` (the one test double: no arm and
no firmware simulator run here), and `dexfruit hardware check` on this machine."""

from __future__ import annotations

import inspect
import json
import math
import os
import time
from pathlib import Path

import numpy as np
import pytest

from dexfruit.cli import _keyboard_estop, main
from dexfruit.robot.check import hardware_check, probe_xarm
from dexfruit.robot.interface import STREAMS, Frame, Observation, Robot
from dexfruit.robot.safety import STOP_REASONS, SafetyConfig, SafetyLayer
from dexfruit.robot.xarm import (
    READS,
    XArmConfig,
    XArmError,
    XArmRobot,
    controller_boundary,
    import_sdk,
    pose_to_xarm,
    xarm_to_pose,
)
from dexfruit.rotations import matrix_to_rot6d
from dexfruit.runtime.config import DeployConfig
from dexfruit.runtime.deploy import deploy
from dexfruit.tactile import TACTILE_KEYS

MODELS = Path(__file__).resolve().parents[1] / "models"
MOTION = {"set_position", "set_servo_cartesian", "set_gripper_position", "set_state"}


class StandInArm:
    """`XArmAPI` with the SDK's signatures: records each call, returns the codes it is
    told to (``codes[name]``), and reports the pose and gripper it was last sent, as an
    arm that arrives at once would."""

    instances: list[StandInArm] = []

    def __init__(self, port=None, is_radian=False, do_not_open=False, **kwargs):
        self.port, self.is_radian = port, is_radian
        self.calls: list[tuple[str, tuple, dict]] = []
        self.codes: dict[str, int] = {}
        self.err_warn = [0, 0]
        self.pose = [300.0, 0.0, 200.0, math.pi, 0.0, 0.0]
        self.pulses = 850.0
        self._connected = not do_not_open
        StandInArm.instances.append(self)

    def _record(self, name: str, *args, **kwargs) -> int:
        self.calls.append((name, args, kwargs))
        return self.codes.get(name, 0)

    def names(self) -> list[str]:
        return [name for name, _, _ in self.calls]

    def sent(self, name: str) -> list[tuple[tuple, dict]]:
        return [(a, k) for n, a, k in self.calls if n == name]

    @property
    def connected(self):
        return self._connected

    @property
    def version(self):
        return "v2.5.0"

    def disconnect(self):
        self._record("disconnect")
        self._connected = False

    def clean_error(self):
        return self._record("clean_error")

    def clean_warn(self):
        return self._record("clean_warn")

    def motion_enable(self, enable=True, servo_id=None):
        return self._record("motion_enable", enable)

    def set_mode(self, mode=0, detection_param=0):
        return self._record("set_mode", mode)

    def set_state(self, state=0):
        return self._record("set_state", state)

    def set_tcp_offset(self, offset, is_radian=None, wait=True, **kwargs):
        return self._record("set_tcp_offset", offset)

    def set_reduced_tcp_boundary(self, boundary):
        return self._record("set_reduced_tcp_boundary", boundary)

    def set_reduced_max_tcp_speed(self, speed):
        return self._record("set_reduced_max_tcp_speed", speed)

    def set_reduced_mode(self, on):
        return self._record("set_reduced_mode", on)

    def set_fence_mode(self, on):
        return self._record("set_fence_mode", on)

    def set_gripper_mode(self, mode, **kwargs):
        return self._record("set_gripper_mode", mode)

    def set_gripper_enable(self, enable, **kwargs):
        return self._record("set_gripper_enable", enable)

    def set_gripper_speed(self, speed, **kwargs):
        return self._record("set_gripper_speed", speed)

    def set_gripper_position(
        self, pos, wait=False, speed=None, auto_enable=False, timeout=None, **kwargs
    ):
        code = self._record("set_gripper_position", pos, wait=wait)
        if code == 0:
            self.pulses = float(pos)
        return code

    def get_gripper_position(self, **kwargs):
        return self._record("get_gripper_position"), self.pulses

    def set_position(
        self,
        x=None,
        y=None,
        z=None,
        roll=None,
        pitch=None,
        yaw=None,
        radius=None,
        speed=None,
        mvacc=None,
        mvtime=None,
        relative=False,
        is_radian=None,
        wait=False,
        timeout=None,
        **kwargs,
    ):
        code = self._record(
            "set_position", x, y, z, roll, pitch, yaw, speed=speed, mvacc=mvacc, wait=wait
        )
        if code == 0:
            self.pose = [x, y, z, roll, pitch, yaw]
        return code

    def set_servo_cartesian(
        self, mvpose, speed=None, mvacc=None, mvtime=0, is_radian=None, is_tool_coord=False, **kw
    ):
        code = self._record("set_servo_cartesian", list(mvpose))
        if code == 0:
            self.pose = list(mvpose)
        return code

    def get_position(self, is_radian=None):
        return self._record("get_position"), list(self.pose)

    def get_err_warn_code(self, show=False, lang="en"):
        return self._record("get_err_warn_code"), list(self.err_warn)

    def emergency_stop(self):
        self._record("emergency_stop")


class MemoryCamera:
    """A `Camera` holding one picture in memory, stamped on ``clock`` when read."""

    def __init__(self, value: int = 120, clock=time.monotonic) -> None:
        self.image = np.full((48, 64, 3), value, np.uint8)  # not the policies' 96 px
        self.clock, self.is_connected = clock, False

    def connect(self) -> None:
        self.is_connected = True

    def read(self) -> Frame:
        return Frame(self.image.copy(), self.clock())

    def read_latest(self, max_age: float) -> Frame:
        return self.read()

    def disconnect(self) -> None:
        self.is_connected = False


def _robot(config: XArmConfig | None = None, safety=None, **kwargs) -> tuple[XArmRobot, list]:
    lines: list[str] = []
    robot = XArmRobot(
        MemoryCamera(),
        MemoryCamera(100),
        MemoryCamera(140),
        config=config,
        safety=safety,
        api=StandInArm,
        echo=lines.append,
        **kwargs,
    )
    return robot, lines


def _arm(robot: XArmRobot) -> StandInArm:
    return robot._arm


def test_the_stand_in_has_the_sdk_signatures() -> None:
    """Every method the stand-in offers takes exactly what the installed SDK's does, and
    its properties are properties there too: the adapter calls only what exists."""
    api = import_sdk().wrapper.XArmAPI
    offered = [n for n, _ in inspect.getmembers(StandInArm) if not n.startswith("_")]
    offered = [n for n in offered if n not in ("instances", "names", "sent")]
    assert len(offered) > 20
    for name in [*offered, "__init__"]:
        ours = inspect.getattr_static(StandInArm, name)
        theirs = inspect.getattr_static(api, name)
        if isinstance(ours, property):
            assert isinstance(theirs, property), name
            continue
        ours_sig, theirs_sig = inspect.signature(ours), inspect.signature(theirs)
        # the stand-in may name its catch-all **kwargs differently
        strip = [
            p.replace(name="kwargs") if p.kind is p.VAR_KEYWORD else p
            for p in ours_sig.parameters.values()
        ]
        assert ours_sig.replace(parameters=strip) == theirs_sig, name


def test_the_xarm_robot_is_a_robot_and_connect_enables_the_arm() -> None:
    robot, _ = _robot()
    assert isinstance(robot, Robot)
    robot.connect()
    arm = _arm(robot)
    assert arm.is_radian is True and arm.port == XArmConfig().ip
    names = arm.names()
    assert names[:3] == ["clean_error", "clean_warn", "motion_enable"]
    assert names.index("set_reduced_mode") > names.index("set_reduced_tcp_boundary")
    assert arm.sent("set_mode")[-1][0] == (7,) and names[-1] == "set_state"
    assert all(camera.is_connected for camera in robot.cameras.values())
    robot.disconnect()
    assert arm.sent("set_state")[-1][0] == (4,) and arm.names()[-1] == "disconnect"
    assert not any(camera.is_connected for camera in robot.cameras.values())


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the xArm's roll/pitch/yaw, written out."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def test_poses_convert_to_the_xarms_units_and_back() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        rpy = rng.uniform([-math.pi, -1.5, -math.pi], [math.pi, 1.5, math.pi])
        xyz = rng.uniform(-0.4, 0.4, 3)
        pose = xarm_to_pose([*(1000 * xyz), *rpy], jaw=0.3)
        np.testing.assert_allclose(pose[:3], xyz)
        np.testing.assert_allclose(pose[3:9], matrix_to_rot6d(_rotation(*rpy)), atol=1e-12)
        np.testing.assert_allclose(pose_to_xarm(pose), [*(1000 * xyz), *rpy], atol=1e-9)
    down = xarm_to_pose([300, 0, 200, math.pi, 0, 0], jaw=0.0)  # the tool pointing down
    np.testing.assert_allclose(down[3:9], [1, 0, 0, 0, -1, 0], atol=1e-12)


def test_send_and_measure_round_trip_with_the_jaw_in_pulses() -> None:
    robot, _ = _robot()
    robot.connect()
    start = robot.start_episode()
    arm = _arm(robot)
    assert arm.sent("set_position")[0][1]["wait"] is True
    np.testing.assert_allclose(start.pose[:3], [0.3, 0.0, 0.2])
    assert start.pose[9] == 0.0 and arm.pulses == 850
    for jaw, pulses in ((0.5, 425), (1.0, 0), (1.7, 0), (-0.2, 850)):
        target = start.pose.copy()
        target[:3] += [0.01, -0.02, 0.005]
        target[9] = jaw
        sent = robot.send_action(target)
        assert arm.pulses == pulses and sent[9] == np.clip(jaw, 0, 1)
        np.testing.assert_allclose(robot.get_observation().pose, sent, atol=1e-9)
    (x, y, z, *_), kwargs = arm.sent("set_position")[-1]
    np.testing.assert_allclose([x, y, z], [310, -20, 205])
    assert kwargs == {"speed": 50.0, "mvacc": 1000.0, "wait": False}
    robot.disconnect()


def test_servo_mode_streams_set_servo_cartesian() -> None:
    robot, _ = _robot(XArmConfig(mode=1))
    robot.connect()
    obs = robot.start_episode()
    robot.send_action(obs.pose)
    arm = _arm(robot)
    assert arm.sent("set_mode")[-1][0] == (1,)
    np.testing.assert_allclose(
        arm.sent("set_servo_cartesian")[0][0][0], [300, 0, 200, math.pi, 0, 0]
    )


def test_an_observation_has_every_stream_and_references_from_the_episode_start() -> None:
    robot, _ = _robot(clock=lambda: 42.0)
    robot.connect()
    obs = robot.start_episode()
    assert isinstance(obs, Observation) and set(obs.stamps) == set(STREAMS)
    assert obs.stamps["pose"] == 42.0
    # every frame arrives at the size the policies were trained on, through the one resize
    assert obs.wrist_rgb.shape == obs.tactile["tactile_left"].shape == (96, 96, 3)
    assert obs.references["tactile_right"].shape == (96, 96, 3)
    robot.cameras["tactile_left"].image[:] = 200  # pressed after the start
    later = robot.get_observation()
    assert later.tactile["tactile_left"][0, 0, 0] == 200
    assert later.references["tactile_left"][0, 0, 0] == 100


def test_the_controller_limits_mirror_the_safety_config() -> None:
    safety = SafetyConfig(
        workspace_low=(0.1, -0.3, 0.05), workspace_high=(0.5, 0.3, 0.4), max_speed=0.2
    )
    robot, _ = _robot(XArmConfig(boundary_margin=0.01), safety=safety)
    robot.connect()
    arm = _arm(robot)
    assert arm.sent("set_reduced_tcp_boundary")[0][0] == ([510, 90, 310, -310, 410, 40],)
    assert arm.sent("set_reduced_max_tcp_speed")[0][0] == (200,)
    assert arm.sent("set_reduced_mode")[0][0] == (True,)
    assert controller_boundary(SafetyConfig(), 0.0) == [350, -250, 200, -200, 350, 14]


@pytest.mark.parametrize(
    "code, meaning",
    [
        (-9, "emergency stop"),
        (-7, "joint limit"),
        (-6, "Cartesian limit"),
        (-2, "not ready"),
        (-1, "not connected"),
        (1, "uncleared error"),
        (2, "uncleared warning"),
    ],
)
def test_each_sdk_code_becomes_an_xarm_error_naming_the_call(code: int, meaning: str) -> None:
    robot, _ = _robot()
    robot.connect()
    obs = robot.start_episode()
    arm = _arm(robot)
    arm.codes["set_position"] = code
    arm.err_warn = [35, 0] if code == 1 else [0, 0]
    with pytest.raises(XArmError) as caught:
        robot.send_action(obs.pose)
    message = str(caught.value)
    assert "set_position(" in message and f"returned {code}" in message and meaning in message
    assert caught.value.call == "set_position" and caught.value.code == code
    if code == 1:
        assert "controller error 35: Safety Boundary Limit" in message and "recover()" in message
        assert caught.value.controller_error == 35


def test_a_failing_enable_disconnects_and_says_which_call() -> None:
    robot, _ = _robot()
    StandInArm.instances.clear()
    original = StandInArm.motion_enable
    try:
        StandInArm.motion_enable = lambda self, enable=True, servo_id=None: -9
        with pytest.raises(XArmError, match=r"motion_enable\(True\) returned -9"):
            robot.connect()
    finally:
        StandInArm.motion_enable = original
    assert not robot.is_connected and StandInArm.instances[-1].names()[-1] == "disconnect"


def test_recover_clears_the_error_and_re_enters_the_control_mode() -> None:
    robot, _ = _robot()
    robot.connect()
    arm = _arm(robot)
    arm.calls.clear()
    robot.recover()
    assert arm.calls == [
        ("clean_error", (), {}),
        ("clean_warn", (), {}),
        ("motion_enable", (True,), {}),
        ("set_mode", (7,), {}),
        ("set_state", (0,), {}),
    ]


def test_emergency_stop_reaches_the_arm() -> None:
    robot, _ = _robot()
    robot.connect()
    robot.emergency_stop()
    assert _arm(robot).names()[-1] == "emergency_stop"


def test_a_dry_run_reads_but_sends_nothing_that_moves_and_echoes_each_command() -> None:
    robot, lines = _robot(XArmConfig(dry_run=True))
    robot.connect()
    obs = robot.start_episode()
    target = obs.pose.copy()
    target[2] += 0.01
    target[9] = 2.0
    sent = robot.send_action(target)
    robot.disconnect()
    arm = StandInArm.instances[-1]
    assert set(arm.names()) <= READS | {"disconnect"}
    assert not MOTION & set(arm.names())
    assert sent[9] == 1.0 and arm.pose[2] == 200.0
    echoed = "\n".join(lines)
    for call in ("motion_enable(True)", "set_mode(7)", "set_reduced_mode(True)", "set_state(4)"):
        assert call in echoed
    assert "set_position(300, 0, 210, 3.1416, 0, 0, speed=50, mvacc=1000, wait=False)" in echoed
    assert "set_gripper_position(0, wait=False)" in echoed


def test_deploy_runs_the_shipped_policy_on_the_xarm_stand_in() -> None:
    """The hardware's loop on `XArmRobot`: a few 10 Hz ticks of the shipped strawberry
    policy, every target through the safety layer, each sent as one set_position inside
    the controller's boundary."""
    from dexfruit.policy import Policy

    policy = Policy.load(MODELS / "strawberry" / "dexfruit", device="cpu")
    robot, _ = _robot()
    robot.connect()
    safety = SafetyLayer(SafetyConfig(), robot.control_hz)
    report = deploy(robot, policy, DeployConfig(max_ticks=5), progress=False, safety=safety)
    arm = _arm(robot)
    robot.disconnect()
    assert report["ticks"] == 5
    assert all(s["reason"] in STOP_REASONS for s in report["safety_stops"])
    assert report["safety_stops"] == [
        {"reason": s.reason, "detail": s.detail} for s in safety.stops
    ]
    moves = arm.sent("set_position")
    assert len(moves) == 1 + 5  # the start pose, then one per tick
    xmax, xmin, ymax, ymin, zmax, zmin = controller_boundary(SafetyConfig(), 0.0)
    for (x, y, z, *_), _ in moves:
        assert xmin <= x <= xmax and ymin <= y <= ymax and zmin <= z <= zmax


def test_the_keyboard_e_stop_presses_the_safety_layers_stop() -> None:
    safety = SafetyLayer()
    read_end, write_end = os.pipe()
    with open(read_end) as stream, _keyboard_estop(safety, stream) as watcher:
        os.write(write_end, b" \n")
        os.close(write_end)  # the end of the input ends the watcher
        watcher.join(timeout=10)
        assert not watcher.is_alive()
    pose = np.array([0.05, 0, 0.15, 1, 0, 0, 0, -1, 0, 0.2])
    flat = np.full((8, 8, 3), 120, np.uint8)
    obs = Observation(
        flat,
        dict.fromkeys(TACTILE_KEYS, flat),
        dict.fromkeys(TACTILE_KEYS, flat),
        pose,
        dict.fromkeys(STREAMS, 0.0),
    )
    safety.check(pose, obs, now=0.0)
    assert safety.stop is not None and safety.stop.reason == "e-stop"


def test_deploy_on_the_xarm_needs_its_cameras(capsys) -> None:
    argv = ["deploy", "--checkpoint", str(MODELS / "strawberry" / "dexfruit"), "--robot", "xarm"]
    assert main([*argv, "--wrist-camera", "0"]) == 2
    assert "--robot xarm needs --tactile-left and --tactile-right" in capsys.readouterr().err


def test_the_hardware_check_says_what_is_missing_here(tmp_path, capsys) -> None:
    report = hardware_check(video_pattern=str(tmp_path / "video*"))
    assert report["opencv_cameras"] == [] and report["ready"] is False
    assert any("no camera answers" in m for m in report["missing"])
    assert "the xArm was not checked: give --xarm-ip" in report["missing"]
    code = main(["hardware", "check", "--json"])  # this machine: no arm, maybe no camera
    printed = json.loads(capsys.readouterr().out)
    assert code == (0 if printed["ready"] else 1)
    assert main(["hardware", "check"]) == code
    assert "missing:" in capsys.readouterr().out


def test_the_hardware_check_reports_an_unreachable_or_reachable_arm() -> None:
    refused = probe_xarm("127.0.0.1", timeout=10)  # the real SDK: nothing listens there
    assert refused["reachable"] is False and "cannot reach the xArm at 127.0.0.1" in refused["note"]
    assert probe_xarm("arm.local")["note"] == "'arm.local' is not an IP address"
    report = hardware_check("10.0.0.2", api=StandInArm, video_pattern="/nonexistent*")
    arm = report["xarm"]
    assert arm["reachable"] is True and arm["firmware_version"] == "v2.5.0"
    assert arm["sdk_version"] == "1.18.4" and arm["error_code"] == 0
    assert StandInArm.instances[-1].names() == ["get_err_warn_code", "disconnect"]


def test_deploy_dry_run_on_the_xarm_with_cameras_replaying_files(tmp_path, monkeypatch, capsys):
    """`dexfruit deploy --robot xarm --dry-run` end to end: real OpenCV cameras replaying
    image sequences the test wrote, the stand-in in place of the SDK's `XArmAPI`; the arm
    is read, never moved, and each command it would have been sent is printed."""
    import cv2

    sources = []
    for k, value in enumerate((90, 120, 150)):
        folder = tmp_path / f"camera{k}"
        folder.mkdir()
        for i in range(90):
            cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((96, 96, 3), value + i % 3, np.uint8))
        sources.append(str(folder / "%03d.png"))
    monkeypatch.setattr(import_sdk().wrapper, "XArmAPI", StandInArm)
    argv = ["deploy", "--checkpoint", str(MODELS / "strawberry" / "dexfruit"), "--robot", "xarm"]
    argv += ["--dry-run", "--max-ticks", "3", "--json", "--no-progress", "--xarm-ip", "10.0.0.7"]
    argv += ["--wrist-camera", sources[0], "--tactile-left", sources[1]]
    argv += ["--tactile-right", sources[2], "--workspace-low", "0.1", "-0.3", "0.02"]
    assert main(argv) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["ticks"] == 3
    arm = StandInArm.instances[-1]
    assert arm.port == "10.0.0.7" and not MOTION & set(arm.names())
    assert "set_reduced_tcp_boundary([370, 80, 220, -320, 370, 0])" in captured.err
    assert captured.err.count("dry run, not sent: set_position(") == 1 + 3
