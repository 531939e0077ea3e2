"""Gymnasium env `dexfruit/PickPlace-v0`: pick a fruit off its pedestal, place it on the goal.

Action (10-D, absolute, as the paper's policy outputs): tool xyz (m), 6-D rotation
(first two rows of the rotation matrix), gripper closure in [0, 1] (0 = open).
Invalid actions are handled by a fixed rule, never passed to the physics:
- any NaN or inf: `ValueError`;
- xyz outside the workspace box: clipped to the box;
- gripper outside [0, 1]: clipped;
- 6-D rotation: orthonormalised (Gram-Schmidt); zero or parallel rows: `ValueError`.
The wrist then follows the target at most `max_linear_speed` / `max_angular_speed`.

Observation: `wrist_rgb`, `tactile_left`, `tactile_right` (H, W, 3 uint8), the
sensors' reference frames `tactile_left_ref`, `tactile_right_ref` (first frame
after reset, as the paper's code takes them), and `pose` (10-D, measured). With
`privileged_state` also `fruit_state` (`dexfruit.data.store.FRUIT_STATE_KEY`: grasp point
and fruit bottom, which no real sensor gives), for the low-dimensional reference policy.
"""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

import gymnasium as gym
import numpy as np

from dexfruit.privileged import FRUIT_STATE_DIM, FRUIT_STATE_KEY
from dexfruit.rotations import POSE_DIM, rot6d_to_matrix
from dexfruit.sim.catalogue import Catalogue
from dexfruit.sim.config import WorldConfig
from dexfruit.sim.probe import ProbeResult, measure_stiffness
from dexfruit.sim.scene import GOAL_CENTER, GOAL_HALF_SIZE
from dexfruit.sim.world import WORKSPACE_HIGH, WORKSPACE_LOW, FruitWorld
from dexfruit.tactile import REFERENCE_KEYS, TACTILE_KEYS, tactile_energies


class PickPlaceEnv(gym.Env):
    """Fruit pick-and-place with DenseTact touch, a wrist camera and fruit that bruise."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        fruit: str = "strawberry",
        size: str = "medium",
        same_fruit: bool = False,
        randomize_start: bool = True,
        max_steps: int = 200,
        render_mode: str | None = "rgb_array",
        privileged_state: bool = False,
        config: WorldConfig | None = None,
        catalogue: Catalogue | None = None,
        **config_overrides: Any,
    ):
        """`catalogue` replaces the one `config.catalogue_path` names (e.g. another jaw)."""
        self.config = replace(config or WorldConfig(), **config_overrides)
        self.world = FruitWorld(self.config, catalogue)
        # Any kind the catalogue describes (a user's file may add one); fail before a reset.
        self.world.catalogue.fruit(fruit).size_class(size)
        self.fruit, self.size = fruit, size
        self.same_fruit = same_fruit
        self.randomize_start = randomize_start
        self.max_steps = max_steps
        self.render_mode = render_mode
        self.privileged_state = privileged_state
        img = (self.config.image_size, self.config.image_size, 3)
        tac = (self.config.tactile_size, self.config.tactile_size, 3)
        image = lambda shape: gym.spaces.Box(0, 255, shape, np.uint8)  # noqa: E731
        spaces: dict[str, gym.Space] = (
            {FRUIT_STATE_KEY: gym.spaces.Box(-np.inf, np.inf, (FRUIT_STATE_DIM,), np.float64)}
            if privileged_state
            else {}
        )
        self.observation_space = gym.spaces.Dict(
            spaces
            | {
                "wrist_rgb": image(img),
                **{key: image(tac) for key in (*TACTILE_KEYS, *REFERENCE_KEYS)},
                "pose": gym.spaces.Box(
                    np.r_[-np.ones(9), 0.0], np.ones(POSE_DIM), (POSE_DIM,), np.float64
                ),
            }
        )
        low = np.concatenate([WORKSPACE_LOW, -np.ones(6), [0.0]])
        high = np.concatenate([WORKSPACE_HIGH, np.ones(6), [1.0]])
        self.action_space = gym.spaces.Box(low, high, dtype=np.float64)
        self._has_fruit = False

    # -------------------------------------------------------------- episode --
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = options or {}
        same = options.get("same_fruit", self.same_fruit)
        fruit = options.get("fruit", self.fruit)
        size = options.get("size", self.size)
        if not (same and self._has_fruit) or (fruit, size) != (self.fruit, self.size):
            self.fruit, self.size = fruit, size
            self.instance = self.world.load_fruit(fruit, size, self.np_random)
            self._has_fruit = True
            self.initial_probe = self.probe()
        self.world.place(self.np_random, randomize_start=self.randomize_start)
        self.steps = 0
        self.lifted = False
        obs = self._observation()
        return obs, self._info(obs)

    def step(self, action):
        position, rotation, gripper = self.validate_action(action)
        self.world.step(position, rotation, gripper)
        self.steps += 1
        obs = self._observation()
        info = self._info(obs)
        if info["held"] and info["fruit_bottom"] > 0.045:  # clear of the cradle (top 35 mm)
            self.lifted = info["lifted"] = True
        terminated = bool(info["dropped"] or (info["is_success"] and not info["held"]))
        truncated = self.steps >= self.max_steps
        return obs, 0.0 + float(info["is_success"]), terminated, truncated, info

    def validate_action(self, action) -> tuple[np.ndarray, np.ndarray, float]:
        """The target the physics gets for `action`: position, rotation matrix, jaw (the
        rule in the module doc)."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (POSE_DIM,):
            raise ValueError(f"action must have shape ({POSE_DIM},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action contains NaN or inf: {a.tolist()}")
        position = np.clip(a[:3], WORKSPACE_LOW, WORKSPACE_HIGH)
        rotation = rot6d_to_matrix(a[3:9])
        return position, rotation, float(np.clip(a[9], 0.0, 1.0))

    # --------------------------------------------------------- observations --
    def _observation(self) -> dict[str, np.ndarray]:
        frames = self.world.tactile_frames()
        obs = {
            "wrist_rgb": self.world.render("wrist").copy(),
            **dict(zip(TACTILE_KEYS, frames, strict=True)),
            **{
                k: ref.copy()
                for k, ref in zip(REFERENCE_KEYS, self.world.state.references, strict=True)
            },
            "pose": self.world.pose(),
        }
        if self.privileged_state:
            obs[FRUIT_STATE_KEY] = np.r_[self.world.grasp_point(), self.world.fruit_bottom()]
        return obs

    def _info(self, obs: dict[str, np.ndarray]) -> dict[str, Any]:
        w = self.world
        readings = w.contact_readings()
        position = w.fruit_position()
        held = all(r.force > 0.0 for r in readings)
        on_goal = bool(np.all(np.abs(position[:2] - GOAL_CENTER) <= GOAL_HALF_SIZE))
        resting = (
            on_goal
            and position[2] < 0.5 * self.instance.length + 0.01
            and float(np.linalg.norm(w.data.qvel[w.handles.fruit_qvel : w.handles.fruit_qvel + 3]))
            < 0.05
        )
        return {
            "is_success": bool(resting and not held),
            "dropped": bool(w.state.dropped),
            "held": held,
            "contact_force": np.array([r.force for r in readings]),
            "max_contact_force": w.state.max_forces.copy(),
            "tactile_energy": np.array(tactile_energies(obs)),
            "bruise_fraction": w.bruised_fraction(),
            "fruit_position": position,
            "grasp_point": w.grasp_point(),
            "fruit_bottom": w.fruit_bottom(),
            "lifted": self.lifted,
            "fruit_height": float(position[2]),
            "fruit": asdict(self.instance),
        }

    def render(self):
        return self.world.render("overview", (320, 240))

    def probe(self) -> ProbeResult:
        """Stiffness-probe the current fruit (paper Section IV-C)."""
        return measure_stiffness(self.world.geometry, self.world.spec, self.world.state.damage)

    def close(self):
        self.world.close()
