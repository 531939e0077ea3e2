"""Teleoperators and `dexfruit record` on the simulated robot: the store it writes, the
episode keys, resuming, the pacing; a simulated clock, so nothing waits in real time."""

from __future__ import annotations

import importlib.util
import io
import json
import os
import sys
import termios
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from dexfruit.cli import _expert_teleop, main
from dexfruit.data.store import EpisodeStore, validate_store
from dexfruit.robot.interface import STREAMS, Observation, Teleoperator
from dexfruit.robot.sim_robot import SimRobot
from dexfruit.robot.teleop import (
    Event,
    KeyboardConfig,
    KeyboardTeleop,
    KeyInput,
    SpaceMouseConfig,
    SpaceMouseTeleop,
)
from dexfruit.rotations import rot6d_to_matrix
from dexfruit.runtime.config import RecordConfig
from dexfruit.runtime.record import record
from dexfruit.sim.config import WorldConfig
from dexfruit.tactile import TACTILE_KEYS

SIDE = 32
POSE = np.array([0.0, 0.0, 0.15, 1, 0, 0, 0, -1, 0, 0.2])  # top-down, jaw a fifth closed


class Clock:
    """Simulated time: `sleep` moves it, so the 10 Hz loop runs at full speed."""

    def __init__(self) -> None:
        self.now, self.sleeps = 100.0, []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += seconds


class SentRobot(SimRobot):
    """The simulated robot, remembering what it was sent."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.sent: list[np.ndarray] = []

    def send_action(self, action: np.ndarray) -> np.ndarray:
        self.sent.append(super().send_action(action))
        return self.sent[-1]


@pytest.fixture
def robot():
    clock = Clock()
    robot = SentRobot(world=WorldConfig(image_size=SIDE, tactile_size=SIDE), clock=clock)
    robot.connect()
    yield robot
    robot.disconnect()


CONFIG = RecordConfig(episodes=1, image_size=SIDE, tactile_size=SIDE)


def _observation(pose: np.ndarray = POSE) -> Observation:
    flat = np.full((SIDE, SIDE, 3), 120, np.uint8)
    return Observation(
        wrist_rgb=flat,
        tactile=dict.fromkeys(TACTILE_KEYS, flat),
        references=dict.fromkeys(TACTILE_KEYS, flat),
        pose=pose,
        stamps=dict.fromkeys(STREAMS, 100.0),
    )


def test_the_expert_records_a_placed_episode_into_a_collect_store(robot, tmp_path: Path) -> None:
    out = tmp_path / "teleop.zarr"
    teleop = _expert_teleop(robot, seed=0)
    assert isinstance(teleop, Teleoperator)
    clock = robot.clock
    summary = record(robot, teleop, out, CONFIG, clock=clock, sleep=clock.sleep, say=None)
    assert summary["kept"] == 1 and summary["safety_stops"] == []
    store = EpisodeStore.open(out)
    validate_store(out, require_episodes=True, read=True)
    assert set(store.keys) == {"wrist_rgb", *TACTILE_KEYS, "pose", "action", "contact_energy"}
    assert store.schema["wrist_rgb"].shape == (SIDE, SIDE, 3)
    assert store.attrs["source"] == "teleop" and store.attrs["control_hz"] == 10.0
    assert store.attrs["fruit"] == "strawberry" and store.attrs["record"]["episodes"] == 1
    info = store.episode_info(0)
    assert info["success"] and info["ended"] == "done" and info["seed"] == 0
    episode = store.get_episode(0, ["action", "pose"])
    np.testing.assert_allclose(episode["action"], np.array(robot.sent, np.float32))
    assert len(clock.sleeps) == len(robot.sent) - 1
    np.testing.assert_allclose(clock.sleeps, 0.1)  # to each deadline, 10 Hz
    first = robot.start_episode(0)  # the same seed gives the same fruit and references
    for key in TACTILE_KEYS:
        np.testing.assert_array_equal(store.references(0)[key], first.references[key])

    again = record(robot, _expert_teleop(robot, 1), out, CONFIG, clock=clock, sleep=clock.sleep)
    store = EpisodeStore.open(out)
    assert again["episodes"] == 2 and list(store.episode_seed) == [0, 1]  # appended, resumed
    with pytest.raises(ValueError, match="choose another --out"):
        record(robot, teleop, out, RecordConfig(image_size=48), say=None)


def test_keys_from_a_pipe_keep_stop_discard_and_quit(robot, tmp_path: Path) -> None:
    """One line per tick: start, two steps +x and a jaw press, stop (kept); start, a step,
    discard; start, quit mid-episode (discarded too)."""
    keys = io.StringIO("\nw\nw\nc\n\n\nd\nx\n\nr\nQ\n")
    out = tmp_path / "keys.zarr"
    clock = robot.clock
    config = RecordConfig(episodes=5, image_size=SIDE, tactile_size=SIDE, keep_failed=True)
    summary = record(
        robot, KeyboardTeleop(stream=keys), out, config, clock=clock, sleep=clock.sleep, say=None
    )
    assert (summary["kept"], summary["not_stored"], summary["complete"]) == (1, 2, False)
    store = EpisodeStore.open(out)
    assert store.n_episodes == 1 and store.episode_info(0)["ended"] == "stopped"
    episode = store.get_episode(0, ["action", "pose"])
    assert len(episode["action"]) == 3
    step = episode["action"][:, 0] - episode["pose"][:, 0]
    np.testing.assert_allclose(step, [0.004, 0.004, 0.0], atol=1e-5)
    jaw = episode["pose"][0, 9]
    np.testing.assert_allclose(episode["action"][:, 9], [jaw, jaw, jaw + 0.02], atol=1e-5)
    assert len(robot.sent) == 3 + 1 + 1  # the keys that end an episode send nothing


def test_the_record_command_runs_the_simulated_expert(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cli.zarr"
    args = ["record", "--robot", "sim", "--teleop", "expert", "--out", str(out)]
    args += ["--episodes", "1", "--max-ticks", "3", "--keep-failed", "--json"]
    args += ["--image-size", str(SIDE), "--tactile-size", str(SIDE)]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 1 and summary["frames"] == 3
    store = EpisodeStore.open(out)
    info = store.episode_info(0)
    assert info["ended"] == "max ticks" and not info["success"]  # 3 ticks place nothing
    assert store.references(0)[TACTILE_KEYS[0]].shape == (SIDE, SIDE, 3)


def test_the_expert_needs_the_simulated_robot(capsys) -> None:
    assert main(["record", "--robot", "xarm", "--teleop", "expert", "--out", "x.zarr"]) != 0
    assert "the simulated expert: it needs --robot sim" in capsys.readouterr().err


def _keyboard(lines: str, config: KeyboardConfig | None = None) -> KeyboardTeleop:
    teleop = KeyboardTeleop(config, stream=io.StringIO(lines))
    teleop.start_episode(_observation())
    return teleop


def test_key_presses_step_turn_and_close_from_the_measured_pose() -> None:
    teleop = _keyboard("wwwwwwww\nq\nccco\n")
    fast = teleop.get_action(_observation())  # 8 presses, 32 mm, held to max_step
    np.testing.assert_allclose(fast[:3], POSE[:3] + [0.015, 0, 0])
    turned = teleop.get_action(_observation())
    yaw = rot6d_to_matrix(turned[3:9]) @ rot6d_to_matrix(POSE[3:9]).T
    np.testing.assert_allclose(
        yaw[:2, :2], [[np.cos(0.03), -np.sin(0.03)], [np.sin(0.03), np.cos(0.03)]], atol=1e-9
    )
    np.testing.assert_allclose(turned[:3], POSE[:3])
    assert teleop.get_action(_observation())[9] == pytest.approx(0.2 + 2 * 0.02)
    assert teleop.take_events() == []
    teleop.get_action(_observation())  # the end of the input
    assert teleop.take_events() == [Event.QUIT]


def test_between_episodes_only_episode_keys_count() -> None:
    teleop = _keyboard("ww\nd\n\x7f\n\n")
    assert teleop.wait_event() is Event.DISCARD
    assert teleop.wait_event() is Event.START_STOP
    assert teleop.wait_event() is Event.QUIT  # nothing more to read


def test_in_a_terminal_keys_arrive_without_enter_and_the_terminal_is_restored() -> None:
    controller, device = os.openpty()
    with os.fdopen(device, "r") as stream:
        before = termios.tcgetattr(device)
        keys = KeyInput(stream)
        assert keys.is_tty
        keys.connect()
        assert not termios.tcgetattr(device)[3] & termios.ICANON  # cbreak while connected
        teleop = KeyboardTeleop(stream=stream)
        teleop.keys = keys
        os.write(controller, b"w")
        assert keys.wait(timeout=5.0) == "w"
        os.write(controller, b"\x1b[A\n")  # an arrow key (not Esc), then Enter
        assert teleop.wait_event() is Event.START_STOP
        keys.disconnect()
        assert termios.tcgetattr(device) == before
    os.close(controller)


@dataclass
class State:
    """Stand-in for pyspacemouse's `SpaceMouseState` (HID cannot exist here)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0
    buttons: list = field(default_factory=lambda: [0, 0])


def test_spacemouse_deflection_is_velocity_with_a_deadband_and_buttons_move_the_jaw() -> None:
    config = SpaceMouseConfig(axis_signs=(1.0, -1.0, 1.0))
    teleop = SpaceMouseTeleop(config, control_hz=10.0, keys=KeyInput(io.StringIO("\n" * 4)))
    obs = _observation()
    teleop.start_episode(obs)
    np.testing.assert_allclose(teleop.get_action(obs), POSE)  # no state yet: hold
    teleop.update(State(x=0.05, y=1.0, z=-0.55, buttons=[1, 0]))
    target = teleop.get_action(obs)
    # x inside the deadband; y full (flipped): 0.1 m/s for 0.1 s; z half past the band
    np.testing.assert_allclose(target[:3], POSE[:3] + [0.0, -0.01, -0.005])
    assert target[9] == pytest.approx(0.2 + 0.05)
    teleop.update(State(yaw=1.0, buttons=[0, 1]))
    turned = teleop.get_action(obs)
    yaw = rot6d_to_matrix(turned[3:9]) @ rot6d_to_matrix(POSE[3:9]).T
    assert np.arctan2(yaw[1, 0], yaw[0, 0]) == pytest.approx(0.05)
    assert turned[9] == pytest.approx(0.2)
    assert teleop.take_events() == [Event.START_STOP] * 3  # the keyboard beside it


def test_spacemouse_without_its_library_or_device_fails_clearly(monkeypatch) -> None:
    teleop = SpaceMouseTeleop(keys=KeyInput(io.StringIO("")))
    if importlib.util.find_spec("pyspacemouse") is not None:  # installed; no device here
        with pytest.raises(RuntimeError, match="no SpaceMouse could be opened"):
            teleop.connect()
    monkeypatch.setitem(sys.modules, "pyspacemouse", None)  # import fails as if absent
    with pytest.raises(ImportError, match=r"pip install 'dexfruit\[hardware\]'"):
        teleop.connect()
