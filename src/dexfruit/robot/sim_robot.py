"""The simulated world behind the robot interface: the one module of `dexfruit.robot` that
imports the simulator, so recording, deployment and the safety layer run here exactly as
they will on the xArm."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from dexfruit.robot.interface import STREAMS, Observation
from dexfruit.rotations import matrix_to_rot6d
from dexfruit.sim.config import WorldConfig
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.tactile import TACTILE_KEYS, reference_key


class SimRobot:
    """`Robot` on `PickPlaceEnv`: a new fruit per episode (``same_fruit`` regrasps one).

    Observations are stamped when they are read, on ``clock``: the simulated world stands
    still between steps, so what it rendered at its last step is what it shows now (a slow
    first chunk must not read as a stale camera)."""

    def __init__(
        self,
        fruit: str = "strawberry",
        size: str = "medium",
        world: WorldConfig | None = None,
        max_steps: int = 200,
        same_fruit: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.world_config = world or WorldConfig()
        self.control_hz = self.world_config.control_hz
        self.fruit, self.size, self.max_steps, self.same_fruit = fruit, size, max_steps, same_fruit
        self.clock = clock
        self.env: PickPlaceEnv | None = None
        self.info: dict[str, Any] = {}
        """The simulator's last step info (success, drops, damage): what only it knows."""
        self.done = False
        """Whether the episode ended (placed, dropped or out of steps)."""
        self._obs: dict[str, np.ndarray] | None = None

    @property
    def is_connected(self) -> bool:
        return self.env is not None

    def connect(self) -> None:
        if self.env is None:
            self.env = PickPlaceEnv(
                fruit=self.fruit,
                size=self.size,
                same_fruit=self.same_fruit,
                max_steps=self.max_steps,
                config=self.world_config,
            )

    def _require(self) -> PickPlaceEnv:
        if self.env is None:
            raise RuntimeError("the simulated robot is not connected; call connect() first")
        return self.env

    def start_episode(self, seed: int | None = None) -> Observation:
        self._obs, self.info = self._require().reset(seed=seed)
        self.done = False
        return self.get_observation()

    def get_observation(self) -> Observation:
        if self._obs is None:
            raise RuntimeError("no episode has started; call start_episode() first")
        obs = self._obs
        return Observation(
            wrist_rgb=obs["wrist_rgb"],
            tactile={key: obs[key] for key in TACTILE_KEYS},
            references={key: obs[reference_key(key)] for key in TACTILE_KEYS},
            pose=obs["pose"].astype(np.float64),
            stamps=dict.fromkeys(STREAMS, self.clock()),
        )

    def send_action(self, action: np.ndarray) -> np.ndarray:
        env = self._require()
        position, rotation, gripper = env.validate_action(action)
        self._obs, _, terminated, truncated, self.info = env.step(action)
        self.done = bool(terminated or truncated)
        return np.concatenate([position, matrix_to_rot6d(rotation), [gripper]])

    def disconnect(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None
