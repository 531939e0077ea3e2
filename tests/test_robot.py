"""The robot interface on the simulated world, and every stop of the safety layer."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.cli import main
from dexfruit.robot.interface import STREAMS, Observation, Robot
from dexfruit.robot.safety import STOP_REASONS, SafetyConfig, SafetyLayer
from dexfruit.robot.sim_robot import SimRobot
from dexfruit.sim.config import WorldConfig
from dexfruit.sim.controllers import CONTROLLERS
from dexfruit.tactile import TACTILE_KEYS

SMALL = WorldConfig(image_size=32, tactile_size=32)
MODELS = Path(__file__).resolve().parents[1] / "models"


class Clock:
    """A clock the test moves by hand: staleness without sleeping."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture(scope="module")
def robot():
    robot = SimRobot(world=SMALL, clock=Clock())
    robot.connect()
    yield robot
    robot.disconnect()


def _observation(pose: np.ndarray, stamp: float = 100.0, pressed: bool = False) -> Observation:
    flat = np.full((32, 32, 3), 120, np.uint8)
    frame = np.full((32, 32, 3), 250, np.uint8) if pressed else flat
    return Observation(
        wrist_rgb=flat,
        tactile=dict.fromkeys(TACTILE_KEYS, frame),
        references=dict.fromkeys(TACTILE_KEYS, flat),
        pose=pose,
        stamps=dict.fromkeys(STREAMS, stamp),
    )


POSE = np.array([0.0, 0.0, 0.15, 1, 0, 0, 0, -1, 0, 0.2])  # top-down, jaw a fifth closed


def test_the_simulated_robot_is_a_robot_and_the_expert_runs_through_the_safety_layer(robot):
    """The default limits come from the expert's demos: a whole expert episode passes
    them without a stop and places the fruit."""
    assert isinstance(robot, Robot)
    safety = SafetyLayer(control_hz=robot.control_hz)
    catalogue = robot.env.world.catalogue
    expert = CONTROLLERS["expert"](catalogue, catalogue.fruit("strawberry"))
    obs = robot.start_episode(seed=5)
    expert.reset(obs.as_policy_input(), robot.info, np.random.default_rng(5))
    while not robot.done:
        target = expert.act(obs.as_policy_input(), 1.0 / robot.control_hz)
        sent = robot.send_action(safety.check(target, obs, robot.clock()))
        assert sent.shape == (10,)
        obs = robot.get_observation()
    assert safety.stops == [] and robot.info["is_success"]


def test_a_stop_holds_the_simulated_robot_where_it_is(robot):
    obs = robot.start_episode(seed=6)
    safety = SafetyLayer(control_hz=robot.control_hz)
    safety.emergency_stop()
    start = obs.pose[:3].copy()
    for _ in range(5):
        robot.send_action(safety.check(obs.pose + [0.03, 0, 0, 0, 0, 0, 0, 0, 0, 0], obs, 100.0))
        obs = robot.get_observation()
    assert safety.stop.reason == "e-stop"
    assert np.linalg.norm(obs.pose[:3] - start) < 1e-3


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"target": [0.0, 0.0, 0.005]}, "outside workspace"),  # below the table margin
        ({"target": [0.0, 0.0, 0.25]}, "too fast"),  # 100 mm ahead of the measured pose
        ({"pressed": True}, "tactile overload"),
        ({"stamp": 99.5}, "stale stream"),  # half a second old
        ({"estop": True}, "e-stop"),
    ],
)
def test_every_stop_holds_logs_its_reason_and_latches(change: dict, reason: str) -> None:
    safety = SafetyLayer()
    target = POSE.copy()
    if "target" in change:
        target[:3] = change["target"]
    obs = _observation(POSE, change.get("stamp", 100.0), change.get("pressed", False))
    if change.get("estop"):
        safety.emergency_stop()
    sent = safety.check(target, obs, now=100.0)
    assert safety.stop is not None and safety.stop.reason == reason
    hold = POSE.copy()
    if reason == "tactile overload":
        hold[9] = 0.0  # the jaw opens
    np.testing.assert_allclose(sent, hold)
    # latched: a harmless target is still refused until the next episode
    np.testing.assert_allclose(safety.check(POSE, _observation(POSE), now=100.0), hold)
    assert [s.reason for s in safety.stops] == [reason]
    safety.reset()
    np.testing.assert_allclose(safety.check(POSE, _observation(POSE), now=100.0), POSE)


def test_steps_faster_than_the_speed_or_turn_limits_stop() -> None:
    config = SafetyConfig()
    for step, turn in ((np.array([0.06, 0, 0]), 0.0), (np.zeros(3), 0.3)):
        safety = SafetyLayer(config)
        safety.check(POSE, _observation(POSE), now=100.0)
        target = POSE.copy()
        target[:3] += step
        c, s = np.cos(turn), np.sin(turn)
        target[3:9] = [c, s, 0, s, -c, 0]  # a turn about the tool axis
        safety.check(target, _observation(POSE), now=100.0)
        assert safety.stop is not None and safety.stop.reason == "too fast", (step, turn)


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.floats(-0.02, 0.02), min_size=3, max_size=3),
    st.floats(-1.0, 2.0),
)
def test_a_target_within_the_limits_passes_with_its_jaw_clipped(offset, jaw) -> None:
    safety = SafetyLayer()
    target = POSE.copy()
    target[:3] += offset
    target[9] = jaw
    sent = safety.check(target, _observation(POSE), now=100.0)
    assert safety.stop is None
    np.testing.assert_allclose(sent[:9], target[:9])
    assert sent[9] == np.clip(jaw, 0.0, 1.0)


def test_deploy_runs_the_shipped_policy_on_the_simulated_robot(capsys, tmp_path) -> None:
    """The hardware's loop, end to end on the simulator: 10 Hz ticks on the wall clock, the
    next chunk computed while the current one runs, every target through the safety
    layer. The loop runs on the wall clock, so which chunk lands when varies from run to run:
    the episode must end placed or held by a logged safety stop (a tactile overload has
    stopped it in some runs; docs/hardware.md), never run on unsafely."""
    argv = ["deploy", "--checkpoint", str(MODELS / "strawberry" / "dexfruit"), "--robot", "sim"]
    argv += ["--episodes", "1", "--seed", "1000", "--json", "--no-progress"]
    assert main([*argv, "--rerun", str(tmp_path / "deploy.rrd")]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ticks"] > 20
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}  # every tick recorded: what it saw and the target it sent
    for chunk in RrdReader(tmp_path / "deploy.rrd").stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    assert rows["/camera/wrist"] == rows["/gripper/command"] == report["ticks"]
    stops = report["safety_stops"]
    assert report["success_rate"] == 1.0 or (stops and stops[0]["reason"] in STOP_REASONS)
    for key in ("missed_ticks", "max_latency_ms", "tick_lateness_ms"):
        assert key in report
