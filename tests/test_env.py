"""The gymnasium environment: API conformance, determinism, action rules, sensing."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import dexfruit.sim  # noqa: F401  (registers the env id)
from dexfruit.rotations import matrix_to_rot6d
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.sim.world import TOP_DOWN, WORKSPACE_HIGH, WORKSPACE_LOW
from dexfruit.tactile import TAU


@pytest.fixture(scope="module")
def env():
    env = PickPlaceEnv(fruit="strawberry", size="medium", image_size=64, tactile_size=64)
    yield env
    env.close()


def hold(env, position, closure=0.0):
    return np.concatenate([position, matrix_to_rot6d(TOP_DOWN), [closure]])


def test_registered_id_makes_the_env():
    env = gym.make(
        "dexfruit/PickPlace-v0", fruit="tomato", size="small", image_size=32, tactile_size=32
    )
    obs, info = env.reset(seed=3)
    assert obs["wrist_rgb"].shape == (32, 32, 3)
    assert info["fruit"]["kind"] == "tomato"
    env.close()


def test_passes_gymnasium_env_checker(env):
    check_env(env, skip_render_check=True)


def test_reset_with_a_seed_is_deterministic(env):
    def run(seed):
        obs, info = env.reset(seed=seed)
        action = hold(env, obs["pose"][:3] + [0.02, 0.0, -0.02])
        for _ in range(3):
            obs, *_ = env.step(action)
        return obs, info

    (a, ia), (b, ib) = run(11), run(11)
    assert ia["fruit"] == ib["fruit"]
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    c, ic = run(12)
    assert ic["fruit"] != ia["fruit"]


def test_nan_action_is_refused_and_leaves_the_state_untouched(env):
    obs, _ = env.reset(seed=0)
    qpos = env.world.data.qpos.copy()
    bad = hold(env, obs["pose"][:3])
    bad[1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(7))
    degenerate = hold(env, obs["pose"][:3])
    degenerate[3:9] = 0.0
    with pytest.raises(ValueError, match="rotation"):
        env.step(degenerate)
    np.testing.assert_array_equal(env.world.data.qpos, qpos)


def test_out_of_range_action_is_clipped_to_the_workspace(env):
    env.reset(seed=0)
    far = hold(env, np.array([5.0, -5.0, -1.0]), closure=7.0)
    for _ in range(40):
        obs, *_ = env.step(far)
    pose = obs["pose"]
    assert np.all(pose[:3] >= WORKSPACE_LOW - 0.01) and np.all(pose[:3] <= WORKSPACE_HIGH + 0.01)
    assert pose[2] >= WORKSPACE_LOW[2] - 0.005
    assert 0.0 <= pose[9] <= 1.0 + 1e-6


def test_wrist_ramps_up_to_and_never_beyond_the_speed_limit(env):
    obs, _ = env.reset(seed=0)
    target = obs["pose"][:3] + [0.3, 0.0, 0.0]
    limit = env.config.max_linear_speed / env.config.control_hz
    moves, last = [], obs["pose"][:3]
    for _ in range(8):
        obs, *_ = env.step(hold(env, target))
        moves.append(np.linalg.norm(obs["pose"][:3] - last))
        last = obs["pose"][:3]
    assert moves[0] < 0.5 * limit  # accelerates, no jump
    assert max(moves) <= limit + 0.003
    assert moves[-1] > 0.8 * limit


def test_no_contact_energy_is_far_below_tau(env):
    obs, info = env.reset(seed=0)
    assert np.all(info["tactile_energy"] < 0.2 * TAU)
    assert not info["held"] and not info["is_success"]
    assert info["bruise_fraction"] == 0.0


def test_privileged_state_is_the_grasp_point_and_fruit_bottom_only_when_asked(env):
    obs, info = env.reset(seed=3)
    assert "fruit_state" not in obs
    seeing = PickPlaceEnv(privileged_state=True, image_size=32, tactile_size=32)
    obs, info = seeing.reset(seed=3)
    assert seeing.observation_space.contains(obs)
    np.testing.assert_array_equal(obs["fruit_state"], [*info["grasp_point"], info["fruit_bottom"]])
    seeing.close()


def test_start_spread_moves_pedestal_and_fruit_within_the_start_square():
    # The harder world: the fruit may stand anywhere near the start square's centre, so
    # only vision tells where to reach; the expert still picks it from where it is.
    from dexfruit.evaluation.config import RolloutConfig
    from dexfruit.evaluation.rollout import run_rollouts

    spread = PickPlaceEnv(
        fruit="strawberry", size="medium", start_spread=0.03, image_size=32, tactile_size=32
    )
    infos = [spread.reset(seed=s)[1] for s in range(8)]
    points = np.array([info["grasp_point"] for info in infos])
    heights = [info["fruit_bottom"] for info in infos]
    spread.close()
    assert (
        np.abs(points[:, :2]).max() <= 0.03 + 0.003 and np.ptp(points[:, :2], axis=0).min() > 0.02
    )
    assert min(heights) > 0.02  # on the pedestal's cradle, not fallen onto the table
    with pytest.raises(ValueError, match="start_spread"):
        PickPlaceEnv(start_spread=0.2)  # refused when the world is made, not at a reset
    report = run_rollouts(
        RolloutConfig(
            controller="expert",
            episodes=2,
            seed=4,
            start_spread=0.03,
            image_size=32,
            tactile_size=32,
        ),
        progress=False,
    )
    assert report["success_rate"] == 1.0
    offsets = np.array([e["start_offset_mm"] for e in report["episodes"]])
    assert np.abs(offsets).max() <= 30.0 and not np.allclose(offsets[0], offsets[1])
